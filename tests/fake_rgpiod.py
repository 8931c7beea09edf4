"""An emulated rgpiod (lg's GPIO daemon) speaking its socket protocol, for testing the real ``rgpio``
client library, and through it the lgpio backend's code.

Protocol (as the ``rgpio`` Python client speaks it, native little-endian)::

    command   16 bytes  <I magic 0x6C67646D><I ext length><H cmd><H Q><H L><H H>  then the ext
    response  16 bytes  <i status><12 bytes>      status < 0 is an lg error code
    NOIB (117) turns the connection into a notification stream of 16-byte reports:
              <Q timestamp ns><B chip><B gpio><B level><B flags><I pad>
    GSAX (14) claims a GPIO for alerts: ext <I handle><I lflags><I eflags><I gpio><I notify handle>
    I2CO (40) ext <I bus><I address><I flags> -> a handle; I2CRB/I2CWB (47/48) <I handle><I reg>[<I byte>]
    I2CRI (53) ext <I handle><I reg><I count> -> status count, the bytes after the response

It records what the client set (claims, levels, pull flags, PWM, debounce), injects edges with any
timestamp, refuses commands on demand, and dies like a crashed daemon. Like the real daemon, a
client's lines are released when its connection goes, and a pin it was driving keeps its level
(software PWM stops wherever it was: high, for a pin that was being pulsed), which is why the
service's ExecStopPost zeroes the motor pins with a command of its own.
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from fake_daemon import SocketDaemon
from fake_mpu6050 import Mpu6050
from fake_tfluna import TfLuna, device_at

MAGIC = 1818715245
CMD = {"GO": 10, "GC": 11, "GSIX": 12, "GSOX": 13, "GSAX": 14, "GSF": 15, "GR": 19, "GW": 20, "PX": 24,
       "GDEB": 29, "I2CO": 40, "I2CC": 41, "I2CRB": 47, "I2CWB": 48, "I2CRI": 53, "NO": 70, "NC": 71,
       "NOIB": 117, "FREE": 121, "LGV": 140, "TICK": 141}
NAMES = {v: k for k, v in CMD.items()}
GPIO_BUSY, GPIO_NOT_ALLOCATED, BAD_HANDLE, UNKNOWN_COMMAND = -79, -80, -5, -47
SET_PULL_UP = 32


@dataclass
class LinePin:
    """What the clients last set on one line of gpiochip 0."""

    claim: str | None = None
    """``input``, ``output`` or ``alert`` while claimed, None when free."""
    level: int = 0
    lflags: int = 0
    eflags: int = 0
    debounce_us: int = 0
    pwm: tuple[float, float] | None = None
    """(frequency Hz, duty percent) of software PWM while it runs."""
    owner: object = None
    notify: int | None = None


@dataclass
class FakeRgpiod(SocketDaemon):
    """An rgpiod on 127.0.0.1 and a free port; use as a context manager."""

    pins: dict[int, LinePin] = field(default_factory=dict)
    log: list[tuple[str, tuple[int, ...]]] = field(default_factory=list)
    fail_commands: set[str] = field(default_factory=set)
    """Names of commands to answer with an error, to inject refusals."""
    i2c_devices: dict[tuple[int, int], Mpu6050 | TfLuna] = field(
        default_factory=lambda: {(1, 0x68): Mpu6050()})
    """What answers on each (bus, address)."""
    i2c_buses: set[int] = field(default_factory=lambda: {1})
    """The I2C buses enabled (an open on another fails, as without ``dtparam=i2c_arm=on``)."""
    input_level: dict[int, int] = field(default_factory=dict)
    """Levels the outside world holds inputs at (default: what the pull makes them)."""

    def __post_init__(self) -> None:
        self._notifiers: dict[int, socket.socket] = {}
        self._next_notify = 0
        self._i2c: list[tuple[int, int] | None] = []
        self._listen()  # last: a client may connect at once

    # -- test controls ------------------------------------------------------------------------
    def pin(self, gpio: int) -> LinePin:
        """The recorded state of ``gpio``."""
        with self._lock:
            return self.pins.setdefault(gpio, LinePin())

    def duty_of(self, gpio: int) -> float:
        """The fraction of the time ``gpio`` is high: its PWM duty, else its level."""
        state = self.pin(gpio)
        return state.pwm[1] / 100 if state.pwm is not None else float(state.level)

    def edge(self, gpio: int, timestamp_ns: int | None = None) -> None:
        """Toggle an input's level and send the alert to the notification stream that claimed it."""
        with self._lock:
            state = self.pin(gpio)
            state.level ^= 1
            stamp = time.monotonic_ns() if timestamp_ns is None else timestamp_ns
            conn = self._notifiers.get(state.notify) if state.notify is not None else None
            if conn is not None and state.claim == "alert":
                with contextlib.suppress(OSError):
                    conn.sendall(struct.pack("<QBBBBI", stamp, 0, gpio, state.level, 0, 0))

    # -- the daemon ---------------------------------------------------------------------------
    def _serve(self, conn: socket.socket) -> None:
        try:
            while self._alive:
                head = self._recv(conn, 16)
                if head is None:
                    return
                magic, length, cmd, _q, _l, _h = struct.unpack("<IIHHHH", head)
                if magic != MAGIC:
                    return
                ext = self._recv(conn, length) if length else b""
                if ext is None:
                    return
                status = self._handle(conn, cmd, ext)
                extra = b""
                if isinstance(status, bytes):  # a read: the count as the status, the bytes after it
                    status, extra = len(status), status
                try:
                    conn.sendall(struct.pack("<i12x", status) + extra)
                except OSError:
                    return
        finally:
            self._release(conn)

    def _release(self, conn: socket.socket) -> None:
        """A client went: its lines are freed where they stand (PWM stops wherever it was)."""
        with self._lock:
            for state in self.pins.values():
                if state.owner is conn:
                    if state.pwm is not None:
                        state.level = 1 if state.pwm[1] > 0 else 0
                        state.pwm = None
                    state.claim, state.owner, state.notify = None, None, None

    def _claim(self, conn: socket.socket, gpio: int, kind: str, lflags: int) -> int:
        state = self.pin(gpio)
        if state.claim is not None and state.owner is not conn:
            return GPIO_BUSY
        state.claim, state.owner, state.lflags = kind, conn, lflags
        state.pwm = None
        if kind != "output":
            state.level = self.input_level.get(gpio, 1 if lflags & SET_PULL_UP else 0)
        return 0

    def _handle(self, conn: socket.socket, cmd: int, ext: bytes) -> int | bytes:
        name = NAMES.get(cmd, f"CMD{cmd}")
        args = struct.unpack(f"<{len(ext) // 4}I", ext[:len(ext) // 4 * 4])
        with self._lock:
            self.log.append((name, args))
            if name in self.fail_commands:
                return GPIO_NOT_ALLOCATED
            if name == "GO":
                return 0 if args[0] == 0 else -89  # only gpiochip 0 (BAD_GPIOCHIP)
            if name == "NOIB":
                handle = self._next_notify
                self._next_notify += 1
                self._notifiers[handle] = conn
                return handle
            if name == "I2CO":
                if args[0] not in self.i2c_buses:
                    return -26  # LG_I2C_OPEN_FAILED
                self._i2c.append((args[0], args[1]))
                return len(self._i2c) - 1
            if name in ("I2CC", "I2CRB", "I2CWB", "I2CRI"):
                if not 0 <= args[0] < len(self._i2c) or self._i2c[args[0]] is None:
                    return BAD_HANDLE
                where = self._i2c[args[0]]
                device: Any = device_at(self.i2c_devices, *where) if where is not None else None
                if name == "I2CC":
                    self._i2c[args[0]] = None
                elif device is None:
                    return -42 if name != "I2CWB" else -41  # LG_I2C_READ_FAILED / _WRITE_FAILED
                elif name == "I2CRB":
                    return device.read(args[1], 1)[0]
                elif name == "I2CWB":
                    device.write(args[1], args[2])
                else:
                    return device.read(args[1], min(args[2], 32))
                return 0
            if name in ("NC", "GC", "FREE", "LGV", "TICK"):
                if name == "NC":
                    self._notifiers.pop(args[0], None)
                return 0x00020200 if name == "LGV" else 0
            if name == "GSOX":
                _, lflags, gpio, level = args
                status = self._claim(conn, gpio, "output", lflags)
                if status == 0:
                    self.pin(gpio).level = level
                return status
            if name == "GSIX":
                _, lflags, gpio = args
                return self._claim(conn, gpio, "input", lflags)
            if name == "GSAX":
                _, lflags, eflags, gpio, notify = args
                if notify not in self._notifiers:
                    return BAD_HANDLE
                status = self._claim(conn, gpio, "alert", lflags)
                if status == 0:
                    self.pin(gpio).eflags, self.pin(gpio).notify = eflags, notify
                return status
            gpio = args[1] if len(args) > 1 else -1
            state = self.pins.get(gpio)
            if state is None or state.claim is None or state.owner is not conn:
                return GPIO_NOT_ALLOCATED
            if name == "GSF":
                state.claim, state.owner, state.pwm = None, None, None
            elif name == "GR":
                return state.level
            elif name == "GW":
                if state.claim != "output":
                    return GPIO_NOT_ALLOCATED
                state.level, state.pwm = args[2], None
            elif name == "PX":
                if state.claim != "output":
                    return GPIO_NOT_ALLOCATED
                freq, duty = args[2] / 1000, args[3] / 1000
                state.pwm = None if freq == 0 else (freq, duty)
                state.level = 0 if duty == 0 else state.level
            elif name == "GDEB":
                state.debounce_us = args[2]
            else:
                return UNKNOWN_COMMAND
        return 0
