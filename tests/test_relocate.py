"""``relocate``: a robot put down somewhere finds itself again on its floor plan from a place
near it (a spin's range readings against the map), or is placed by hand without range sensors;
then it drives on from where it really is."""

from __future__ import annotations

import asyncio
import json
import math
import random
import subprocess
import sys
from pathlib import Path

import pytest

from gridcourier.errors import PlanError
from gridcourier.grid import Course, Direction
from gridcourier.places import MapFrame
from gridcourier.protocol import Command, Plan
from gridcourier.runtime.config import DriveConfig, RuntimeConfig, SensorConfig
from gridcourier.runtime.hardware.sim import SimRobot, sim_params_for
from gridcourier.runtime.hardware.sim_sensors import RangeSpec, SimRanges
from gridcourier.runtime.hardware.sim_world import SimWorld
from gridcourier.runtime.link.intake import ThreadChecker
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.motion.relocalise import Found, NotFound, search
from gridcourier.runtime.service import RobotService

EXE = str(Path(sys.executable).parent / "gridcourier")
CELL = 0.1
DRIVE = DriveConfig().for_cell(CELL)
RANGE = SensorConfig.of("gyro,range")


def office() -> Course:
    """Two rooms of 0.1 m cells (4 m x 6 m and 4.9 m x 6 m) through a door, a desk, a partition."""
    rows, cols = 60, 90
    walls = {(0, c) for c in range(cols)} | {(rows - 1, c) for c in range(cols)}
    walls |= {(r, 0) for r in range(rows)} | {(r, cols - 1) for r in range(rows)}
    walls |= {(r, 40) for r in range(rows) if not 20 <= r < 28}
    walls |= {(r, c) for r in range(30, 36) for c in range(60, 72)}
    walls |= {(40, c) for c in range(1, 25)}
    return Course(rows=rows, cols=cols, source=(10, 10), destination=(50, 80), obstacles=frozenset(walls),
                  places=(("kitchen", (15, 55)), ("desk", (45, 70)), ("hall", (30, 20))),
                  frame=MapFrame(cell_m=CELL))


def spin_scan(world: SimWorld, x: float, y: float, h0: float, seed: int) -> list[tuple[float, int, float]]:
    """What a robot standing at (x, y) (cells) reads turning once from ``h0``."""
    mounts_m = RANGE.range_mounts
    ranges = SimRanges(RangeSpec(), mounts_m, CELL, random.Random(seed))
    scan, t, omega = [], 0.0, 0.75
    while omega * t < 2 * math.pi:
        ranges.advance(t, x, y, h0 + omega * t, world)
        for n, latest in enumerate(ranges.latest):
            if latest is not None and latest[1] == t and math.isfinite(latest[0]):
                scan.append((omega * t, n, latest[0] / CELL))
        t += 0.02
    return scan


MOUNTS = [(a / CELL, left / CELL, yaw) for a, left, yaw in RANGE.range_mounts]


@pytest.mark.parametrize("x, y, degrees", [(55.3, 15.6, 33.0), (20.2, 45.1, 240.0), (75.5, 50.5, 200.0)])
def test_a_spin_is_placed_on_the_map_from_a_guess_half_a_metre_off(x: float, y: float,
                                                                   degrees: float) -> None:
    world = SimWorld.of_course(office())
    scan = spin_scan(world, x, y, math.radians(degrees), seed=int(x))
    found = search(world.field(), scan, MOUNTS, guess=(x + 4.0, y - 3.0), radius_m=1.0, body_m=0.05,
                   cell_m=CELL, cone=math.radians(RANGE.range_cone_deg))
    assert isinstance(found, Found), found
    assert math.hypot(found.x - x, found.y - y) * CELL < 0.02
    assert abs((math.degrees(found.h) - degrees + 180) % 360 - 180) < 2.0
    assert found.fit_cells * CELL < 0.04
    assert found.runner_up is not None and found.runner_up > 2 * found.fit_cells


def test_a_featureless_corridor_is_refused_as_ambiguous_and_a_wrong_guess_as_no_fit() -> None:
    """In a long bare corridor a spin says how far the walls are on either side, not where along
    it the robot is: the search says so instead of guessing. A guess in the wrong room fits nothing."""
    rows, cols = 9, 200
    walls = {(0, c) for c in range(cols)} | {(rows - 1, c) for c in range(cols)}
    corridor = Course(rows=rows, cols=cols, source=(4, 1), destination=(4, 198), obstacles=frozenset(walls),
                      frame=MapFrame(cell_m=CELL))
    world = SimWorld.of_course(corridor)
    scan = spin_scan(world, 100.5, 4.5, 0.3, seed=2)
    found = search(world.field(), scan, MOUNTS, guess=(100.5, 4.5), radius_m=1.0, body_m=0.05, cell_m=CELL,
                   cone=math.radians(6.0))
    assert isinstance(found, NotFound) and "two places" in found.reason
    room = SimWorld.of_course(office())
    scan = spin_scan(room, 20.5, 45.5, 0.0, seed=3)
    found = search(room.field(), scan, MOUNTS, guess=(60.5, 10.5), radius_m=0.5, body_m=0.05, cell_m=CELL,
                   cone=math.radians(6.0))
    assert isinstance(found, NotFound) and "fits the scan" in found.reason


def run_service(course: Course, true_cell: tuple[int, int], sensors: SensorConfig,
                script: object) -> tuple[RobotService, SimRobot]:
    """A service that believes it is at the course's source while it really stands on ``true_cell``
    facing UP, with ``script(service, clock)`` run beside it."""

    async def go() -> tuple[RobotService, SimRobot]:
        clock = SimulatedClock()
        world = SimWorld.of_course(course)
        sim = SimRobot(clock, cell=true_cell, heading=Direction.UP, world=world, sensors=sensors,
                       params=sim_params_for(sensors, cell_m=CELL))
        config = RuntimeConfig(course=course, start_cell=course.source, drive=DRIVE, sensors=sensors)
        service = RobotService(config, sim, clock, checker=ThreadChecker,
                               walls=world.field() if sensors.range else None)
        task = asyncio.create_task(service.run())
        try:
            await script(service, clock)  # type: ignore[operator]
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        return service, sim

    return asyncio.run(go())


async def until(clock: SimulatedClock, check: object, limit_s: float = 120.0) -> None:
    end = clock.now() + limit_s
    while not check():  # type: ignore[operator]
        assert clock.now() < end, "timed out (simulated time)"
        await clock.sleep_until(clock.now() + 0.05)


def events(service: RobotService, *names: str) -> list[dict[str, object]]:
    return [e for e in service.events if e["event"] in names]


def test_a_robot_put_down_elsewhere_finds_itself_from_a_place_near_it_and_drives_on() -> None:
    """It believes it is at [10, 10]; it stands on [19, 52], 0.5 m from the kitchen, facing up.
    ``relocate at=kitchen``: it turns once, finds [19, 52] and its heading, and a plan from there
    arrives where it says (the simulator's true pose)."""
    course = office()

    async def script(service: RobotService, clock: SimulatedClock) -> None:
        await clock.sleep_until(0.5)
        service.obey(Command(command="relocate", id="r1", at="kitchen"))
        await until(clock, lambda: events(service, "relocated", "lost"))
        assert events(service, "command_accepted")[0]["command_id"] == "r1"
        placed = events(service, "relocated", "lost")[0]
        assert placed["event"] == "relocated" and placed["command_id"] == "r1", placed
        plan = Plan(directions=tuple([Direction.RIGHT] * 6), start=service.cell)
        service.submit_plan(plan, "test")
        await until(clock, lambda: events(service, "arrived", "fault", "lost"))

    service, sim = run_service(course, (19, 52), RANGE, script)
    placed = events(service, "relocated")[0]
    assert placed["cell"] == [19, 52] and placed["heading"] == Direction.UP
    assert "from kitchen" in str(placed["reason"])
    assert events(service, "arrived") and service.cell == (19, 58)
    assert math.hypot(sim.pose.x - 58.5, sim.pose.y - 19.5) * CELL < 0.05


def test_without_range_sensors_a_robot_is_placed_by_hand_and_a_heading_is_needed() -> None:
    course = office()

    async def script(service: RobotService, clock: SimulatedClock) -> None:
        await clock.sleep_until(0.2)
        service.obey(Command(command="relocate", id="a", at="kitchen"))
        service.obey(Command(command="relocate", id="b", at="nowhere", heading=Direction.UP))
        service.obey(Command(command="relocate", id="c", at="15,55", heading=Direction.UP))

    service, _ = run_service(course, (15, 55), SensorConfig.of("gyro"), script)
    answers = {e["command_id"]: e for e in events(service, "command_accepted", "command_rejected")}
    assert answers["a"]["event"] == "command_rejected" and "heading" in str(answers["a"]["reason"])
    assert answers["b"]["event"] == "command_rejected" and "nowhere" in str(answers["b"]["reason"])
    assert answers["c"]["event"] == "command_accepted"
    assert service.cell == (15, 55) and service.heading is Direction.UP and service.state == "idle"
    assert events(service, "relocated")[0]["reason"] == "placed by hand at 15,55"


def test_relocate_on_the_wire_is_bounded_and_needs_a_place() -> None:
    cmd = Command.from_json(b'{"command": "relocate", "at": "kitchen", "heading": "up", "radius_m": 1.5}')
    assert (cmd.at, cmd.heading, cmd.radius_m) == ("kitchen", Direction.UP, 1.5)
    assert Command.from_json(cmd.to_json()) == cmd
    for bad, why in ((b'{"command": "relocate"}', "needs 'at'"),
                     (b'{"command": "relocate", "at": "x", "heading": 9}', "heading"),
                     (b'{"command": "relocate", "at": "x", "radius_m": 50}', "radius_m"),
                     (b'{"command": "relocate", "at": "x", "radius_m": NaN}', "NaN|radius_m"),
                     (json.dumps({"command": "relocate", "at": "x" * 300}).encode(), "at")):
        with pytest.raises(PlanError, match=why):
            Command.from_json(bad)


def test_cmd_relocate_places_a_runtime_by_hand_over_mqtt(broker: int, tmp_path: Path) -> None:
    """``gridcourier cmd relocate`` against ``gridcourier runtime`` (a process of its own) on
    mosquitto: exit 0 with the cell it is now on; a place its course does not have, exit 1 with
    the robot's reason; no --at, exit 2 before anything is sent."""
    course = tmp_path / "course.json"
    course.write_text(json.dumps({"rows": 3, "cols": 5, "source": [0, 0], "destination": [2, 4],
                                  "places": {"lab": [2, 3]}}))
    config = tmp_path / "runtime.toml"
    config.write_text(f'robot_id = "rl1"\nbackend = "sim"\ncourse_file = "{course}"\n'
                      f'state_file = "{tmp_path / "state.json"}"\n')
    url = f"mqtt://127.0.0.1:{broker}"
    robot = subprocess.Popen([EXE, "runtime", "--config", str(config), "--mqtt", url],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        online = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker), "-t",
                                 "gridcourier/rl1/availability", "-C", "1", "-W", "30"],
                                capture_output=True, text=True, check=False)
        assert online.stdout.strip() == "online"

        def cmd(*words: str) -> subprocess.CompletedProcess[str]:
            return subprocess.run([EXE, "cmd", "relocate", "--mqtt", url, "--robot", "rl1", *words],
                                  capture_output=True, text=True, check=False, timeout=60)

        done = cmd("--at", "lab", "--heading", "left")
        assert done.returncode == 0, done.stderr
        answer = json.loads(done.stdout)
        assert answer["answer"] == "relocated" and answer["cell"] == [2, 3] and answer["heading"] == "LEFT"
        refused = cmd("--at", "roof", "--heading", "up")
        assert refused.returncode == 1 and "roof" in refused.stderr and refused.stderr.count("\n") == 1
        bare = cmd()
        assert bare.returncode == 2 and "--at" in bare.stderr
    finally:
        robot.terminate()
        robot.wait(timeout=15)
