"""Benewake TF-Luna time-of-flight sensors on I2C: the robot's front and side range sensors.

Pure: the backends (pigpio, lgpio) hand over their I2C calls (:mod:`runtime.hardware.i2c`).
From the I2C register table of the product manual (pin 5 to ground at power-up: I2C mode)::

    0x00 DIST        2 bytes, little-endian: centimetres
    0x02 AMP         2 bytes: signal strength; under 100 (its AMP_THR) it saw nothing, 0xFFFF or
                     over 32767 it was blinded (sunlight): no distance either way
    0x06 TICK        2 bytes: the sensor's time stamp of its last ranging (a new one: a new ranging)
    0x20 SAVE        write 0x01: keep the settings over a power cycle
    0x21 REBOOT      write 0x02
    0x22 SLAVE_ADDR  its own I2C address, 0x08-0x77 (0x10 from the factory; saved, then a reboot)
    0x23 MODE        0 continuous, 1 trigger (one ranging per trigger)
    0x24 TRIGGER     write 0x01: range once
    0x25 ENABLE      1: ranging on

Three of them share the bus, so each has its own address (set once, one sensor on the bus at a
time: ``gridcourier range-address --to 0x11``). They run in trigger mode, which the manual advises
for several on one bus: every control period each is read (one block read of DIST..TICK) and
triggered again, so a distance is at most one period old, and the tick says whether it is new (a
sensor that stopped ranging repeats its last reading with its old time, which the robot then
stops for as stale).

Why not the VL53L1X: it has no register map of its own; its driver must load a configuration blob
from ST's API at every power-up, which this project does not carry.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from gridcourier.runtime.config import RANGE_NAMES, SensorConfig
from gridcourier.runtime.hardware.hardware import Clock, HardwareError, RangeReading
from gridcourier.runtime.hardware.i2c import I2cCalls

DIST = 0x00
TICK = 0x06
SAVE = 0x20
REBOOT = 0x21
SLAVE_ADDR = 0x22
MODE = 0x23
TRIGGER = 0x24
ENABLE = 0x25
SETUP = ((MODE, 1), (ENABLE, 1))
"""Register writes, in order, that set a sensor up: trigger mode, ranging on."""
BLOCK = 8
"""DIST, AMP, TEMP and TICK: what one read takes."""
AMP_MIN = 100
"""Under this signal strength the sensor saw nothing within its range (the factory AMP_THR)."""
AMP_BLINDED = 0x8000
"""At or over this the sensor is overexposed: its distance means nothing."""


def _where(bus: int, address: int) -> str:
    return f"I2C bus {bus} at {address:#04x}"


def _open_one(i2c: I2cCalls, bus: int, address: int, what: str) -> int:
    """A handle on the TF-Luna at ``address``, checked to be one (its SLAVE_ADDR register holds
    its own address) and set up; HardwareError naming what is wrong otherwise."""
    try:
        handle = i2c.open(bus, address)
    except OSError as exc:
        raise HardwareError(f"cannot open I2C bus {bus} for the {what} ({exc}; is I2C "
                            "enabled? sudo raspi-config nonint do_i2c 0)") from exc
    try:
        try:
            (own,) = i2c.read(handle, SLAVE_ADDR, 1)
        except OSError as exc:
            raise HardwareError(f"no {what} answers on {_where(bus, address)} ({exc}; check its wiring "
                                f"and address: i2cdetect -y {bus}; a new TF-Luna is at 0x10 until "
                                "gridcourier range-address gives it its own)") from exc
        if own != address:
            raise HardwareError(f"the I2C device at {address:#04x} is not a TF-Luna (its address "
                                f"register reads {own:#04x})")
        try:
            for reg, value in SETUP:
                i2c.write(handle, reg, value)
        except OSError as exc:
            raise HardwareError(f"the {what} on {_where(bus, address)} refused its set-up ({exc})") from exc
    except HardwareError:
        i2c.close(handle)
        raise
    return handle


class TfLunaRanges:
    """The front, left and right TF-Luna: opened, checked and set up at once; read (and triggered
    again) every control period."""

    def __init__(self, i2c: I2cCalls, sensors: SensorConfig, clock: Clock) -> None:
        self.i2c, self.sensors, self.clock = i2c, sensors, clock
        self.handles: list[int] = []
        try:
            for name, address in zip(RANGE_NAMES, sensors.range_addresses, strict=True):
                self.handles.append(_open_one(i2c, sensors.range_bus, address, f"{name} range sensor"))
            self._ticks = [self._tick(h) for h in self.handles]
            self._triggered = [self._trigger(h) for h in self.handles]
        except OSError as exc:
            self.close()
            raise HardwareError(f"a range sensor stopped answering while it was set up ({exc})") from exc
        except HardwareError:
            self.close()
            raise
        self.latest: list[RangeReading | None] = [None] * len(self.handles)

    def _tick(self, handle: int) -> int:
        return int.from_bytes(self.i2c.read(handle, TICK, 2), "little")

    def _trigger(self, handle: int) -> float:
        self.i2c.write(handle, TRIGGER, 1)
        return self.clock.now()

    def read(self) -> list[RangeReading]:
        """Each sensor's newest reading (one repeats, with its time, until the sensor ranges
        again); OSError when a sensor does not answer."""
        for n, handle in enumerate(self.handles):
            reading, tick = parse(n, self.i2c.read(handle, DIST, BLOCK), self._triggered[n], self.sensors)
            if tick != self._ticks[n]:  # it ranged since the last trigger
                self._ticks[n] = tick
                if reading is not None:
                    self.latest[n] = reading
            self._triggered[n] = self._trigger(handle)
        return [r for r in self.latest if r is not None]

    def close(self) -> None:
        for handle in self.handles:
            self.i2c.close(handle)
        self.handles = []


def parse(sensor: int, block: bytes, t: float, sensors: SensorConfig) -> tuple[RangeReading | None, int]:
    """One block read of DIST..TICK (``t``: when that ranging was triggered) as ``(reading,
    tick)``: the reading is None when the sensor was blinded (no distance to trust), its metres
    ``inf`` when it saw nothing within its range."""
    dist_cm, amp, _temp, tick = (int.from_bytes(block[i:i + 2], "little") for i in range(0, BLOCK, 2))
    if amp >= AMP_BLINDED:
        return None, tick
    metres = dist_cm / 100.0
    if amp < AMP_MIN or metres > sensors.range_max_m:
        metres = math.inf
    return RangeReading(sensor, metres, t), tick


def readdress(i2c: I2cCalls, bus: int, old: int, new: int, *, settle_s: float = 2.0,
              sleep: Callable[[float], None] = time.sleep) -> None:
    """Give the TF-Luna at ``old`` the address ``new`` for good (SLAVE_ADDR, SAVE, REBOOT), and
    wait until it answers there; HardwareError naming what went wrong otherwise."""
    if not 0x08 <= new <= 0x77:
        raise HardwareError(f"an I2C address must be 0x08-0x77, got {new:#04x}")
    handle = _open_one(i2c, bus, old, "range sensor")
    try:
        for reg, value in ((SLAVE_ADDR, new), (SAVE, 1), (REBOOT, 2)):
            i2c.write(handle, reg, value)
    except OSError as exc:
        raise HardwareError(f"the TF-Luna on {_where(bus, old)} refused its new address ({exc})") from exc
    finally:
        i2c.close(handle)
    waited, step = 0.0, 0.05
    while True:
        try:
            i2c.close(_open_one(i2c, bus, new, "range sensor"))
            return
        except HardwareError as exc:
            if waited >= settle_s:
                raise HardwareError(f"the TF-Luna did not come back at {new:#04x} within {settle_s:g} s "
                                    f"after its reboot ({exc})") from exc
        sleep(step)
        waited += step
