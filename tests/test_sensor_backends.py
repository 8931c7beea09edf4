"""The gyro and the line sensors through each daemon backend: the real ``pigpio`` client against an
emulated pigpiod, the real ``rgpio`` client against an emulated rgpiod, each with an emulated
MPU-6050 on I2C bus 1 and line sensors on GPIO23/24."""

from __future__ import annotations

import asyncio
import functools
import math
import time
from collections.abc import Callable, Coroutine, Iterator
from typing import Any

import pytest
from fake_mpu6050 import Mpu6050
from fake_pigpiod import FakePigpiod
from fake_rgpiod import FakeRgpiod
from waiting import until

from gridcourier.runtime.config import PinConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import Hardware, HardwareError, LineEdge
from gridcourier.runtime.motion.clock import MonotonicClock

PINS = PinConfig()
BOTH = SensorConfig(gyro=True, lines=True)
MOTOR_PINS = (PINS.ena, PINS.enb, PINS.in1, PINS.in2, PINS.in3, PINS.in4)


class Daemon:
    """One backend's emulated daemon and how to open the backend on it."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        pytest.importorskip("pigpio" if kind == "pigpio" else "rgpio")
        self.d: Any = FakePigpiod() if kind == "pigpio" else FakeRgpiod()
        self.gyro: Mpu6050 = self.d.i2c_devices[(1, 0x68)]
        self._tick0 = self.d.tick if kind == "pigpio" else 0
        # rgpiod's stamps are the kernel's clock: start half a second ago
        self._ns0 = time.monotonic_ns() - 500_000_000

    def open(self, sensors: SensorConfig) -> Hardware:
        clock = MonotonicClock()
        if self.kind == "pigpio":
            from gridcourier.runtime.hardware.pigpio_backend import PigpioHardware

            return PigpioHardware(PINS, clock, port=self.d.port, connect_attempts=1, sensors=sensors)
        from gridcourier.runtime.hardware.lgpio_backend import LgpioHardware

        return LgpioHardware(PINS, clock, host="127.0.0.1", port=self.d.port, sensors=sensors)

    def edge(self, gpio: int, after_s: float) -> None:
        """An edge on ``gpio``, stamped ``after_s`` seconds after the rig's start on the daemon's
        clock (pigpio's tick; the kernel's monotonic clock for rgpiod)."""
        if self.kind == "pigpio":
            self.d.edge(gpio, tick=self._tick0 + round(after_s * 1e6))
        else:
            self.d.edge(gpio, timestamp_ns=self._ns0 + round(after_s * 1e9))

    def filter_us(self, gpio: int) -> int:
        return int(self.d.pin(gpio).glitch_us if self.kind == "pigpio" else self.d.pin(gpio).debounce_us)

    def motors_low(self) -> bool:
        if self.kind == "pigpio":
            return all(self.d.pin(g).level == 0 and not self.d.pin(g).hw_pwm for g in MOTOR_PINS)
        return all(self.d.pin(g).level == 0 and self.d.pin(g).pwm is None for g in MOTOR_PINS)


def in_loop(test: Callable[..., Coroutine[Any, Any, None]]) -> Callable[..., None]:
    """Run an async test body on an event loop (the control clock is the loop's)."""

    @functools.wraps(test)
    def run(*args: Any, **kwargs: Any) -> None:
        asyncio.run(test(*args, **kwargs))

    return run


@pytest.fixture(params=["pigpio", "lgpio"])
def daemon(request: pytest.FixtureRequest) -> Iterator[Daemon]:
    made = Daemon(request.param)
    yield made
    made.d.kill()


@in_loop
async def test_the_gyro_is_woken_set_up_and_read_as_the_robots_yaw_rate(daemon: Daemon) -> None:
    hw = daemon.open(BOTH)
    regs = daemon.gyro.registers
    # awake, 200 Hz, 21 Hz filter, 250 dps
    assert (regs[0x6B], regs[0x19], regs[0x1A], regs[0x1B]) == (0x01, 4, 4, 0)
    daemon.gyro.rate_dps = 30.0  # counter-clockwise seen from above: a left turn
    assert hw.read_gyro() == pytest.approx(-math.radians(30.0), abs=math.radians(0.01))
    daemon.gyro.rate_dps = -200.0
    assert hw.read_gyro() == pytest.approx(math.radians(200.0), abs=math.radians(0.01))
    hw.close()
    flipped = daemon.open(SensorConfig(gyro=True, gyro_z_up=False, gyro_scale=1.02))
    daemon.gyro.rate_dps = 10.0
    assert flipped.read_gyro() == pytest.approx(math.radians(10.2), abs=math.radians(0.01))
    flipped.close()


@in_loop
async def test_no_gyro_configured_reads_none_and_opens_no_i2c(daemon: Daemon) -> None:
    hw = daemon.open(SensorConfig())
    assert hw.read_gyro() is None and hw.read_lines() == []
    assert daemon.gyro.registers == {0x6B: 0x40}  # never touched
    hw.close()


@pytest.mark.parametrize(("fault", "message"), [
    ("another chip", "is not an MPU-6050-class gyro .WHO_AM_I reads 0x12"),
    ("nothing wired", "no gyro answers on I2C bus 1 at 0x68 .* i2cdetect -y 1"),
    ("I2C off", "cannot open I2C bus 1 .* raspi-config nonint do_i2c 0"),
])
@in_loop
async def test_a_missing_or_wrong_gyro_is_one_line_and_the_motors_stay_off(daemon: Daemon, fault: str,
                                                                      message: str) -> None:
    daemon.d.i2c_devices.clear()
    if fault == "another chip":
        daemon.d.i2c_devices[(1, 0x68)] = Mpu6050(who_am_i=0x12)
    elif fault == "I2C off":
        daemon.d.i2c_buses.clear()
    with pytest.raises(HardwareError, match=message) as caught:
        daemon.open(BOTH)
    assert "\n" not in str(caught.value)
    assert daemon.motors_low()


@in_loop
async def test_line_edges_arrive_with_their_times_on_the_control_clock(daemon: Daemon) -> None:
    hw = daemon.open(SensorConfig(lines=True, line_filter_us=250))
    assert daemon.filter_us(23) == 250 and daemon.filter_us(24) == 250
    now = MonotonicClock().now()
    daemon.edge(23, 0.001)  # the left sensor reaches the tape...
    daemon.edge(24, 0.004)  # ...the right one 3 ms later...
    daemon.edge(23, 0.060)  # ...and the left leaves it
    # The three are stamped in the daemon's past, as one burst. Read them once all have come
    # (from the daemon's notification thread into the backend's queue): lg's stamps are mapped
    # with the clock offset the edges read so far give, and a burst split over two reads would
    # measure a made-up delay between its parts (a real edge is read a moment after it happens)
    queued = hw._lines  # type: ignore[attr-defined]
    await until(lambda: len(queued) >= 3, 3, "the line edges", every_s=0.005)
    got = hw.read_lines()
    assert [(e.sensor, e.level) for e in got] == [(0, 1), (1, 1), (0, 0)]
    assert got[1].t - got[0].t == pytest.approx(0.003, abs=2e-4)
    assert got[2].t - got[0].t == pytest.approx(0.059, abs=2e-4)
    assert now - 0.5 < got[0].t < now + 1.0
    hw.close()


@in_loop
async def test_a_sensor_whose_output_is_low_over_the_tape_is_read_the_right_way_round(daemon: Daemon) -> None:
    hw = daemon.open(SensorConfig(lines=True, line_level=0))
    daemon.edge(24, 0.001)  # the level goes high: off the tape for this module
    got: list[LineEdge] = []
    await until(lambda: bool(got.extend(hw.read_lines()) or got), 3, "the line edge", every_s=0.005)
    assert (got[0].sensor, got[0].level) == (1, 0)
    hw.close()
