"""One behaviour suite for every backend: the simulator, pigpio through the real ``pigpio`` client
against an emulated pigpiod, and lgpio through the real ``rgpio`` client against an emulated rgpiod.

Each backend sits in a rig that can read what its pins do (or, for the simulator, what its motors
get), feed it encoder edges, and break it the ways a daemon breaks.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib.util
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fake_pigpiod import FakePigpiod
from fake_rgpiod import FakeRgpiod
from waiting import until

from gridcourier.runtime.config import PinConfig
from gridcourier.runtime.hardware.hardware import Hardware, HardwareError
from gridcourier.runtime.motion.clock import MonotonicClock, SimulatedClock

PINS = PinConfig(estop=22)
MOTOR_PINS = (PINS.ena, PINS.enb, PINS.in1, PINS.in2, PINS.in3, PINS.in4)
EXE = str(Path(sys.executable).parent / "gridcourier")


class Rig:
    """A backend and what can be seen and done around it."""

    name: str
    daemon: Any = None

    def open(self) -> Hardware:
        raise NotImplementedError

    def duty(self) -> tuple[float, float]:
        """Each side's signed duty as the motors get it."""
        raise NotImplementedError

    def motor_pins_low(self) -> bool:
        """Every motor pin at zero (direction low, no PWM)."""
        return self.duty() == (0.0, 0.0)

    async def edges(self, gpio: int, count: int) -> None:
        """``count`` encoder edges on ``gpio``."""
        raise NotImplementedError

    def debounce_us(self, gpio: int) -> int:
        raise NotImplementedError

    def hold(self, gpio: int, level: int) -> None:
        """The outside world holds an input at ``level`` (the e-stop button)."""
        raise NotImplementedError

    def refuse(self) -> None:
        """The daemon starts refusing the motor commands."""
        raise NotImplementedError


def _signed(level: float, a: int, b: int) -> float:
    return level if a and not b else -level if b and not a else 0.0


class PigpioRig(Rig):
    name = "pigpio"

    def __init__(self) -> None:
        pytest.importorskip("pigpio")
        self.daemon = FakePigpiod()

    START_TICK = (1 << 32) - 3_000  # 3 ms before pigpio's 32-bit microsecond tick wraps

    def open(self) -> Hardware:
        from gridcourier.runtime.hardware.pigpio_backend import PigpioHardware

        self.daemon.tick = self.START_TICK
        return PigpioHardware(PINS, MonotonicClock(), port=self.daemon.port, connect_attempts=1)

    def _side(self, en: int, a: int, b: int) -> float:
        pwm = self.daemon.pin(en).hw_pwm
        return _signed(pwm[1] / 1e6 if pwm else 0.0, self.daemon.pin(a).level, self.daemon.pin(b).level)

    def duty(self) -> tuple[float, float]:
        return self._side(PINS.ena, PINS.in1, PINS.in2), self._side(PINS.enb, PINS.in3, PINS.in4)

    def motor_pins_low(self) -> bool:
        return all(self.daemon.pin(g).level == 0 for g in MOTOR_PINS) and self.duty() == (0.0, 0.0)

    async def edges(self, gpio: int, count: int) -> None:
        for i in range(count):  # across the wraparound: ..., 4294966296, 0, 1000, ...
            self.daemon.edge(gpio, tick=self.START_TICK + (i + 1) * 1_000)

    def debounce_us(self, gpio: int) -> int:
        return self.daemon.pin(gpio).glitch_us

    def hold(self, gpio: int, level: int) -> None:
        if self.daemon.pin(gpio).level != level:
            self.daemon.edge(gpio)

    def refuse(self) -> None:
        self.daemon.fail_commands |= {"HP", "PWM"}


class LgpioRig(Rig):
    name = "lgpio"

    def __init__(self) -> None:
        pytest.importorskip("rgpio")
        self.daemon = FakeRgpiod(input_level={PINS.estop: 0})  # the button closed: released

    def open(self) -> Hardware:
        from gridcourier.runtime.hardware.lgpio_backend import LgpioHardware

        return LgpioHardware(PINS, MonotonicClock(), host="127.0.0.1", port=self.daemon.port)

    def duty(self) -> tuple[float, float]:
        d = self.daemon
        return (_signed(d.duty_of(PINS.ena), d.pin(PINS.in1).level, d.pin(PINS.in2).level),
                _signed(d.duty_of(PINS.enb), d.pin(PINS.in3).level, d.pin(PINS.in4).level))

    def motor_pins_low(self) -> bool:
        d = self.daemon
        return all(d.pin(g).level == 0 and d.pin(g).pwm is None for g in MOTOR_PINS)

    async def edges(self, gpio: int, count: int) -> None:
        for i in range(count):  # nanosecond stamps past 32 bits, in the kernel's clock
            self.daemon.edge(gpio, timestamp_ns=time.monotonic_ns() - (count - i) * 1_000_000)

    def debounce_us(self, gpio: int) -> int:
        return self.daemon.pin(gpio).debounce_us

    def hold(self, gpio: int, level: int) -> None:
        if self.daemon.pin(gpio).level != level:
            self.daemon.edge(gpio)

    def refuse(self) -> None:
        self.daemon.fail_commands |= {"PX"}


class SimRig(Rig):
    name = "sim"

    def open(self) -> Hardware:
        from gridcourier.runtime.hardware.sim import SimRobot

        self.clock = SimulatedClock()
        self.sim = SimRobot(self.clock, seed=1)
        return self.sim

    def duty(self) -> tuple[float, float]:
        return self.sim.duty

    async def edges(self, gpio: int, count: int) -> None:
        # the simulator's edges come from its wheels: turn that side until `count` more have passed
        side = 0 if gpio == PINS.encoder_left else 1

        def ticks() -> int:
            reading = self.sim.read_encoders()
            return (reading.left_ticks, reading.right_ticks)[side]

        target = ticks() + count
        self.sim.set_duty(*((0.6, 0.0) if side == 0 else (0.0, 0.6)))
        while ticks() < target:
            await self.clock.sleep_until(self.clock.now() + 0.001)
        self.sim.stop()


RIGS = {"sim": SimRig, "pigpio": PigpioRig, "lgpio": LgpioRig}


@pytest.fixture(params=list(RIGS))
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    made = RIGS[request.param]()
    yield made
    if made.daemon is not None:
        made.daemon.kill()


def daemon_only(rig: Rig) -> None:
    if rig.daemon is None:
        pytest.skip("the simulator has no daemon and no pins")


def test_duty_reaches_the_motors_with_the_right_direction_and_stop_zeroes_them(rig: Rig) -> None:
    async def go() -> None:
        hw = rig.open()
        assert rig.motor_pins_low()
        for duty in ((0.5, -0.25), (-1.0, 1.0), (0.3, 0.0)):
            hw.set_duty(*duty)
            await until(lambda d=duty: rig.duty() == pytest.approx(d, abs=1e-3), 2, f"duty {duty}")
        hw.set_duty(2.0, -3.0)  # clamped
        await until(lambda: rig.duty() == pytest.approx((1.0, -1.0)), 2, "clamped duty")
        hw.stop()
        if rig.daemon is not None:  # a stop is confirmed: the pins are low once it returns
            assert rig.motor_pins_low()
        await until(rig.motor_pins_low, 2, "motors stopped")
        hw.close()
        hw.close()  # twice is fine

    asyncio.run(go())


def test_edges_are_counted_with_their_times_on_the_control_clock(rig: Rig) -> None:
    async def go() -> None:
        hw = rig.open()
        await rig.edges(PINS.encoder_left, 5)
        await rig.edges(PINS.encoder_right, 3)
        if isinstance(rig, SimRig):  # the wheels coast a little after the duty is cut
            reading = hw.read_encoders()
            assert reading.left_ticks >= 5 and reading.right_ticks >= 3
        else:
            await until(lambda: (hw.read_encoders().left_ticks, hw.read_encoders().right_ticks) == (5, 3),
                        2, "the edges to be counted", every_s=0.005)
        reading = hw.read_encoders()
        now = (rig.clock if isinstance(rig, SimRig) else MonotonicClock()).now()
        assert reading.left_edge_s is not None and reading.right_edge_s is not None
        assert now - 0.5 <= reading.left_edge_s <= now + 0.01
        if rig.daemon is not None:
            assert rig.debounce_us(PINS.encoder_left) == PINS.glitch_filter_us
            assert rig.debounce_us(PINS.estop) == PINS.estop_filter_us
        hw.close()

    asyncio.run(go())


def test_the_estop_input_reads_pressed_when_open_or_cut(rig: Rig) -> None:
    daemon_only(rig)

    async def go() -> None:
        hw = rig.open()
        rig.hold(PINS.estop, 0)
        await until(lambda: not hw.estop_pressed(), 2, "released")
        rig.hold(PINS.estop, 1)  # the button opens (or its wire is cut): the pull-up wins
        await until(hw.estop_pressed, 2, "pressed")
        hw.close()

    asyncio.run(go())


def test_a_refused_command_zeroes_the_motors_and_raises(rig: Rig) -> None:
    daemon_only(rig)

    async def go() -> None:
        hw = rig.open()
        hw.set_duty(0.6, 0.6)
        rig.refuse()
        with pytest.raises(HardwareError, match=r"refused|failed"):
            hw.set_duty(0.2, 0.2)
        assert all(rig.daemon.pin(g).level == 0 for g in (PINS.in1, PINS.in2, PINS.in3, PINS.in4))
        with pytest.raises(HardwareError, match="closed"):
            hw.set_duty(0.1, 0.1)
        hw.stop()  # a no-op now, never an exception
        hw.close()

    asyncio.run(go())


def test_a_dead_daemon_is_a_hardware_error(rig: Rig) -> None:
    daemon_only(rig)

    async def go() -> None:
        hw = rig.open()
        rig.daemon.kill()
        with pytest.raises(HardwareError):
            for _ in range(3):  # the first call may still find the socket's buffer
                hw.set_duty(0.4, 0.4)
                hw.read_encoders()
                await asyncio.sleep(0.05)
        hw.stop()
        hw.close()

    asyncio.run(go())


@contextlib.contextmanager
def runtime_driving(backend: str, tmp_path: Path) -> Iterator[tuple[Rig, subprocess.Popen[str], Path]]:
    """``gridcourier runtime`` on ``backend``'s emulated daemon, driving a polled three-move plan:
    yields once the left motor is driving (the rig, the process, its config); the process and the
    daemon are gone after the block."""
    from http_fixture import Reply, Script, http_server

    rig = RIGS[backend]()
    conf = tmp_path / "pi.toml"
    port_key = "pigpio_port" if backend == "pigpio" else 'rgpiod_host = "127.0.0.1"\nrgpiod_port'
    conf.write_text(f'backend = "{backend}"\n{port_key} = {rig.daemon.port}\npoll_interval_s = 0.2\n'
                    "[drive]\nstall_s = 30\n")
    script = Script([Reply(200, b'{"array": ["2", "2", "2"]}', {"Content-Type": "application/json"})])
    try:
        with http_server(script) as base:
            proc = subprocess.Popen([EXE, "runtime", "--config", str(conf), "--jsonblob",
                                     f"{base}/api/jsonBlob/1"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                deadline = time.monotonic() + 15
                while time.monotonic() < deadline and rig.duty()[0] <= 0:
                    time.sleep(0.02)
                assert rig.duty()[0] > 0, "the runtime never drove"
                yield rig, proc, conf
            finally:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait(timeout=10)
    finally:
        rig.daemon.kill()


@pytest.mark.reliability
@pytest.mark.parametrize("backend", ["pigpio", "lgpio"])
def test_sigterm_while_driving_leaves_every_motor_pin_at_zero(backend: str, tmp_path: Path) -> None:
    """The installed runtime on each daemon backend, driving a polled plan; SIGTERM zeroes every
    motor pin before the process exits."""
    with runtime_driving(backend, tmp_path) as (rig, proc, _):
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 0, err
        assert rig.motor_pins_low()


@pytest.mark.reliability
def test_the_runtime_ends_with_status_2_and_one_line_when_rgpiod_dies(tmp_path: Path) -> None:
    pytest.importorskip("rgpio")
    with FakeRgpiod() as daemon:
        conf = tmp_path / "pi.toml"
        conf.write_text(f'backend = "lgpio"\nrgpiod_host = "127.0.0.1"\nrgpiod_port = {daemon.port}\n')
        proc = subprocess.Popen([EXE, "runtime", "--config", str(conf)], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and daemon.pin(PINS.encoder_left).claim != "alert":
                time.sleep(0.05)
            assert daemon.pin(PINS.encoder_left).claim == "alert", "the runtime never set up its encoders"
            daemon.kill()
            _, err = proc.communicate(timeout=15)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 2, err
    assert "lg failed to" in err and "Traceback" not in err, err


def test_auto_picks_lgpio_on_a_pi_5_and_pigpio_where_pigpiod_runs() -> None:
    from gridcourier.runtime.config import RuntimeConfig
    from gridcourier.runtime.hardware.backends import choose_backend

    with FakePigpiod() as pigpiod:
        config = RuntimeConfig(backend="auto", pigpio_port=pigpiod.port)
        assert choose_backend(config, model="Raspberry Pi 5 Model B Rev 1.0") == "lgpio"
        assert choose_backend(config, model="Raspberry Pi 4 Model B Rev 1.4") == "pigpio"
    from mosquitto import free_port

    nobody = RuntimeConfig(backend="auto", pigpio_port=free_port())
    assert choose_backend(nobody, model="Raspberry Pi 4 Model B Rev 1.4") == "lgpio"  # no pigpiod
    assert choose_backend(RuntimeConfig(backend="pigpio"), model="Raspberry Pi 5") == "pigpio"


def test_the_state_names_the_backend_auto_chose(tmp_path: Path) -> None:
    """``--backend auto`` with no pigpiod: lgpio (here through rgpiod), and the state says so."""
    pytest.importorskip("rgpio")

    from mosquitto import mosquitto

    with FakeRgpiod() as daemon, mosquitto(tmp_path) as port:
        conf = tmp_path / "pi.toml"
        conf.write_text(f'rgpiod_host = "127.0.0.1"\nrgpiod_port = {daemon.port}\npigpio_port = 1\n'
                        'robot_id = "auto1"\n')
        proc = subprocess.Popen([EXE, "runtime", "--config", str(conf), "--backend", "auto", "--mqtt",
                                 f"mqtt://127.0.0.1:{port}"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        try:
            done = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(port), "-t",
                                   "gridcourier/auto1/state", "-C", "1", "-W", "15"],
                                  capture_output=True, text=True, check=False)
            assert json.loads(done.stdout)["backend"] == "lgpio", done.stdout
        finally:
            proc.send_signal(signal.SIGTERM)
            proc.communicate(timeout=15)


@pytest.mark.reliability
@pytest.mark.parametrize("backend", ["pigpio", "lgpio"])
def test_motors_off_zeroes_the_pins_a_killed_runtime_left_driving(backend: str, tmp_path: Path) -> None:
    """SIGKILL leaves the motors driving (pigpiod keeps its PWM; a freed lg line keeps its level);
    ``gridcourier motors-off`` (the unit's ExecStopPost) zeroes them on the configured backend."""
    with runtime_driving(backend, tmp_path) as (rig, proc, conf):
        proc.kill()
        proc.wait(timeout=10)
        if backend == "lgpio":  # until rgpiod has seen the connection go and freed its lines
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and rig.daemon.pin(PINS.ena).claim is not None:
                time.sleep(0.01)
            assert rig.daemon.pin(PINS.ena).claim is None
        assert not rig.motor_pins_low(), "a killed runtime left the motors stopped: nothing to test"
        done = subprocess.run([EXE, "motors-off", "--config", str(conf), "--json"], capture_output=True,
                              text=True, timeout=30, check=False)
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout)["backend"] == backend
        assert rig.motor_pins_low()


@pytest.mark.parametrize("command", ["calibrate", "doctor"])
def test_on_a_real_backend_without_a_terminal_the_tools_say_so_in_one_line(command: str,
                                                                          tmp_path: Path) -> None:
    rig = PigpioRig()
    try:
        conf = tmp_path / "pi.toml"
        conf.write_text(f'backend = "pigpio"\npigpio_port = {rig.daemon.port}\n')
        done = subprocess.run([EXE, command, "--config", str(conf)], stdin=subprocess.DEVNULL,
                              capture_output=True, text=True, timeout=30, check=False)
        assert done.returncode == 2, done.stderr
        assert done.stderr.count("\n") == 1 and "give --yes to ask nothing" in done.stderr, done.stderr
        assert rig.motor_pins_low()
    finally:
        rig.daemon.kill()


def test_a_gpio_chip_that_cannot_be_opened_says_what_to_check() -> None:
    """lgpio's "can not open gpiochip" came with no hint of the chip number, the drop-in or the group."""
    from gridcourier.runtime.hardware.hardware import HardwareError
    from gridcourier.runtime.hardware.lgpio_backend import LgpioHardware

    pytest.importorskip("rgpio")
    daemon = FakeRgpiod()
    try:
        with pytest.raises(HardwareError, match="lgpio_chip = 3") as remote:
            LgpioHardware(PINS, MonotonicClock(), chip=3, host="127.0.0.1", port=daemon.port)
        assert "\n" not in str(remote.value)
    finally:
        daemon.kill()
    if importlib.util.find_spec("lgpio") is None or Path("/dev/gpiochip7").exists():
        return
    with pytest.raises(HardwareError, match=r"lgpio-local\.conf") as local:  # lg in this process
        LgpioHardware(PINS, MonotonicClock(), chip=7)
    assert "gpio group" in str(local.value) and "/dev/gpiochip7" in str(local.value)
