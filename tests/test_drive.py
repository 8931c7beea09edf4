"""The encoder-PID drive on the simulated robot: accuracy, the PID's worth, stalls, e-stops."""

from __future__ import annotations

import asyncio
import math
import statistics

import pytest
from blocking import run_without

from gridcourier.decoder import Move
from gridcourier.grid import Direction
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.sim import SimParams, SimRobot
from gridcourier.runtime.hardware.sim_drive import drive_simulated
from gridcourier.runtime.hardware.sim_sensors import FLOORS
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.motion.control import DriveController, EStopError, SpeedEstimator, StallError
from gridcourier.runtime.motion.drive import drive
from gridcourier.runtime.motion.odometry import Pose

# A 10-move course with five turns (right, left, left, right, right).
ROUTE = [2, 2, 3, 3, 2, 2, 1, 2, 3, 3]
START = (2, 0)
#: The floor the robot was calibrated on: where the encoders alone are enough for this course.
CALIBRATED = SimParams(floor=FLOORS["calibrated"])


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
@pytest.mark.parametrize(("floor", "sensors"), [("calibrated", "none"), ("default", "gyro,lines")])
def test_pid_drive_lands_on_every_cell(seed: int, floor: str, sensors: str) -> None:
    report = drive_simulated(ROUTE, START, Direction.RIGHT, seed=seed, params=SimParams(floor=FLOORS[floor]),
                             sensors=SensorConfig.of(sensors))
    assert report.arrived
    assert report.max_cell_error_cells <= 0.2
    assert report.final_error_cells <= 0.1
    assert report.heading_error_deg <= 5.0


def test_without_pid_the_robot_ends_at_least_3x_further_off() -> None:
    seeds = range(5)
    with_pid = [drive_simulated(ROUTE, START, Direction.RIGHT, seed=s, params=CALIBRATED).final_error_cells
                for s in seeds]
    without = [drive_simulated(ROUTE, START, Direction.RIGHT, seed=s, use_pid=False,
                               params=CALIBRATED).final_error_cells for s in seeds]
    assert statistics.mean(without) >= 3 * statistics.mean(with_pid)


def test_simulated_robot_is_imbalanced_and_seeded() -> None:
    clock = SimulatedClock()
    a, b = SimRobot(clock, seed=1), SimRobot(clock, seed=1)
    assert a.gain == b.gain and a.gain[0] != a.gain[1]
    assert all(0.9 <= g <= 1.1 for g in a.gain)


def test_spin_turn_mode_and_pivot_mode_both_turn() -> None:
    for mode in ("spin", "pivot"):
        report = drive_simulated([3], (0, 0), Direction.RIGHT, config=DriveConfig(turn_mode=mode))
        assert report.heading_error_deg < 5.0, mode


class JammedRobot(SimRobot):
    """A simulated robot whose left wheel jams after ``jam_at_s`` (an injected motor fault)."""

    jam_at_s = 0.5

    def _target_omega(self, side: int) -> float:
        if side == 0 and self._t >= self.jam_at_s:
            self._omega[0] = 0.0
            return 0.0
        return super()._target_omega(side)


@pytest.mark.reliability
def test_stall_stops_the_motors_within_300_ms() -> None:
    async def go() -> tuple[float, SimRobot]:
        clock = SimulatedClock()
        robot = JammedRobot(clock, seed=0)
        with pytest.raises(StallError, match="left wheel stalled"):
            await drive(robot, clock, DriveConfig(stall_s=0.25), [2, 2, 2], (0, 0), Direction.RIGHT)
        return clock.now(), robot

    stopped_at, robot = asyncio.run(go())
    assert robot.duty == (0.0, 0.0)
    last_ticking = JammedRobot.jam_at_s
    assert stopped_at - last_ticking <= 0.3 + 0.02


def test_estop_zeroes_motors_at_once_and_fails_the_move() -> None:
    async def go() -> None:
        clock = SimulatedClock()
        robot = SimRobot(clock, seed=0)
        controller = DriveController(robot, clock, DriveConfig(), start=Pose.at((0, 0), Direction.RIGHT))
        loop_task = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(Move.FORWARD, Pose.at((0, 3), Direction.RIGHT)))
        await clock.sleep_until(0.5)
        assert robot.duty != (0.0, 0.0)
        controller.emergency_stop()
        assert robot.duty == (0.0, 0.0)
        with pytest.raises(EStopError):
            await move
        with pytest.raises(EStopError, match="resume first"):
            await controller.execute(Move.FORWARD, Pose.at((0, 3), Direction.RIGHT))
        loop_task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await loop_task
        assert robot.duty == (0.0, 0.0)

    asyncio.run(go())


def test_control_loop_keeps_its_rate_on_absolute_deadlines() -> None:
    async def go() -> DriveController:
        clock = SimulatedClock()
        robot = SimRobot(clock, seed=0)
        controller = DriveController(robot, clock, DriveConfig(), record_periods=True)
        task = asyncio.create_task(controller.run())
        await clock.sleep_until(2.0)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return controller

    controller = asyncio.run(go())
    periods = controller.stats.periods_s[1:]
    assert len(periods) >= 95
    assert max(abs(p - 0.02) for p in periods) < 1e-9


def test_simulated_clock_wakes_sleepers_in_deadline_order() -> None:
    async def go() -> list[tuple[str, float]]:
        clock = SimulatedClock()
        log: list[tuple[str, float]] = []

        async def ticker(name: str, period: float, until: float) -> None:
            t = 0.0
            while t + period <= until:
                t += period
                await clock.sleep_until(t)
                log.append((name, clock.now()))

        async with asyncio.TaskGroup() as tg:
            tg.create_task(ticker("fast", 0.02, 0.1))
            tg.create_task(ticker("slow", 0.05, 0.1))
        return log

    log = asyncio.run(go())
    times = [t for _, t in log]
    assert times == sorted(times)
    assert [n for n, _ in log].count("fast") == 5 and [n for n, _ in log].count("slow") == 2


def test_speed_estimator_from_edge_times() -> None:
    est = SpeedEstimator(window_s=0.2)
    for k in range(10):
        speed = est.update(k, k * 0.02, k * 0.02)
    assert speed == pytest.approx(50.0)
    # No new edge for a long time: the estimate decays instead of holding the last speed.
    assert est.update(9, 0.18, 1.0) < 2.0


def test_no_glitch_filter_lets_bounces_through() -> None:
    params = SimParams(bounce_prob=0.05, glitch_filter_s=0.0)
    noisy = drive_simulated([2, 2, 2], (0, 0), Direction.RIGHT, params=params)
    clean = drive_simulated([2, 2, 2], (0, 0), Direction.RIGHT, params=SimParams(bounce_prob=0.05))
    assert noisy.final_error_cells > clean.final_error_cells
    assert math.isfinite(noisy.final_error_cells)


def test_runtime_runs_without_numpy_torch_or_textual() -> None:
    done = run_without({"numpy", "torch", "textual", "gridcourier.rl", "gridcourier.console",
                                 "gridcourier.hub", "gridcourier.launch"}, (
        "from gridcourier.grid import Direction\n"
        "from gridcourier.runtime.hardware.sim_drive import drive_simulated\n"
        "import gridcourier.runtime.cli, gridcourier.runtime.motion.control\n"
        "import gridcourier.runtime.hardware.sim\n"
        "import gridcourier.runtime.service, gridcourier.runtime.hardware.pigpio_backend\n"
        "import gridcourier.runtime.link.mqtt_link, gridcourier.runtime.link.blob_poller\n"
        "r = drive_simulated([2, 3], (0, 0), Direction.RIGHT)\n"
        "sys.exit(0 if r.arrived else 1)\n"))
    assert done.returncode == 0, done.stderr


@pytest.mark.reliability
def test_service_reports_a_stall_as_a_fault_and_stops() -> None:
    from gridcourier.protocol import Plan
    from gridcourier.runtime.config import RuntimeConfig
    from gridcourier.runtime.link.intake import ThreadChecker
    from gridcourier.runtime.service import RobotService

    async def go() -> tuple[RobotService, JammedRobot, float]:
        clock = SimulatedClock()
        robot = JammedRobot(clock, seed=0)
        service = RobotService(RuntimeConfig(drive=DriveConfig(stall_s=0.25)), robot, clock,
                               checker=ThreadChecker)  # simulated time: nothing to start
        task = asyncio.create_task(service.run())
        service.submit_plan(Plan(directions=(Direction.RIGHT,) * 3, start=(0, 0)), "test")
        while not any(e["event"] == "fault" for e in service.events) and clock.now() < 10:
            await clock.sleep_until(clock.now() + 0.02)
        faulted_at = clock.now()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return service, robot, faulted_at

    service, robot, faulted_at = asyncio.run(go())
    assert service.state == "fault" and "left wheel stalled" in (service.fault or "")
    assert robot.duty == (0.0, 0.0)
    assert faulted_at - JammedRobot.jam_at_s <= 0.3 + 0.05


def test_estop_then_resume_at_once_lets_the_next_plan_drive() -> None:
    """Regression: the aborted move's handler must not re-latch the e-stop after a quick resume."""
    from gridcourier.protocol import Plan
    from gridcourier.runtime.config import RuntimeConfig
    from gridcourier.runtime.link.intake import ThreadChecker
    from gridcourier.runtime.service import RobotService

    async def go() -> RobotService:
        clock = SimulatedClock()
        service = RobotService(RuntimeConfig(), SimRobot(clock, seed=0), clock, checker=ThreadChecker)
        task = asyncio.create_task(service.run())
        service.submit_plan(Plan(directions=(Direction.RIGHT,) * 2, start=(0, 0), plan_id="a"), "test")
        await clock.sleep_until(0.5)
        service.command("estop")
        service.command("resume")
        await clock.sleep_until(0.6)
        service.submit_plan(Plan(directions=(Direction.RIGHT,), start=service.cell, plan_id="b"), "test")
        while not any(e["event"] == "arrived" for e in service.events) and clock.now() < 20:
            await clock.sleep_until(clock.now() + 0.1)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return service

    service = asyncio.run(go())
    assert service.state == "idle"
    assert [e["event"] for e in service.events][-1] == "arrived"
