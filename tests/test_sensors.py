"""The sensors as the robot's users meet them: ``[sensors]`` in the TOML, ``drive --sensors``, the
service's ``lost`` state and its telemetry, and a long route driven to within a tenth of a cell."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest
from robots import has_event, make_linked
from waiting import until

from gridcourier.errors import ConfigError
from gridcourier.grid import Course, Direction
from gridcourier.launch.main import main
from gridcourier.protocol import RobotState, Telemetry
from gridcourier.runtime.config import RuntimeConfig, SensorConfig, load_runtime_config
from gridcourier.runtime.hardware.sim import SimRobot
from gridcourier.runtime.hardware.sim_drive import drive_simulated

PLAN = {"array": ["2", "2", "3", "3", "2", "2", "1", "2", "3", "3"], "start": [2, 0]}


def test_the_sensors_table_is_read_and_checked(tmp_path: Path) -> None:
    conf = tmp_path / "pi.toml"
    conf.write_text("[sensors]\ngyro = true\nlines = true\ngyro_address = 0x69\nline_left = 25\n"
                    "line_right = 26\nline_level = 0\ncell_m = 0.25\n"
                    "[drive]\ncell_m = 0.25\nticks_per_cell = 49.0\n")
    sensors = load_runtime_config(str(conf)).sensors
    assert (sensors.gyro, sensors.lines, sensors.gyro_address, sensors.line_left, sensors.line_level) == \
        (True, True, 0x69, 25, 0)
    assert sensors.names == ["gyro", "lines"]
    for table, message in (("colour = 1", "unknown key 'colour'"),
                           ("lines = true\nline_left = 17", "line_left shares GPIO 17 with encoder_left"),
                           ("lines = true\ngyro = true\nline_right = 3",
                            "line_right shares GPIO 3 with I2C SCL"),
                           ("line_left = 24", "line_left and line_right share GPIO 24"),
                           ("gyro = 1", "gyro must be true or false"),
                           ("gyro_address = 300", "gyro_address must be an integer"),
                           ("lines = true\nline_ahead_m = 0.2", "more than half a cell"),
                           ("cell_m = 0.1", r"cell_m 0.1 differs from \[drive\] cell_m 0.3"),
                           ("range_addresses = [0x11, 0x12]", "range_addresses must be three I2C addresses"),
                           ("range_addresses = [0x11, 0x12, 0x80]", "range_addresses must be three"),
                           ("range_addresses = [0x11, 0x12, 0x11]", "range_addresses must differ"),
                           ("range = true\ngyro = true\nrange_addresses = [0x68, 0x12, 0x13]",
                            "a range sensor and the gyro share address 0x68 on I2C bus 1")):
        conf.write_text(f"[sensors]\n{table}\n")
        with pytest.raises(ConfigError, match=message):
            load_runtime_config(str(conf))


@pytest.mark.parametrize(("names", "expected"), [
    ("gyro,lines", ["gyro", "lines"]), ("lines,gyro", ["gyro", "lines"]), ("gyro", ["gyro"]),
    ("lines", ["lines"]), ("none", [])])
def test_sensor_lists_name_subsets_of_gyro_and_lines(names: str, expected: list[str]) -> None:
    assert SensorConfig.of(names).names == expected


@pytest.mark.parametrize("bad", ["", "gyro,gyro", "lidar", "none,gyro", "gyro lines"])
def test_a_bad_sensor_list_is_refused(bad: str) -> None:
    with pytest.raises(ConfigError, match="subset of gyro,lines,range"):
        SensorConfig.of(bad)


def test_drive_takes_sensors_and_reports_them(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps(PLAN))
    assert main(["drive", str(plan), "--json"]) == 0  # the simulator's default: gyro and lines
    fused = json.loads(capsys.readouterr().out)
    assert fused["sensors"] == ["gyro", "lines"] and fused["arrived"] and fused["lost"] is None
    assert fused["final_error_cells"] <= 0.05 and fused["estimate_error_cells"] <= 0.05
    assert main(["drive", str(plan), "--sensors", "none", "--json"]) == 0
    alone = json.loads(capsys.readouterr().out)
    assert alone["sensors"] == [] and alone["final_error_cells"] > fused["final_error_cells"]
    assert main(["drive", str(plan), "--sensors", "compass"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "subset of gyro,lines" in err


def test_a_long_route_lands_within_a_tenth_of_a_cell_with_gyro_and_lines() -> None:
    """A staircase with a turn every cell, 40 moves: far off with the encoders alone."""
    route = [2, 3] * 20
    fused = drive_simulated(route, (0, 0), Direction.RIGHT, seed=5, sensors=SensorConfig.of("gyro,lines"))
    assert fused.lost is None and fused.final_error_cells <= 0.1 and fused.max_cell_error_cells <= 0.2
    assert fused.heading_error_deg <= 3.0
    alone = drive_simulated(route, (0, 0), Direction.RIGHT, seed=5)
    assert alone.final_error_cells > 0.3


async def test_a_lost_robot_stops_reports_and_waits_for_the_operator() -> None:
    """The robot stands 0.35 cell further on than it believes: its first line fixes disagree. It
    stops with the motors at zero, reports ``lost``, holds the next plan, and after ``resume``
    (the operator has put it back on its cell; a ``stop`` in between changes nothing) drives."""
    robot = make_linked(sensors=SensorConfig(lines=True))
    service = robot.service
    sim = service.hw
    assert isinstance(sim, SimRobot)
    sim.pose.x += 0.35
    service.submit_document({"array": ["2", "2", "2"]}, "mqtt")
    task = asyncio.create_task(service.run(robot.tasks))
    try:
        await until(lambda: service.state == "lost", 20, "lost")
        assert sim.duty == (0.0, 0.0)
        lost = [e for e in service.events if e["event"] == "lost"]
        assert len(lost) == 1 and "put the robot on cell [0, " in lost[0]["reason"]
        state = RobotState.from_dict(json.loads(service.status().to_json()))
        assert state.state == "lost" and state.sensors == "lines" and state.fault
        where = service.cell
        service.submit_document({"array": ["2"], "start": list(where)}, "mqtt")
        await until(lambda: sum(e["event"] == "plan_accepted" for e in service.events) == 2, 10, "accepted")
        assert service.state == "lost" and sim.duty == (0.0, 0.0)  # held, not driven
        service.command("stop")  # (drops the held plan)
        sim.pose.x, sim.pose.y = where[1] + 0.5, where[0] + 0.5  # the operator puts it back
        service.command("resume")
        assert service.state == "idle" and service.controller.lost is None
        service.submit_document({"array": ["2"], "start": list(where), "plan_id": "again"}, "mqtt")
        await until(lambda: has_event(service, "arrived"), 20, "arrival after resume")
        assert service.state == "idle" and service.cell == (where[0], where[1] + 1)
        telemetry = Telemetry.from_dict(json.loads(service.telemetry().to_json()))
        assert telemetry.pose_sigma is not None and 0 < telemetry.pose_sigma[0] < 0.1
        assert telemetry.fixes is not None and telemetry.fixes >= 1
        assert math.hypot(sim.pose.x - (where[1] + 1.5), sim.pose.y - (where[0] + 0.5)) < 0.1
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


async def test_without_sensors_the_state_says_none() -> None:
    robot = make_linked()
    assert robot.service.status().sensors == "none"
    assert RuntimeConfig().sensors.names == []


def test_the_readmes_sensors_table_is_a_valid_configuration(tmp_path: Path) -> None:
    import re

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = re.search(r"```toml\n(\[sensors\].*?)```", readme, re.S)
    assert block is not None
    conf = tmp_path / "pi.toml"
    conf.write_text(block.group(1))
    course = tmp_path / "course.json"  # range sensors need the robot's course (a taped grid's here)
    course.write_text(json.dumps(Course(rows=3, cols=4, source=(0, 0), destination=(2, 3)).to_dict()))
    sensors = load_runtime_config(str(conf), course_file=str(course)).sensors
    assert sensors.names == ["gyro", "lines", "range"] and sensors.line_spacing_m == 0.14
    assert sensors.range_addresses == (0x11, 0x12, 0x13) and sensors.range_cone_deg == 1.0


def test_range_sensors_on_a_pi_backend_are_taken_with_their_course(tmp_path: Path) -> None:
    course = tmp_path / "course.json"
    course.write_text(json.dumps(Course(rows=3, cols=4, source=(0, 0), destination=(2, 3)).to_dict()))
    conf = tmp_path / "pi.toml"
    conf.write_text('backend = "pigpio"\n[sensors]\nrange = true\ngyro = true\n'
                    "range_addresses = [0x21, 0x22, 0x23]\n")
    with pytest.raises(ConfigError, match="range needs the robot's own course"):
        load_runtime_config(str(conf))
    config = load_runtime_config(str(conf), course_file=str(course))
    assert config.sensors.range and config.sensors.range_addresses == (0x21, 0x22, 0x23)
