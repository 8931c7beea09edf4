"""The pose estimate: gyro offset, line fixes, the heading from two sensors, and ``lost``.

The estimator is fed what the simulator's sensors produce (:mod:`runtime.hardware.sim_sensors`), driven
along known true motions, so each test compares the estimate with a truth it never sees.
"""

from __future__ import annotations

import asyncio
import math
import random

import pytest

from gridcourier.grid import Direction
from gridcourier.runtime.config import DriveConfig, SensorConfig
from gridcourier.runtime.hardware.hardware import LineEdge
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.hardware.sim_sensors import FLOORS, LineSpec, SimLines
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.motion.control import DriveController, EStopError
from gridcourier.runtime.motion.drive import drive_with
from gridcourier.runtime.motion.fusion import B, Estimator, FusionConfig, Lost
from gridcourier.runtime.motion.odometry import Pose

DRIVE = DriveConfig()
CPT = 1.0 / DRIVE.ticks_per_cell
DT = 0.02


ORIGIN = Pose(0.5, 0.5, 0.0)


def estimator(names: str, start: Pose = ORIGIN) -> Estimator:
    return Estimator(FusionConfig.of(DRIVE, SensorConfig.of(names)), start)


def drive_straight(est: Estimator, lines: SimLines, true: list[float], cells: float, *, speed: float = 1.0,
                   scale: float = 1.0, t0: float = 0.0) -> float:
    """Move the truth ``cells`` along its heading at ``speed`` cells/s, the encoders counting
    ``1 / scale`` of it; feed the estimator every period. Returns the time at the end."""
    t = t0
    x, y, h = true
    steps = round(cells / speed / DT)
    for _ in range(steps):
        for k in range(20):  # the sensors see the floor every millisecond
            x += speed * DT / 20 * math.cos(h)
            y += speed * DT / 20 * math.sin(h)
            lines.advance(t + (k + 1) * DT / 20, x, y, h, DT / 20, moving=True)
        t += DT
        ticks = speed * DT / CPT / scale
        est.predict(t, ticks, ticks, None, DT, still=False)
        est.lines(lines.take())
    true[:] = [x, y, h]
    return t


def clean_lines() -> SimLines:
    spec = LineSpec(miss_prob=0.0, false_per_s=0.0, latency_s=0.001)
    return SimLines(spec, FLOORS["default"], 0.30, random.Random(1))


def test_the_gyro_offset_is_measured_standing_still_before_the_robot_may_move() -> None:
    est = estimator("gyro")
    rng = random.Random(2)
    offset = math.radians(7.3)
    t = 0.0
    while not est.ready:
        t += DT
        est.predict(t, 0, 0, offset + rng.gauss(0, math.radians(0.023)), DT, still=True)
        assert t < 10, "never ready"
    assert 1.0 < t < 5.0  # a few seconds of standing still
    assert est.bias == pytest.approx(offset, abs=math.radians(0.006))
    assert math.degrees(math.sqrt(est.P[B][B])) <= 0.002
    # turning 90 degrees in 1.5 s on the gyro, the offset removed
    for _ in range(75):
        t += DT
        est.predict(t, 0, 0, offset + math.pi / 2 / 1.5, DT, still=False)
    assert math.degrees(est.h) == pytest.approx(90.0, abs=0.5)


def test_line_fixes_correct_the_distance_and_learn_the_floors_rolling_scale() -> None:
    lines = clean_lines()
    est = estimator("lines")
    true = [0.5, 0.5, 0.0]
    # the floor rolls 3% further than the calibration: the encoders count short
    drive_straight(est, lines, true, 12.0, scale=1.03)
    assert est.fixes >= 20  # both sensors, every line
    assert abs(est.x - true[0]) < 0.01
    assert est.k == pytest.approx(1.03, abs=0.005)
    blind = estimator("none")
    drive_straight(blind, clean_lines(), [0.5, 0.5, 0.0], 12.0, scale=1.03)
    assert abs(blind.x - true[0]) > 0.3  # the encoders alone are 3% short


def test_two_sensors_crossing_one_line_measure_the_heading() -> None:
    """The robot is turned 2.5 degrees from where it thinks: the left sensor reaches each line first."""
    lines = clean_lines()
    est = estimator("lines")
    true = [0.5, 0.5, math.radians(2.5)]
    drive_straight(est, lines, true, 12.0)
    assert math.degrees(est.h) == pytest.approx(2.5, abs=0.6)
    assert est.sigma()[1] < 0.7


def test_a_line_where_the_estimate_puts_none_is_rejected_and_a_second_is_lost() -> None:
    est = estimator("lines")
    t = 0.0
    for _ in range(10):  # moving along, the left sensor's spot between lines (0.73 + travel)
        t += DT
        est.predict(t, 0.5, 0.5, None, DT, still=False)
    # a pulse mid-cell: a speck (rejected, the robot drives on)...
    est.lines([LineEdge(0, 1, t - 0.15), LineEdge(0, 0, t - 0.05)])
    assert est.rejected == 1 and est.fixes == 0
    for _ in range(5):
        t += DT
        est.predict(t, 0.5, 0.5, None, DT, still=False)
    # ...and another: lines where the robot thinks there are none
    with pytest.raises(Lost, match=r"lost: a line 0\.\d\d cell from where the estimate puts the right"):
        est.lines([LineEdge(1, 1, t - 0.15), LineEdge(1, 0, t - 0.05)])


def test_a_short_blip_is_a_speck_not_a_line() -> None:
    est = estimator("lines")
    t = 0.0
    for _ in range(10):
        t += DT
        est.predict(t, 0.5, 0.5, None, DT, still=False)
    for _ in range(3):  # 1 ms pulses: under half the tape's width at this speed
        est.lines([LineEdge(0, 1, t - 0.05), LineEdge(0, 0, t - 0.049)])
    assert est.rejected == 3 and est.fixes == 0


def test_a_robot_put_down_off_its_cell_is_lost_and_stops_with_the_motors_at_zero() -> None:
    """The robot believes it is at the centre of (0, 0) but stands 0.35 cell further on: the first
    lines come where it believes there are none. It stops, motors at zero, and says so."""

    async def go() -> None:
        clock = SimulatedClock()
        sim = SimRobot(clock, cell=(0, 0), seed=4)
        sim.pose.x += 0.35
        controller = DriveController(sim, clock, DRIVE, start=Pose.at((0, 0), Direction.RIGHT),
                                     sensors=SensorConfig.of("gyro,lines"))
        with pytest.raises(Lost, match="lost"):
            await drive_with(controller, [2, 2, 2, 2], (0, 0), Direction.RIGHT)
        assert sim.duty == (0.0, 0.0) and controller.lost is not None
        while sim.read_encoders() and sim.moving:  # the coast from cruise speed, motors at zero
            await clock.sleep_until(clock.now() + 0.02)
        stopped_at = sim.pose.x
        await clock.sleep_until(clock.now() + 2.0)  # nothing drives it on
        assert sim.read_encoders() and abs(sim.pose.x - stopped_at) < 0.05
        assert sim.pose.x < 3.5, "it drove the whole plan"
        with pytest.raises(Lost):  # and no move is taken until it is relocated
            await controller.execute(controller_move(), Pose.at((0, 1), Direction.RIGHT))
        controller.relocate(Pose(sim.pose.x, sim.pose.y, sim.pose.heading_rad))
        assert controller.lost is None

    asyncio.run(go())


def controller_move():  # type: ignore[no-untyped-def]
    from gridcourier.decoder import Move

    return Move.FORWARD


def test_an_estop_while_the_gyro_offset_is_measured_wins_and_nothing_moves() -> None:
    async def go() -> None:
        clock = SimulatedClock()
        sim = SimRobot(clock, seed=2)
        controller = DriveController(sim, clock, DRIVE, start=Pose.at((0, 0), Direction.RIGHT),
                                     sensors=SensorConfig.of("gyro"))
        loop = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(controller_move(), Pose.at((0, 1), Direction.RIGHT)))
        await clock.sleep_until(1.0)
        assert not controller.estimator.ready and not move.done()  # still measuring
        controller.emergency_stop()
        with pytest.raises(EStopError):
            await move
        await clock.sleep_until(clock.now() + 6.0)  # the offset is known by now: still nothing moves
        assert controller.estimator.ready and sim.duty == (0.0, 0.0) and not sim.moving
        loop.cancel()
        await asyncio.gather(loop, return_exceptions=True)

    asyncio.run(go())


def test_a_robot_put_down_again_keeps_what_it_learnt_of_the_floor_and_the_gyro() -> None:
    est = estimator("gyro,lines")
    t = 0.0
    while not est.ready:
        t += DT
        est.predict(t, 0, 0, math.radians(3.0), DT, still=True)
    est.k, before = 1.02, est.bias
    est.predict(t + DT, 30, 30, math.radians(3.0), DT, still=False)
    est.placed_at(Pose(4.5, 2.5, math.pi / 2))
    assert (est.x, est.y, est.h) == (4.5, 2.5, math.pi / 2)
    assert est.ready and est.bias == before and est.k == 1.02
    assert est.sigma()[0] == pytest.approx(0.02) and est.sigma()[1] == pytest.approx(1.0)
    assert all(est.P[i][j] == 0.0 for i in range(3) for j in range(3, 6))
