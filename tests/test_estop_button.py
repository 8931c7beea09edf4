"""The hardware e-stop button: a normally-closed input latches the e-stop within one control
period whatever the network is doing, and ``resume`` is refused while it reads pressed."""

from __future__ import annotations

import asyncio
import contextlib
from pathlib import Path
from typing import Any

import pytest
from mosquitto import free_port
from robots import has_event
from waiting import until

from gridcourier.errors import ConfigError
from gridcourier.grid import Direction
from gridcourier.launch.robot import assemble
from gridcourier.protocol import Plan
from gridcourier.runtime.config import PinConfig, RuntimeConfig, load_runtime_config
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.motion.clock import MonotonicClock, SimulatedClock

pytestmark = pytest.mark.reliability


def test_pressed_mid_move_the_motors_stop_within_one_period_with_the_link_down() -> None:
    async def go() -> dict[str, Any]:
        clock = SimulatedClock()
        sim = SimRobot(clock, seed=1)
        # a broker that is not there: the link keeps failing; the button must not care
        robot = assemble(RuntimeConfig(robot_id="button-bot", mqtt_url=f"mqtt://127.0.0.1:{free_port()}"),
                         sim, clock)
        service = robot.service
        zero_at: list[float] = []
        set_duty = sim.set_duty

        def noting(left: float, right: float) -> None:
            moving = sim.duty != (0.0, 0.0)
            set_duty(left, right)
            if moving and sim.duty == (0.0, 0.0):
                zero_at.append(clock.now())

        sim.set_duty = noting  # type: ignore[method-assign]
        task = asyncio.create_task(service.run(robot.tasks))
        try:
            service.submit_plan(Plan(directions=(Direction.RIGHT,) * 6, start=(0, 0), plan_id="far"), "test")
            while sim.duty == (0.0, 0.0):
                await clock.sleep_until(clock.now() + 0.005)
            await clock.sleep_until(clock.now() + 0.35)  # well into the first move
            assert sim.duty != (0.0, 0.0) and robot.link is not None and not robot.link.connected
            zero_at.clear()
            pressed_at = clock.now()
            sim.button_pressed = True
            while not zero_at:
                assert clock.now() - pressed_at < 1.0, "the button never stopped the motors"
                await clock.sleep_until(clock.now() + 0.001)
            result = {"latency": zero_at[0] - pressed_at, "state": service.state}
            await clock.sleep_until(clock.now() + 0.1)
            service.command("resume")  # refused: the button still reads pressed
            result["after refused resume"] = service.state
            result["rejected"] = has_event(service, "command_rejected")
            result["stopped by button"] = any(e.get("reason") == "estop button" for e in service.events)
            sim.button_pressed = False
            service.command("resume")
            result["after release"] = service.state
            return result
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    got = asyncio.run(go())
    assert 0 <= got["latency"] <= 1 / 50 + 1e-9, got  # one control period at 50 Hz
    assert got["state"] == "estop" and got["stopped by button"]
    assert got["after refused resume"] == "estop" and got["rejected"]
    assert got["after release"] == "idle"


def test_the_button_through_pigpio_and_the_emulated_daemon() -> None:
    pigpio = pytest.importorskip("pigpio")
    from fake_pigpiod import FakePigpiod

    from gridcourier.runtime.config import DriveConfig
    from gridcourier.runtime.hardware.pigpio_backend import PigpioHardware
    from gridcourier.runtime.motion.control import DriveController
    from gridcourier.runtime.motion.odometry import Pose

    pins = PinConfig(estop=22)

    async def go(daemon: FakePigpiod) -> None:
        clock = MonotonicClock()
        hw = PigpioHardware(pins, clock, port=daemon.port, connect_attempts=1)
        state = daemon.pin(22)
        assert state.mode == pigpio.INPUT and state.pud == pigpio.PUD_UP
        assert state.glitch_us == pins.estop_filter_us
        assert not hw.estop_pressed()  # closed contact: low
        controller = DriveController(hw, clock, DriveConfig(), start=Pose.at((0, 0), Direction.RIGHT))
        told: list[bool] = []
        controller.on_button = lambda: told.append(True)
        loop = asyncio.create_task(controller.run())
        try:
            hw.set_duty(0.6, 0.6)
            assert daemon.pin(pins.ena).hw_pwm is not None and daemon.pin(pins.ena).hw_pwm[1] > 0
            daemon.edge(22)  # the contact opens: pressed, or the wire was cut
            await until(lambda: told, 2, "the button to latch the e-stop", every_s=0.002)
            assert hw.estop_pressed()
            for gpio in (pins.ena, pins.enb, pins.in1, pins.in2, pins.in3, pins.in4):
                pwm = daemon.pin(gpio).hw_pwm
                assert daemon.pin(gpio).level == 0 and (pwm is None or pwm[1] == 0), gpio
        finally:
            loop.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await loop
            hw.close()

    with FakePigpiod() as daemon:
        asyncio.run(go(daemon))


def test_the_button_is_configured_in_the_pins_table(tmp_path: Path) -> None:
    path = tmp_path / "runtime.toml"
    path.write_text('robot_id = "b1"\n[pins]\nestop = 22\nestop_filter_us = 2000\n')
    config = load_runtime_config(str(path))
    assert config.pins.estop == 22 and config.pins.estop_filter_us == 2000
    assert PinConfig().estop is None
    with pytest.raises(ConfigError, match="shares GPIO 17 with another pin"):
        PinConfig(estop=17)  # the left encoder's
    with pytest.raises(ConfigError, match="estop must be a BCM GPIO number"):
        PinConfig(estop=40)
