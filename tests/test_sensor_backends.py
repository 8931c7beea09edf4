"""The gyro and the line sensors through each daemon backend: the real ``pigpio`` client against an
emulated pigpiod, the real ``rgpio`` client against an emulated rgpiod, each with an emulated
MPU-6050 on I2C bus 1 and line sensors on GPIO23/24."""

from __future__ import annotations

import asyncio
import functools
import json
import math
import time
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import Any

import pytest
from fake_mpu6050 import Mpu6050
from fake_pigpiod import FakePigpiod, drive_from_pins
from fake_rgpiod import FakeRgpiod
from fake_tfluna import TfLuna
from waiting import until

from gridcourier.launch.main import main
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


# -- the TF-Luna range sensors ---------------------------------------------------------------------

RANGES = SensorConfig(gyro=True, range=True)


def _lunas(daemon: Daemon, **kwargs: Any) -> list[TfLuna]:
    """Three TF-Lunas at the default addresses (front, left, right), as range-address left them."""
    lunas = [TfLuna(address=a, **kwargs) for a in RANGES.range_addresses]
    for luna in lunas:
        daemon.d.i2c_devices[(1, luna.address)] = luna
    return lunas


@in_loop
async def test_three_tf_lunas_are_set_up_to_range_on_trigger_and_read_every_period(daemon: Daemon) -> None:
    front, left, right = _lunas(daemon)
    front.distance_cm, left.distance_cm, right.distance_cm = 84, 37, 250
    hw = daemon.open(RANGES)
    for luna in (front, left, right):  # trigger mode, ranging on, and its first ranging asked for
        assert (luna.registers[0x23], luna.registers[0x25]) == (1, 1) and (0x24, 1) in luna.writes
    first = hw.read_ranges()
    assert [(r.sensor, r.metres) for r in first] == [(0, 0.84), (1, 0.37), (2, 2.5)]
    front.distance_cm = 60  # the ranging asked for by that read was taken before this...
    assert hw.read_ranges()[0].metres == 0.84
    second = hw.read_ranges()  # ...the next one after it: a distance is one period old at most
    assert second[0].metres == 0.6 and second[0].t > first[0].t
    hw.close()


@in_loop
async def test_a_weak_echo_is_nothing_in_range_and_a_blinded_or_stopped_sensor_repeats_its_last(
        daemon: Daemon) -> None:
    front, left, right = _lunas(daemon)
    hw = daemon.open(RANGES)
    hw.read_ranges()
    front.amp = 40  # too weak: nothing within its range
    left.amp = 0xFFFF  # overexposed: no distance to trust
    right.ranging = False  # it has stopped ranging
    hw.read_ranges()
    before = hw.read_ranges()
    got = hw.read_ranges()
    assert math.isinf(got[0].metres) and got[0].t > before[0].t
    assert got[1] == before[1] and got[2] == before[2]  # the same reading, its old time: stale soon
    front.distance_cm = 5000  # beyond range_max_m
    front.amp = 900
    hw.read_ranges()
    assert math.isinf(hw.read_ranges()[0].metres)
    hw.close()


@pytest.mark.parametrize(("fault", "message"), [
    ("missing", "no left range sensor answers on I2C bus 1 at 0x12 .*range-address"),
    ("another chip", "the I2C device at 0x12 is not a TF-Luna .its address register reads 0x00"),
    ("I2C off", "cannot open I2C bus 1 for the front range sensor"),
])
@in_loop
async def test_a_missing_or_wrong_range_sensor_is_one_line_and_the_motors_stay_off(
        daemon: Daemon, fault: str, message: str) -> None:
    _lunas(daemon)
    del daemon.d.i2c_devices[(1, 0x12)]
    if fault == "another chip":
        daemon.d.i2c_devices[(1, 0x12)] = Mpu6050()
        daemon.d.i2c_devices[(1, 0x12)].registers[0x22] = 0  # type: ignore[union-attr]
    elif fault == "I2C off":
        daemon.d.i2c_buses.clear()
    with pytest.raises(HardwareError, match=message) as caught:
        daemon.open(SensorConfig(range=True))
    assert "\n" not in str(caught.value)
    assert daemon.motors_low()


@in_loop
async def test_a_range_sensor_that_stops_answering_stops_the_motors(daemon: Daemon) -> None:
    _lunas(daemon)
    hw = daemon.open(RANGES)
    hw.set_duty(0.5, 0.5)
    del daemon.d.i2c_devices[(1, 0x13)]
    with pytest.raises(HardwareError, match="read the range sensors"):
        hw.read_ranges()
    assert daemon.motors_low()


@in_loop
async def test_range_address_gives_a_new_tf_luna_its_own_address_for_good(daemon: Daemon) -> None:
    fresh = TfLuna()  # at the factory's 0x10
    daemon.d.i2c_devices[(1, 0x10)] = fresh
    hw = daemon.open(SensorConfig())
    hw.set_range_address(1, 0x10, 0x12)  # type: ignore[attr-defined]
    assert fresh.address == 0x12 and fresh.saved[0x22] == 0x12  # saved, rebooted, answering there
    assert [w for w in fresh.writes if w[0] in (0x20, 0x21, 0x22)] == [(0x22, 0x12), (0x20, 1), (0x21, 2)]
    with pytest.raises(HardwareError, match="no range sensor answers on I2C bus 1 at 0x10"):
        hw.set_range_address(1, 0x10, 0x13)  # type: ignore[attr-defined]
    assert daemon.motors_low()
    hw.close()


def test_the_range_address_command_readdresses_the_sensor_on_the_bus(
        daemon: Daemon, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fresh = TfLuna()
    daemon.d.i2c_devices[(1, 0x10)] = fresh
    conf = tmp_path / "pi.toml"
    where = (f'pigpio_port = {daemon.d.port}\n' if daemon.kind == "pigpio"
             else f'rgpiod_host = "127.0.0.1"\nrgpiod_port = {daemon.d.port}\n')
    conf.write_text(where)
    command = ["range-address", "--backend", daemon.kind, "--config", str(conf)]
    assert main([*command, "--to", "0x13", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"backend": daemon.kind, "bus": 1, "from": 0x10, "to": 0x13,
                                                   "ok": True}
    assert fresh.address == 0x13
    for args, message in ((["--to", "0x80"], "--to must be an I2C address 0x08-0x77"),
                          (["--to", "front"], "--to must be an I2C address such as 0x11"),
                          (["--to", "0x11", "--backend", "sim"], "needs --backend pigpio or lgpio")):
        backend = [] if "--backend" in args else ["--backend", daemon.kind]
        assert main(["range-address", "--config", str(conf), *backend, *args]) == 2
        assert message in capsys.readouterr().err
    assert main([*command, "--to", "0x11"]) == 2
    assert "no range sensor answers on I2C bus 1 at 0x10" in capsys.readouterr().err


@in_loop
async def test_the_doctor_finds_a_range_sensor_that_has_stopped_ranging(daemon: Daemon) -> None:
    from gridcourier.runtime.tools.doctor import doctor

    _, left, _ = _lunas(daemon)
    hw = daemon.open(SensorConfig(range=True))
    left.ranging = False
    report = await doctor(hw, MonotonicClock(), None, estop_wired=False, seconds=0.05, ranges=True)
    hw.close()
    ranged = {c.check: c.ok for c in report.checks if "range sensor" in c.check}
    assert ranged == {"front range sensor ranges": True, "left range sensor ranges": False,
                      "right range sensor ranges": True}
    assert any("the left range sensor gives no fresh distances" in line for line in report.diagnosis)


def _sensed(sim: Any, lunas: list[TfLuna]) -> Callable[[], None]:
    """What the simulated robot's range sensors see in its world becomes what the emulated
    TF-Lunas sense."""
    def feed() -> None:
        for seen in sim.read_ranges():
            luna = lunas[seen.sensor]
            luna.amp = 0 if math.isinf(seen.metres) else 3000
            luna.distance_cm = 0 if math.isinf(seen.metres) else round(seen.metres * 100)

    return feed


@pytest.mark.slow
def test_through_pigpio_the_front_tf_luna_stops_the_robot_short_of_a_person_and_it_goes_on() -> None:
    """The real controller and the real pigpio client, an emulated pigpiod with three emulated
    TF-Lunas, and a simulated robot in a corridor of 0.1 m cells whose range sensors say what
    the TF-Lunas sense: someone standing in the way (not on the map) stops it ``stop_gap_m``
    short and it says it is blocked; once they step away it drives on to its cell."""
    from gridcourier.decoder import Move
    from gridcourier.grid import Course, Direction
    from gridcourier.places import MapFrame
    from gridcourier.runtime.config import DriveConfig
    from gridcourier.runtime.hardware.sim import SimRobot, sim_params_for
    from gridcourier.runtime.hardware.sim_world import Mover, SimWorld
    from gridcourier.runtime.motion.control import DriveController
    from gridcourier.runtime.motion.odometry import Pose

    daemon = Daemon("pigpio")
    lunas = _lunas(daemon)
    sensors = SensorConfig(range=True)
    walls = {(0, c) for c in range(30)} | {(6, c) for c in range(30)}
    course = Course(rows=7, cols=30, source=(3, 1), destination=(3, 25), obstacles=frozenset(walls),
                    frame=MapFrame(cell_m=0.1))

    async def go() -> tuple[list[str], float, float]:
        clock = MonotonicClock()
        t0 = clock.now()
        daemon.d.tick = 1_000_000
        world = SimWorld.of_course(course)
        person = Mover(16.0, 3.5, 0.5, 0.0, math.inf)
        world.movers.append(person)
        sim = SimRobot(clock, cell=(3, 1), params=sim_params_for(sensors, cell_m=0.1), world=world,
                       sensors=sensors, seed=4)
        hw = daemon.open(sensors)
        controller = DriveController(hw, clock, DriveConfig().for_cell(0.1),
                                     start=Pose.at((3, 1), Direction.RIGHT), sensors=sensors,
                                     walls=world.field())
        told: list[str] = []
        controller.on_blocked = told.append
        bridge = asyncio.create_task(drive_from_pins(daemon.d, sim, clock.now, t0, PINS, _sensed(sim, lunas)))
        loop = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(Move.FORWARD, Pose.at((3, 25), Direction.RIGHT)))
        try:
            await until(lambda: "blocked" in told, 30, "the robot held up by the person")
            await until(lambda: abs(sim.speed_m_s) < 1e-3, 10, "the robot standing")
            gap = world.clearance(sim.pose.x, sim.pose.y, clock.now()) * 0.1 - sim.params.body_radius_m
            person.clear_s = clock.now()  # they step away
            await asyncio.wait_for(move, 30)
            return told, gap, sim.pose.x
        finally:
            for task in (move, loop, bridge):
                task.cancel()
            hw.close()
            daemon.d.kill()

    told, gap, x = asyncio.run(go())
    assert told[0] == "blocked" and gap >= 0.05
    assert abs(x - 25.5) < 0.1  # on its cell, once the way was clear
