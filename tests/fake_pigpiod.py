"""An emulated pigpio daemon speaking pigpio's socket protocol, for testing the real client library.

Protocol (as the ``pigpio`` Python client speaks it)::

    command   16 bytes  <I cmd><I p1><I p2><I p3>   then p3 bytes of extension
    response  16 bytes  <I cmd><I p1><I p2><i result>
    NOIB (99) turns the connection into a notification stream of 12-byte reports:
              <H seqno><H flags><I tick><I levels>  (flags 0: a level change)
    NB (19)   p1 = notification handle, p2 = bit mask of the GPIOs to report
    I2CO (54) p1 bus, p2 address, ext <I flags>   -> a handle
    I2CRB/I2CWB (61/62) p1 handle, p2 register (ext <I byte> to write)
    I2CRI (67) p1 handle, p2 register, ext <I count>   -> count, then count bytes after the response

It records what the client set (modes, levels, PWM, glitch filters), can inject encoder and line
sensor edges (with any tick, so wraparound can be tested), has an MPU-6050 on I2C bus 1 at 0x68
whose z rate a test sets, and can die like a crashed daemon.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from fake_daemon import SocketDaemon
from fake_mpu6050 import Mpu6050
from fake_tfluna import TfLuna, device_at

CMD = {"MODES": 0, "MODEG": 1, "PUD": 2, "READ": 3, "WRITE": 4, "PWM": 5, "PRS": 6, "PFS": 7,
       "BR1": 10, "TICK": 16, "HWVER": 17, "NB": 19, "NP": 20, "NC": 21, "PRG": 22, "PFG": 23,
       "PIGPV": 26, "I2CO": 54, "I2CC": 55, "I2CRB": 61, "I2CWB": 62, "I2CRI": 67, "HP": 86, "FG": 97,
       "NOIB": 99}
NAMES = {v: k for k, v in CMD.items()}


@dataclass
class PinState:
    """What the client last set on one GPIO."""

    mode: int | None = None
    level: int = 0
    pud: int | None = None
    pwm_duty: int = 0
    pwm_range: int = 255
    pwm_freq: int = 800
    hw_pwm: tuple[int, int] | None = None
    """(frequency, duty out of 1,000,000) set by the HP command."""
    glitch_us: int = 0


@dataclass
class _Notifier:
    conn: socket.socket
    bits: int = 0
    seq: int = 0


@dataclass
class FakePigpiod(SocketDaemon):
    """A pigpiod on 127.0.0.1 and a free port; use as a context manager."""

    tick: int = 1_000_000
    pins: dict[int, PinState] = field(default_factory=dict)
    log: list[tuple[str, int, int]] = field(default_factory=list)
    fail_commands: set[str] = field(default_factory=set)
    """Names of commands to answer with an error (-1), to inject refusals."""
    i2c_devices: dict[tuple[int, int], Mpu6050 | TfLuna] = field(
        default_factory=lambda: {(1, 0x68): Mpu6050()})
    """What answers on each (bus, address)."""
    i2c_buses: set[int] = field(default_factory=lambda: {1})
    """The I2C buses enabled (an open on another fails, as without ``dtparam=i2c_arm=on``)."""

    def __post_init__(self) -> None:
        self._notifiers: dict[int, _Notifier] = {}
        self._i2c: dict[int, tuple[int, int]] = {}
        self._listen()  # last: a client may connect at once

    # -- test controls -----------------------------------------------------------------------
    def pin(self, gpio: int) -> PinState:
        """The recorded state of ``gpio``."""
        with self._lock:
            return self.pins.setdefault(gpio, PinState())

    def levels(self) -> int:
        """All GPIO levels as pigpio's bit mask."""
        with self._lock:
            return sum(1 << g for g, p in self.pins.items() if p.level)

    def edge(self, gpio: int, tick: int | None = None) -> None:
        """Toggle an input's level and report it to the notification streams that watch it."""
        with self._lock:
            if tick is not None:
                self.tick = tick % (1 << 32)
            state = self.pin(gpio)
            state.level ^= 1
            levels = self.levels()
            for note in list(self._notifiers.values()):
                if note.bits & (1 << gpio):
                    note.seq = (note.seq + 1) & 0xFFFF
                    with contextlib.suppress(OSError):
                        note.conn.sendall(struct.pack("<HHII", note.seq, 0, self.tick, levels))

    # -- the daemon --------------------------------------------------------------------------
    def _serve(self, conn: socket.socket) -> None:
        while self._alive:
            head = self._recv(conn, 16)
            if head is None:
                return
            cmd, p1, p2, p3 = struct.unpack("<IIII", head)
            ext = self._recv(conn, p3) if p3 else b""
            if ext is None:
                return
            result = self._handle(conn, cmd, p1, p2, ext)
            extra = b""
            if isinstance(result, bytes):  # a read: the count in the response, the bytes after it
                result, extra = len(result), result
            try:
                conn.sendall(struct.pack("<IIIi", cmd, p1, p2, result) + extra)
            except OSError:
                return

    def _handle(self, conn: socket.socket, cmd: int, p1: int, p2: int, ext: bytes) -> int | bytes:
        name = NAMES.get(cmd, f"CMD{cmd}")
        with self._lock:
            self.log.append((name, p1, p2))
            if name in self.fail_commands:
                return -1
            if name == "MODES":
                self.pin(p1).mode = p2
            elif name == "PUD":
                self.pin(p1).pud = p2
            elif name == "READ":
                return self.pin(p1).level
            elif name == "WRITE":
                state = self.pin(p1)
                state.level = p2
                state.pwm_duty = 0
                state.hw_pwm = None
            elif name == "PWM":
                self.pin(p1).pwm_duty = p2
            elif name == "PRS":
                self.pin(p1).pwm_range = p2
                return p2
            elif name == "PFS":
                self.pin(p1).pwm_freq = p2
                return p2
            elif name == "HP":
                (duty,) = struct.unpack("<I", ext)
                self.pin(p1).hw_pwm = (p2, duty)
            elif name == "FG":
                self.pin(p1).glitch_us = p2
            elif name == "BR1":
                return self.levels()
            elif name == "TICK":
                return self.tick if self.tick < (1 << 31) else self.tick - (1 << 32)
            elif name == "HWVER":
                return 0xA02082  # a Pi 3B
            elif name == "PIGPV":
                return 79
            elif name == "NOIB":
                handle = len(self._notifiers)
                self._notifiers[handle] = _Notifier(conn)
                return handle
            elif name == "NB":
                if p1 in self._notifiers:
                    self._notifiers[p1].bits = p2
            elif name == "NC":
                self._notifiers.pop(p1, None)
            elif name == "I2CO":
                if p1 not in self.i2c_buses:
                    return -71  # PI_I2C_OPEN_FAILED
                handle = len(self._i2c)
                self._i2c[handle] = (p1, p2)
                return handle
            elif name in ("I2CC", "I2CRB", "I2CWB", "I2CRI"):
                if p1 not in self._i2c:
                    return -25  # PI_BAD_HANDLE
                device: Any = device_at(self.i2c_devices, *self._i2c[p1])
                if device is None and name != "I2CC":
                    return -83 if name != "I2CWB" else -82  # PI_I2C_READ_FAILED / _WRITE_FAILED
                if name == "I2CC" or device is None:
                    self._i2c.pop(p1, None)
                elif name == "I2CRB":
                    return device.read(p2, 1)[0]
                elif name == "I2CWB":
                    (value,) = struct.unpack("<I", ext)
                    device.write(p2, value)
                else:
                    (count,) = struct.unpack("<I", ext)
                    return device.read(p2, min(count, 32))
        return 0


async def drive_from_pins(daemon: FakePigpiod, sim: Any, now: Callable[[], float], t0: float,
                          pins: Any, each: Callable[[], None] | None = None) -> None:
    """Wire the daemon's motor pins (``pins``: a PinConfig) to a simulated robot and its encoders
    back as edges, in real time, until cancelled; ``each`` runs after every millisecond's step
    (to feed the robot's other sensors to emulated devices)."""
    sent = [0, 0]

    def duty(in_a: int, in_b: int, en: int) -> float:
        pwm = daemon.pin(en).hw_pwm
        level = pwm[1] / 1e6 if pwm else 0.0
        a, b = daemon.pin(in_a).level, daemon.pin(in_b).level
        return level if a and not b else -level if b and not a else 0.0

    while True:
        await asyncio.sleep(0.001)
        daemon.tick = (1_000_000 + int((now() - t0) * 1e6)) % (1 << 32)
        sim.set_duty(duty(pins.in1, pins.in2, pins.ena), duty(pins.in3, pins.in4, pins.enb))
        reading = sim.read_encoders()
        for i, (count, gpio) in enumerate(((reading.left_ticks, pins.encoder_left),
                                           (reading.right_ticks, pins.encoder_right))):
            while sent[i] < count:
                daemon.edge(gpio, tick=daemon.tick)
                sent[i] += 1
        if each is not None:
            each()
