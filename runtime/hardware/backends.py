"""Which GPIO backend a robot uses: ``sim``, ``pigpio``, ``lgpio``, or ``auto`` to choose.

``auto`` looks at the machine, cheapest first::

    a Raspberry Pi 5 (its RP1 chip: pigpio cannot drive it)            --> lgpio
    pigpiod answers on pigpio_host:pigpio_port (a Pi 3/4 set up for it) --> pigpio
    otherwise (current Raspberry Pi OS has no pigpio)                   --> lgpio

The choice is logged and shown in the robot's state (``backend``), so an operator sees which one
is driving.
"""

from __future__ import annotations

import logging
import socket
from dataclasses import replace
from pathlib import Path

from gridcourier.runtime.config import RuntimeConfig

log = logging.getLogger(__name__)

#: Where the kernel names the board.
MODEL_FILE = Path("/proc/device-tree/model")


def board_model(path: Path = MODEL_FILE) -> str:
    """The board's model string (``Raspberry Pi 5 Model B Rev 1.0``), empty off a Pi."""
    try:
        return path.read_bytes().rstrip(b"\0").decode("ascii", "replace").strip()[:200]
    except OSError:
        return ""


def pigpiod_answers(host: str, port: int, timeout_s: float = 0.5) -> bool:
    """Whether something accepts connections where pigpiod would listen."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def choose_backend(config: RuntimeConfig, model: str | None = None) -> str:
    """The backend ``config`` asks for, with ``auto`` decided (see the module's table)."""
    if config.backend != "auto":
        return config.backend
    model = board_model() if model is None else model
    if "Raspberry Pi 5" in model or "Compute Module 5" in model:
        chosen, why = "lgpio", f"{model}: pigpio cannot drive its RP1 GPIO"
    elif pigpiod_answers(config.pigpio_host, config.pigpio_port):
        chosen, why = "pigpio", f"pigpiod answers at {config.pigpio_host}:{config.pigpio_port}"
    else:
        chosen, why = "lgpio", "no pigpiod running"
    log.info("backend auto: %s (%s)", chosen, why)
    return chosen


def resolved(config: RuntimeConfig) -> RuntimeConfig:
    """``config`` with its backend decided."""
    backend = choose_backend(config)
    return config if backend == config.backend else replace(config, backend=backend)
