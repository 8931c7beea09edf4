"""Driving an office floor: one motion for a straight, calibration against the course, and the
front range sensor that stops the robot short of whatever steps into its way."""

from __future__ import annotations

import asyncio
import json
import math
import random

import pytest

from gridcourier.decoder import Move
from gridcourier.errors import ConfigError
from gridcourier.grid import Course, Direction
from gridcourier.places import MapFrame
from gridcourier.runtime.config import DriveConfig, RuntimeConfig, SensorConfig, load_runtime_config
from gridcourier.runtime.hardware.sim import SimParams, SimRobot, sim_params_for
from gridcourier.runtime.hardware.sim_drive import SimDriveReport, drive_simulated
from gridcourier.runtime.hardware.sim_world import Mover, SimWorld
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.motion.control import DriveController
from gridcourier.runtime.motion.drive import execute_plan
from gridcourier.runtime.motion.odometry import Pose

SMALL = DriveConfig().for_cell(0.1)
GYRO_RANGE = SensorConfig.of("gyro,range")


def corridor(length: int, *, width: int = 7) -> Course:
    """A straight corridor of 0.1 m cells, walled on both long sides."""
    walls = {(0, c) for c in range(length)} | {(width - 1, c) for c in range(length)}
    return Course(rows=width, cols=length, source=(width // 2, 1), destination=(width // 2, length - 4),
                  obstacles=frozenset(walls), frame=MapFrame(cell_m=0.1))


def drive_corridor(length: int, sensors: SensorConfig = GYRO_RANGE, **kw: object) -> SimDriveReport:
    course = corridor(length)
    return drive_simulated([2] * (length - 5), course.source, Direction.RIGHT, config=SMALL, sensors=sensors,
                           params=sim_params_for(sensors, cell_m=0.1), world=SimWorld.of_course(course),
                           **kw)  # type: ignore[arg-type]


def test_a_straight_is_one_motion_five_times_faster_than_stopping_at_every_cell() -> None:
    sensors = SensorConfig.of("gyro")
    smooth = drive_corridor(40, sensors, seed=3)
    stepwise = drive_corridor(40, sensors, seed=3, smooth=False)
    assert smooth.arrived and stepwise.arrived
    assert smooth.mean_speed_m_s >= 5 * 0.055
    assert smooth.mean_speed_m_s >= 2 * stepwise.mean_speed_m_s
    assert smooth.final_error_cells * 0.1 <= 0.03


def test_cells_are_still_counted_one_by_one_and_a_stop_lands_on_a_cell() -> None:
    async def go() -> tuple[list[tuple[int, int]], tuple[int, int], bool, float]:
        clock = SimulatedClock()
        sim = SimRobot(clock, cell=(3, 1), params=SimParams(cell_m=0.1))
        controller = DriveController(sim, clock, SMALL, start=Pose.at((3, 1), Direction.RIGHT))
        seen: list[tuple[int, int]] = []
        begun: list[tuple[int, int]] = []
        loop = asyncio.create_task(controller.run())

        def interrupt() -> bool:
            return len(seen) >= 12  # a stop asked for on the way, at cruise speed

        try:
            cell, _, done = await execute_plan(controller, [2] * 30, (3, 1), Direction.RIGHT,
                                               lambda p: seen.append(p.cell), interrupt,
                                               lambda c, _: begun.append(c))
        finally:
            loop.cancel()
        sim.read_encoders()
        return seen, cell, done, abs(sim.pose.x - (cell[1] + 0.5)) * 0.1

    seen, cell, done, off_m = asyncio.run(go())
    assert not done
    assert seen == [(3, c) for c in range(2, 2 + len(seen))]  # every cell, in order, none skipped
    assert 12 < len(seen) <= 16 and cell == seen[-1]  # it braked for a cell ahead, committed to
    assert off_m < 0.03  # on that cell's centre


def test_the_course_cell_size_must_match_the_calibration() -> None:
    course = corridor(10)
    with pytest.raises(ConfigError, match=r"0\.1 m cells but the robot is calibrated for 0\.3 m"):
        RuntimeConfig(course=course, start_cell=course.source)
    RuntimeConfig(course=course, start_cell=course.source,
                  drive=DriveConfig(cell_m=0.1, ticks_per_cell=19.59))


def test_old_tick_speeds_in_a_config_name_their_replacement(tmp_path) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path / "robot.toml"
    path.write_text("[drive]\ncruise_ticks_s = 60.0\n")
    with pytest.raises(ConfigError, match="set max_speed_m_s instead"):
        load_runtime_config(str(path))


def test_range_sensors_see_walls_by_ray_casting() -> None:
    world = SimWorld.of_course(corridor(30))
    # from the middle of the corridor (row 3.5) up to the wall row 0 (its lower edge at y=1)
    assert world.cast(5.5, 3.5, -math.pi / 2, 30, 0.0) == pytest.approx(2.5)
    assert world.cast(5.5, 3.5, 0.0, 10, 0.0) == math.inf  # along it: nothing within 1 m (10 cells)
    assert world.cast(5.5, 3.5, 0.0, 30, 0.0) == pytest.approx(24.5)  # the grid's end is a wall
    world.movers.append(Mover(9.5, 3.5, 1.0, 1.0, 2.0))
    assert world.cast(5.5, 3.5, 0.0, 30, 1.5) == pytest.approx(3.0)
    assert world.cast(5.5, 3.5, 0.0, 30, 2.5) == pytest.approx(24.5)  # cleared
    assert world.clearance(5.5, 3.5, 1.5) == pytest.approx(2.5)
    assert world.wall_clearance(5.5, 2.0) == pytest.approx(1.0)


@pytest.mark.parametrize("seed", range(8))
def test_obstacles_that_appear_ahead_are_never_touched(seed: int) -> None:
    report = drive_corridor(70, seed=seed, obstacles=3)
    assert report.obstacles >= 2
    assert report.contacts == 0 and report.min_clearance_m is not None and report.min_clearance_m > 0.0
    assert report.blocked_events >= 1 and report.lost is None
    # each one clears and the robot drives on to the end (where its odometry alone puts it)
    assert report.final_error_cells * 0.1 < 0.06


def test_the_robot_stops_at_least_5_cm_short_and_reports_it_is_held_up() -> None:
    async def go() -> tuple[list[str], float, float]:
        clock = SimulatedClock()
        course = corridor(60)
        world = SimWorld.of_course(course)
        sim = SimRobot(clock, cell=course.source, params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=world,
                       sensors=GYRO_RANGE)
        controller = DriveController(sim, clock, SMALL, start=Pose.at(course.source, Direction.RIGHT),
                                     sensors=SensorConfig.of("range"))
        told: list[str] = []
        controller.on_blocked = told.append
        loop = asyncio.create_task(controller.run())
        target = Pose.at((3, 50), Direction.RIGHT)
        move = asyncio.create_task(controller.execute(Move.FORWARD, target))
        while sim.speed_m_s < 0.4:  # at cruise speed...
            await clock.sleep_until(clock.now() + 0.02)
        # ...a person steps in 0.3 m ahead of the body, and stays 15 s
        ahead = (sim.params.body_radius_m + 0.3 + 0.2) / 0.1
        world.movers.append(Mover(sim.pose.x + ahead, sim.pose.y, 2.0, clock.now(), clock.now() + 15.0))
        while "stuck" not in told:
            await clock.sleep_until(clock.now() + 0.1)
        gap = world.clearance(sim.pose.x, sim.pose.y, clock.now()) * 0.1 - sim.params.body_radius_m
        stood = sim.pose.x
        await move
        loop.cancel()
        return told, gap, sim.pose.x - stood

    told, gap, drove_on = asyncio.run(go())
    assert told[:2] == ["blocked", "stuck"] and told[-1] == "clear"
    assert gap >= 0.05
    assert drove_on > 3  # the way cleared: it went on to its target


def test_a_silent_front_sensor_holds_the_robot() -> None:
    class Deaf(SimRobot):
        def read_ranges(self):  # type: ignore[no-untyped-def]
            return []

    async def go() -> tuple[float, list[str]]:
        clock = SimulatedClock()
        sim = Deaf(clock, cell=(3, 1), params=SimParams(cell_m=0.1))
        controller = DriveController(sim, clock, SMALL, start=Pose.at((3, 1), Direction.RIGHT),
                                     sensors=SensorConfig.of("range"))
        told: list[str] = []
        controller.on_blocked = told.append
        loop = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(Move.FORWARD, Pose.at((3, 10), Direction.RIGHT)))
        while not told:
            await clock.sleep_until(clock.now() + 0.02)
        await clock.sleep_until(clock.now() + 2.0)
        moved = sim.pose.x - 1.5
        move.cancel()
        loop.cancel()
        return moved, told

    moved, told = asyncio.run(go())
    assert told == ["blocked"] and moved < 0.05


def test_drive_cli_reports_the_office_contract(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    from gridcourier.launch.main import main

    course = corridor(40)
    (tmp_path / "course.json").write_text(json.dumps(course.to_dict()))
    (tmp_path / "plan.json").write_text(json.dumps({"array": ["2"] * 35}))
    code = main(["drive", str(tmp_path / "plan.json"), "--course", str(tmp_path / "course.json"), "--backend",
                 "sim", "--sensors", "gyro,range", "--seed", "2", "--sim-obstacles", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["arrived"]
    for key in ("final_error_m", "heading_error_deg", "min_clearance_m", "mean_speed_m_s", "contacts",
                "blocked_events"):
        assert key in out
    assert out["contacts"] == 0 and out["min_clearance_m"] > 0 and out["mean_speed_m_s"] > 0.2
    # line sensors 7 cm ahead cannot work on 0.1 m cells: one line, exit 2
    assert main(["drive", str(tmp_path / "plan.json"), "--course", str(tmp_path / "course.json"),
                 "--sensors", "gyro,lines"]) == 2
    assert "line sensors" in capsys.readouterr().err


def test_appearances_stand_where_they_fit() -> None:
    from gridcourier.runtime.hardware.sim_world import Appearances

    world = SimWorld.of_course(corridor(60))
    app = Appearances(world, 5, 10.0, random.Random(1), cell_m=0.1, body_radius_m=0.13)
    t = 0.0
    while t < 12.0:
        app.tick(t, 5.5, 3.5, 0.0, 0.4)
        t += 0.01
    assert app.appeared == 5 and all(0.3 <= g <= 2.0 for g in app.gaps_m)
    for m in world.movers:
        assert world.wall_clearance(m.x, m.y) > m.radius


def test_the_range_sensors_localise_the_robot_against_its_map() -> None:
    """12 m down a corridor: the floor's rolling error alone leaves the encoders and gyro about 6 cm
    off; the range fixes against the map land it within 2 cm, and say how sure they are."""
    blind = drive_corridor(125, SensorConfig.of("gyro"), seed=0)
    seeing = drive_corridor(125, seed=0)
    assert blind.final_error_cells * 0.1 > 0.04  # (the drift this test is about)
    assert seeing.final_error_cells * 0.1 < 0.02 and seeing.estimate_error_cells * 0.1 < 0.02
    assert seeing.heading_error_deg < 1.0


def test_a_map_the_beams_cannot_explain_is_lost_and_the_motors_stop() -> None:
    """The robot is put down 0.4 m from where it believes: its side beams find no wall where the
    map has one, for seconds on end; it says it is lost and stops."""
    from gridcourier.runtime.motion.fusion import Lost

    async def go() -> tuple[str, tuple[float, float]]:
        clock = SimulatedClock()
        course = corridor(80, width=9)
        world = SimWorld.of_course(course)
        sim = SimRobot(clock, cell=(2, 1), params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=world,
                       sensors=GYRO_RANGE)
        believed = Pose.at((6, 1), Direction.RIGHT)  # four cells off, sideways
        controller = DriveController(sim, clock, SMALL, start=believed, sensors=GYRO_RANGE,
                                     walls=world.field())
        loop = asyncio.create_task(controller.run())
        try:
            await controller.execute(Move.FORWARD, Pose.at((6, 70), Direction.RIGHT))
            return "arrived", sim.duty
        except Lost as exc:
            return str(exc), sim.duty
        finally:
            loop.cancel()

    why, duty = asyncio.run(go())
    assert why.startswith("lost:") and duty == (0.0, 0.0)


def test_the_service_reports_blocked_stuck_and_clear_as_events() -> None:
    from gridcourier.protocol import Plan
    from gridcourier.runtime.link.intake import ThreadChecker
    from gridcourier.runtime.service import RobotService

    async def go() -> list[dict[str, object]]:
        clock = SimulatedClock()
        course = corridor(60)
        world = SimWorld.of_course(course)
        sim = SimRobot(clock, cell=course.source, params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=world,
                       sensors=GYRO_RANGE)
        config = RuntimeConfig(course=course, start_cell=course.source, drive=SMALL,
                               sensors=SensorConfig.of("range"))
        service = RobotService(config, sim, clock, checker=ThreadChecker, walls=world.field())
        task = asyncio.create_task(service.run())
        await clock.sleep_until(0.1)
        world.movers.append(Mover(20.5, 3.5, 2.0, 0.0, 14.0))  # in the way, for 14 s
        plan = Plan(directions=tuple(Direction(2) for _ in range(50)), start=course.source)
        service.submit_plan(plan, "test")
        while not any(e["event"] == "clear" for e in service.events):
            await clock.sleep_until(clock.now() + 0.1)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return [e for e in service.events if e["event"] in ("blocked", "stuck", "clear")]

    told = asyncio.run(go())
    assert [e["event"] for e in told] == ["blocked", "stuck", "clear"]
    assert "ahead" in str(told[0]["reason"])


def ranged_robot(course: Course, cell: tuple[int, int]) -> tuple[SimulatedClock, SimWorld, SimRobot,
                                                                  DriveController]:
    """A simulated robot with gyro and range sensors on ``cell`` facing right, among the course's
    walls, and its controller localising on them (not yet running)."""
    clock = SimulatedClock()
    world = SimWorld.of_course(course)
    sim = SimRobot(clock, cell=cell, params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=world,
                   sensors=GYRO_RANGE)
    controller = DriveController(sim, clock, SMALL, start=Pose.at(cell, Direction.RIGHT), sensors=GYRO_RANGE,
                                 walls=world.field())
    return clock, world, sim, controller


def test_a_cell_just_short_of_a_wall_of_the_map_is_reached_while_an_obstacle_keeps_its_distance() -> None:
    """The plan ends on a free cell whose centre is 0.15 m from the corridor's end wall: the body's
    front stands 2 cm from it there, inside ``stop_gap_m``. The wall is the robot's own map's, where
    its estimate says it should be: the robot drives to its cell without a word (it used to hold
    there, blocked, then stuck, for ever). A person the map does not have, at the same place,
    still stops it ``stop_gap_m`` short."""
    course = corridor(42)
    end = course.with_changes(obstacles=course.obstacles | {(r, 41) for r in range(1, 6)})

    async def go(person: bool) -> tuple[str, float, list[str]]:
        clock, world, sim, controller = ranged_robot(end, (3, 1))
        told: list[str] = []
        controller.on_blocked = told.append
        if person:  # standing where the wall's face would be, 0.4 m before it
            world.movers.append(Mover(39.0 - 4.0 + 0.5, 3.5, 0.5, 0.0, 1e9))
        loop = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(Move.FORWARD, Pose.at((3, 39), Direction.RIGHT)))
        while not move.done() and "stuck" not in told:
            await clock.sleep_until(clock.now() + 0.05)
        gap = world.clearance(sim.pose.x, sim.pose.y, clock.now()) * 0.1 - sim.params.body_radius_m
        outcome = "arrived" if move.done() and move.exception() is None else "held"
        move.cancel()
        loop.cancel()
        return outcome, gap, told

    outcome, gap, told = asyncio.run(go(person=False))
    assert outcome == "arrived" and told == [] and 0.005 < gap < 0.03
    outcome, gap, told = asyncio.run(go(person=True))
    assert outcome == "held" and told[:2] == ["blocked", "stuck"] and gap >= 0.05


def test_a_beam_at_the_edge_of_the_cone_is_placed_there_not_at_its_centre() -> None:
    """Facing down a corridor from 0.15 m off its upper wall, a sensor whose field of view is 6
    degrees either side sees that wall at 1.43 m along the cone's edge (the door jamb case): with
    the cone modelled the reading is the map's wall and is taken; placed at the centre of the
    beam it is 1 cell short of any wall, an outlier."""
    from gridcourier.runtime.motion.fusion import Estimator, FusionConfig

    world = SimWorld.of_course(corridor(60))
    walls = world.field()
    seen = world.cast(3.0, 2.5, -math.radians(6.0), 30, 0.0)  # the upper wall's face is at y = 1
    assert seen == pytest.approx(1.5 / math.sin(math.radians(6.0)))
    for cone, taken in ((math.radians(6.0), True), (0.0, False)):
        est = Estimator(FusionConfig.of(SMALL, GYRO_RANGE), Pose(3.0, 2.5, 0.0))
        assert est.range_fix(0.0, (0.0, 0.0, 0.0), seen, 0.05, walls, cone) is taken


def test_people_walk_across_and_the_robot_reports_who_it_met_and_how() -> None:
    """A person is a disc that walks: the sensors see it where it is at that moment; ``people``
    walk across the robot's way (``drive --sim-people``), and the drive says how many there were
    and how many of its contacts came while it stood (someone walking into it)."""
    world = SimWorld.of_course(corridor(60, width=41))
    walker = Mover(20.0, 5.0, 1.0, 0.0, 10.0, vx=0.0, vy=10.0)  # 1 m/s across, in 0.1 m cells
    world.movers.append(walker)
    assert walker.at(1.5) == (20.0, 20.0)
    assert world.cast(10.0, 20.0, 0.0, 30, 1.5) == pytest.approx(9.0)  # in the way at 1.5 s
    assert world.cast(10.0, 20.0, 0.0, 30, 0.1) == math.inf  # not yet
    course = corridor(80, width=41)
    report = drive_simulated([2] * 70, (20, 1), Direction.RIGHT, seed=4, config=SMALL, sensors=GYRO_RANGE,
                             params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=SimWorld.of_course(course),
                             people=2)
    assert report.people == 2 and report.arrived and report.lost is None
    assert 0 <= report.contacts_standing <= report.contacts
    assert {"people", "contacts_standing"} <= set(report.to_dict())


def test_someone_beside_the_way_ahead_slows_the_robot_and_the_map_walls_do_not() -> None:
    """The side sensors look 45 degrees out: a person 0.5 m to the left of the way, ahead, the
    map does not have, slows the robot to SLOW_M_S until it is past (Nav2's slowdown zone); the
    hall's walls, which the map has, never do. A person crossing then finds it all but stopped."""
    from gridcourier.runtime.motion.control import SLOW_M_S

    rows, cols = 40, 90
    hall = Course(rows=rows, cols=cols, source=(20, 1), destination=(20, 85),
                  obstacles=frozenset({(0, c) for c in range(cols)} | {(rows - 1, c) for c in range(cols)}),
                  frame=MapFrame(cell_m=0.1))

    async def go(person: bool) -> list[tuple[float, float]]:
        clock, world, sim, controller = ranged_robot(hall, (20, 1))
        if person:  # 5 m on, 0.5 m to its left (y grows downward)
            world.movers.append(Mover(50.5, 15.5, 1.5, 0.0, 1e9))
        loop = asyncio.create_task(controller.run())
        move = asyncio.create_task(controller.execute(Move.FORWARD, Pose.at((20, 80), Direction.RIGHT)))
        seen: list[tuple[float, float]] = []
        while not move.done():
            await clock.sleep_until(clock.now() + 0.05)
            seen.append((sim.pose.x, sim.speed_m_s))
        move.result()
        loop.cancel()
        return seen

    plain = go(person=False)
    assert max(v for x, v in asyncio.run(plain) if 30 < x < 60) > 0.4  # walls only: full speed
    near = [v for x, v in asyncio.run(go(person=True)) if 44 < x < 49]
    assert near and max(near) <= SLOW_M_S + 0.02


def test_a_robot_held_up_for_good_gives_way_to_a_plan_round_what_holds_it() -> None:
    """Someone stands in the robot's lane for good (not on its map). Held up, the robot says where
    it sees them (``to``) and offers the cell it stands on as its ``next_cell``; a replacement plan
    from there, round them, is taken at once: the motion ends on that cell (it was committed to
    one it can no longer reach) and the robot drives round to its goal, touching no one. Without
    a replan, once they step away, it is committed where it was before and drives on."""
    from gridcourier.protocol import Plan
    from gridcourier.runtime.link.intake import ThreadChecker
    from gridcourier.runtime.service import RobotService

    async def go(x: float, replan: bool) -> tuple[RobotService, SimRobot, Mover, list[dict[str, object]],
                                                   tuple[int, int]]:
        clock = SimulatedClock()
        course = corridor(60, width=13)
        world = SimWorld.of_course(course)
        sim = SimRobot(clock, cell=course.source, params=sim_params_for(GYRO_RANGE, cell_m=0.1), world=world,
                       sensors=GYRO_RANGE)
        config = RuntimeConfig(course=course, start_cell=course.source, drive=SMALL,
                               sensors=SensorConfig(gyro=True, range=True, stuck_s=2.0))
        service = RobotService(config, sim, clock, checker=ThreadChecker, walls=world.field())
        task = asyncio.create_task(service.run())
        await clock.sleep_until(0.1)
        person = Mover(x, 6.5, 1.0, 0.0, math.inf)
        world.movers.append(person)
        service.submit_plan(Plan(directions=tuple(Direction.RIGHT for _ in range(50)), start=course.source,
                                 plan_id="p1"), "test")
        while not any(e["event"] == "stuck" for e in service.events):
            await clock.sleep_until(clock.now() + 0.1)
        held = [e for e in service.events if e["event"] in ("blocked", "stuck")]
        assert service.status().held == "stuck"  # in the retained state too
        standing = service.next_cell
        if replan:
            beyond = int(x) + 6  # round them, four rows up
            detour = (*[Direction.UP] * 4, *[Direction.RIGHT] * (beyond - standing[1]),
                      *[Direction.DOWN] * 4, *[Direction.RIGHT] * (51 - beyond))
            revision = Plan(directions=detour, start=standing, plan_id="p1", revision=2)
            assert service.submit_plan(revision, "test")
        else:
            person.clear_s = clock.now()
        while not any(e["event"] == "arrived" for e in service.events):
            await clock.sleep_until(clock.now() + 0.1)
        assert service.status().held is None
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        return service, sim, person, held, standing

    for x in (20.5, 21.2, 21.9):  # where they stand decides how far short of a cell centre it stops
        service, sim, person, held, standing = asyncio.run(go(x, replan=True))
        near_side = math.floor(x - 1.0)  # the cell of the person's near side
        assert [e["event"] for e in held] == ["blocked", "stuck"] and held[0]["to"] == [6, near_side]
        assert standing[0] == 6 and standing[1] < near_side  # short of them: it can stop there
        assert service.cell == (6, 51) and sim.contacts == 0 and person.closest_m >= 0.05
        driven = [tuple(e["cell"]) for e in service.events if e["event"] == "move_done"]
        lane = driven[:driven.index((5, standing[1]))]  # in its lane until it turned off it
        assert lane[-1] == standing and all(cell[0] == 6 for cell in lane)
    service, sim, person, held, standing = asyncio.run(go(20.5, replan=False))
    assert service.cell == (6, 51) and sim.contacts == 0
    rows = {e["cell"][0] for e in service.events if e["event"] == "move_done"}  # type: ignore[index]
    assert rows == {6}  # it waited, and drove on in its lane
