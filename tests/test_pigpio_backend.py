"""The pigpio backend, through the real pigpio client library, against an emulated pigpiod."""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

pigpio = pytest.importorskip("pigpio")

from fake_pigpiod import FakePigpiod, drive_from_pins  # noqa: E402
from waiting import until  # noqa: E402

from gridcourier.runtime.config import PinConfig  # noqa: E402
from gridcourier.runtime.hardware.hardware import HardwareError  # noqa: E402
from gridcourier.runtime.hardware.pigpio_backend import PigpioHardware  # noqa: E402
from gridcourier.runtime.motion.clock import MonotonicClock  # noqa: E402

PINS = PinConfig()
EXE = str(Path(sys.executable).parent / "gridcourier")


@pytest.fixture
def daemon() -> Iterator[FakePigpiod]:
    with FakePigpiod() as d:
        yield d


async def settle(condition: Callable[[], object], timeout_s: float = 2.0) -> None:
    """Let the callback thread's edges reach the loop; fail if they never do."""
    await until(condition, timeout_s, "the encoder edges to reach the loop", every_s=0.005)


def open_backend(daemon: FakePigpiod, pins: PinConfig = PINS) -> PigpioHardware:
    return PigpioHardware(pins, MonotonicClock(), port=daemon.port, connect_attempts=1)


def test_setup_configures_pins_filters_and_stops(daemon: FakePigpiod) -> None:
    async def go() -> None:
        hw = open_backend(daemon)
        for gpio in (PINS.in1, PINS.in2, PINS.in3, PINS.in4, PINS.ena, PINS.enb):
            assert daemon.pin(gpio).mode == pigpio.OUTPUT and daemon.pin(gpio).level == 0
        for gpio in (PINS.encoder_left, PINS.encoder_right):
            state = daemon.pin(gpio)
            assert state.mode == pigpio.INPUT and state.pud == pigpio.PUD_UP
            assert state.glitch_us == PINS.glitch_filter_us
        hw.close()

    asyncio.run(go())


def test_duty_sets_direction_pins_and_hardware_pwm(daemon: FakePigpiod) -> None:
    async def go() -> None:
        hw = open_backend(daemon)
        hw.set_duty(0.5, -0.25)
        assert (daemon.pin(PINS.in1).level, daemon.pin(PINS.in2).level) == (1, 0)
        assert (daemon.pin(PINS.in3).level, daemon.pin(PINS.in4).level) == (0, 1)
        assert daemon.pin(PINS.ena).hw_pwm == (PINS.pwm_hz, 500_000)
        assert daemon.pin(PINS.enb).hw_pwm == (PINS.pwm_hz, 250_000)
        hw.stop()
        assert daemon.pin(PINS.ena).hw_pwm == (PINS.pwm_hz, 0)
        assert all(daemon.pin(g).level == 0 for g in (PINS.in1, PINS.in2, PINS.in3, PINS.in4))
        hw.close()

    asyncio.run(go())


def test_software_pwm_when_hardware_pwm_is_off(daemon: FakePigpiod) -> None:
    pins = PinConfig(hardware_pwm=False, ena=23, enb=24, pwm_hz=2000, pwm_range=400)

    async def go() -> None:
        hw = open_backend(daemon, pins)
        assert daemon.pin(23).pwm_freq == 2000 and daemon.pin(23).pwm_range == 400
        hw.set_duty(1.0, 0.5)
        assert daemon.pin(23).pwm_duty == 400 and daemon.pin(24).pwm_duty == 200
        hw.close()

    asyncio.run(go())


def test_encoder_edges_are_counted_with_times_across_tick_wraparound(daemon: FakePigpiod) -> None:
    async def go() -> None:
        daemon.tick = (1 << 32) - 30_000  # 30 ms before the 32-bit tick wraps
        hw = open_backend(daemon)
        start = hw.read_encoders()
        assert (start.left_ticks, start.right_ticks) == (0, 0) and start.left_edge_s is None
        ticks = [(1 << 32) - 20_000, (1 << 32) - 10_000, 0, 10_000]  # the last two after the wrap
        for t in ticks:
            daemon.edge(PINS.encoder_left, tick=t)
        daemon.edge(PINS.encoder_right, tick=10_000)
        await settle(lambda: hw.read_encoders().left_ticks == 4 and hw.read_encoders().right_ticks == 1)
        reading = hw.read_encoders()
        assert (reading.left_ticks, reading.right_ticks) == (4, 1)
        assert reading.left_edge_s is not None and reading.right_edge_s is not None
        # 40 ms after the first edge, across the wrap, and both sides agree on the last edge's time.
        assert reading.left_edge_s == pytest.approx(reading.right_edge_s, abs=1e-9)
        first_offset = ((1 << 32) - 20_000) - ((1 << 32) - 30_000)
        assert reading.left_edge_s - hw._clock_base == pytest.approx((first_offset + 30_000) / 1e6)
        hw.close()

    asyncio.run(go())


@pytest.mark.reliability
def test_daemon_death_raises_hardware_error(daemon: FakePigpiod) -> None:
    async def go() -> None:
        hw = open_backend(daemon)
        hw.set_duty(0.4, 0.4)
        daemon.kill()
        with pytest.raises(HardwareError, match="pigpio failed to"):
            for _ in range(3):
                hw.read_encoders()
                hw.set_duty(0.1, 0.2)

    asyncio.run(go())


def test_refused_command_stops_the_motors_and_raises(daemon: FakePigpiod) -> None:
    async def go() -> None:
        hw = open_backend(daemon)
        hw.set_duty(0.6, 0.6)
        daemon.fail_commands.add("HP")
        with pytest.raises(HardwareError, match="pigpio failed to set hardware PWM"):
            hw.set_duty(0.3, 0.3)
        assert daemon.pin(PINS.ena).level == 0 and daemon.pin(PINS.in1).level == 0

    asyncio.run(go())


def test_no_daemon_fails_after_retries_with_a_clear_message() -> None:
    daemon = FakePigpiod()
    port = daemon.port
    daemon.kill()

    async def go() -> None:
        with pytest.raises(HardwareError, match=f"cannot connect to pigpiod at 127.0.0.1:{port} after 2"):
            PigpioHardware(PINS, MonotonicClock(), port=port, connect_attempts=2, retry_delay_s=0.01)

    asyncio.run(go())


def test_pin_config_validation() -> None:
    from gridcourier.errors import ConfigError

    with pytest.raises(ConfigError, match="ena GPIO 5 has no hardware PWM"):
        PinConfig(ena=5, in1=22)
    with pytest.raises(ConfigError, match="in1 shares GPIO 5 with another pin"):
        PinConfig(in2=5)
    with pytest.raises(ConfigError, match="encoder_left must be a BCM GPIO number 0-27, got 40"):
        PinConfig(encoder_left=40)


@pytest.mark.slow
def test_drive_through_pigpio_and_the_emulated_daemon(daemon: FakePigpiod) -> None:
    """The real controller, the real pigpio client, an emulated pigpiod and a simulated robot."""
    from gridcourier.grid import Direction
    from gridcourier.runtime.config import DriveConfig
    from gridcourier.runtime.hardware.sim import SimRobot
    from gridcourier.runtime.motion.drive import drive

    async def go() -> tuple[float, float]:
        clock = MonotonicClock()
        t0 = clock.now()
        daemon.tick = 1_000_000
        hw = open_backend(daemon)
        sim = SimRobot(clock, cell=(0, 0), heading=Direction.RIGHT, seed=2)
        bridge = asyncio.create_task(drive_from_pins(daemon, sim, clock.now, t0, PINS))
        try:
            cell, _, _ = await drive(hw, clock, DriveConfig(), [2, 2], (0, 0), Direction.RIGHT)
        finally:
            bridge.cancel()
            hw.close()
        assert cell == (0, 2)
        return sim.pose.x, sim.pose.y

    x, y = asyncio.run(go())
    assert abs(x - 2.5) < 0.15 and abs(y - 0.5) < 0.15


@pytest.mark.reliability
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_service_on_pigpio_stops_motors_on_a_signal(daemon: FakePigpiod, tmp_path: Path,
                                                    sig: signal.Signals) -> None:
    """The installed runtime on the pigpio backend, driving a polled plan; SIGTERM or SIGINT zeroes
    every motor pin before the process exits."""
    from http_fixture import Reply, Script, http_server

    conf = tmp_path / "pi.toml"
    conf.write_text(f"pigpio_port = {daemon.port}\npoll_interval_s = 0.2\n[drive]\nstall_s = 30\n")
    script = Script([Reply(200, b'{"array": ["2", "2", "2"]}', {"Content-Type": "application/json"})])
    with http_server(script) as base:
        proc = subprocess.Popen([EXE, "runtime", "--config", str(conf), "--backend", "pigpio",
                                 "--jsonblob", f"{base}/api/jsonBlob/1"], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and not (daemon.pin(PINS.ena).hw_pwm or (0, 0))[1]:
                time.sleep(0.02)
            pwm = daemon.pin(PINS.ena).hw_pwm
            assert pwm is not None and pwm[1] > 0 and daemon.pin(PINS.in1).level == 1  # driving
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=15)
            assert proc.returncode == 0, err
        finally:
            if proc.poll() is None:
                proc.kill()
    for gpio in (PINS.in1, PINS.in2, PINS.in3, PINS.in4):
        assert daemon.pin(gpio).level == 0
    for gpio in (PINS.ena, PINS.enb):
        assert daemon.pin(gpio).hw_pwm == (PINS.pwm_hz, 0)


@pytest.mark.reliability
def test_service_ends_nonzero_when_pigpiod_dies(daemon: FakePigpiod, tmp_path: Path) -> None:
    conf = tmp_path / "pi.toml"
    conf.write_text(f"pigpio_port = {daemon.port}\n")
    proc = subprocess.Popen([EXE, "runtime", "--config", str(conf), "--backend", "pigpio"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline and daemon.pin(PINS.encoder_left).glitch_us == 0:
            time.sleep(0.05)
        assert daemon.pin(PINS.encoder_left).glitch_us > 0, "the runtime never set up its encoders"
        daemon.kill()
        _, err = proc.communicate(timeout=15)
        assert proc.returncode == 2
        assert "pigpio failed to" in err and "Traceback" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
