"""``calibrate`` recovers the simulated robot's true parameters; ``doctor`` passes a correct robot
and names each wiring fault injected into the simulator."""

from __future__ import annotations

import asyncio
import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from gridcourier.errors import ConfigError
from gridcourier.runtime.config import DriveConfig
from gridcourier.runtime.config_file import set_keys
from gridcourier.runtime.hardware.sim import WIRING_FAULTS, MiswiredRobot, SimObserver, SimParams, SimRobot
from gridcourier.runtime.motion.clock import SimulatedClock
from gridcourier.runtime.tools.calibrate import calibrate
from gridcourier.runtime.tools.doctor import doctor

EXE = str(Path(sys.executable).parent / "gridcourier")


def within(measured: float, true: float, share: float) -> bool:
    """Whether ``measured`` is within ``share`` (0.02: 2%) of ``true``."""
    return math.isfinite(measured) and abs(measured - true) <= share * abs(true)


def truth(p: SimParams, gain: tuple[float, float]) -> dict[str, float]:
    """The simulated robot's true calibration on its floor, from its physics (the floor rolls
    ``roll_bias`` further and slips ``turn_slip_bias`` more than the robot's nominal figures)."""
    per_metre = p.ticks_per_rev / (2 * math.pi * p.wheel_radius_m)
    return {"ticks_per_cell": p.cell_m * per_metre / (1 + p.floor.roll_bias),
            "ticks_per_turn": (math.pi / 2 * p.track_m * p.skid_factor / 2 * per_metre
                               * (1 + p.floor.turn_slip_bias)),
            "full_left": p.max_rev_s * p.ticks_per_rev * gain[0],
            "full_right": p.max_rev_s * p.ticks_per_rev * gain[1], "deadband": p.deadband}


@pytest.mark.parametrize(("params", "seed"), [
    (SimParams(), 1),
    (SimParams(wheel_radius_m=0.03, track_m=0.19, cell_m=0.25, deadband=0.18), 4),
    (SimParams(wheel_radius_m=0.035, track_m=0.14, cell_m=0.35, deadband=0.08, skid_factor=1.5), 9),
])
def test_calibrate_recovers_the_simulated_robots_true_parameters(params: SimParams, seed: int) -> None:
    async def go() -> None:
        clock = SimulatedClock()
        sim = SimRobot(clock, params=params, seed=seed)
        wrong = DriveConfig(ticks_per_cell=45.0, ticks_per_turn=25.0, deadband=0.3, full_duty_ticks_s=80.0)
        result = await calibrate(sim, clock, wrong, SimObserver(sim))
        true = truth(params, sim.gain)
        assert result.ticks_per_cell is not None and result.ticks_per_turn is not None
        assert within(result.ticks_per_cell, true["ticks_per_cell"], 0.02)
        assert within(result.ticks_per_turn, true["ticks_per_turn"], 0.02)
        assert within(result.full_duty_ticks_s[0], true["full_left"], 0.03)
        assert within(result.full_duty_ticks_s[1], true["full_right"], 0.03)
        assert all(abs(band - true["deadband"]) < 0.02 for band in result.deadband)
        assert sim.duty == (0.0, 0.0)

    asyncio.run(go())


def test_calibrate_measures_a_configured_gyros_sensitivity() -> None:
    """A gyro 2.5% too sensitive (within the datasheet's 3%): the angle it integrates over the two
    whole turns, against the angle measured, gives the correction; the ticks are as without it."""
    from gridcourier.runtime.hardware.sim_sensors import GyroSpec

    async def go() -> None:
        clock = SimulatedClock()
        sim = SimRobot(clock, params=SimParams(gyro=GyroSpec(scale_error=0.0)), seed=3)
        sim.gyro.scale = 1.025
        result = await calibrate(sim, clock, DriveConfig(), SimObserver(sim), gyro_scale=1.0)
        assert result.gyro_scale is not None
        assert result.sensor_values() == {"gyro_scale": round(result.gyro_scale, 5)}
        assert within(result.gyro_scale, 1 / 1.025, 0.001)
        assert result.ticks_per_turn is not None
        assert within(result.ticks_per_turn, truth(sim.params, sim.gain)["ticks_per_turn"], 0.02)
        other = SimulatedClock()
        plain = await calibrate(SimRobot(other, seed=3), other, DriveConfig(), None)
        assert plain.gyro_scale is None and plain.sensor_values() == {}

    asyncio.run(go())


def test_calibrate_writes_the_config_keeping_the_rest_and_prints_old_and_new(tmp_path: Path) -> None:
    conf = tmp_path / "runtime.toml"
    conf.write_text('robot_id = "bot"  # mine\n\n[drive]\n# guessed with a ruler\nticks_per_cell = 50.0\n'
                    "loop_hz = 50\n\n[pins]\nestop = 22\n\n[sensors]\ngyro = true\n")
    conf.chmod(0o640)
    done = subprocess.run([EXE, "calibrate", "--backend", "sim", "--config", str(conf), "--yes",
                           "--write", "--json"], capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["old"]["ticks_per_cell"] == 50.0 and report["written"] == str(conf)
    floor = SimParams().floor  # calibrated on the simulator's default floor
    assert within(report["new"]["ticks_per_cell"], 58.76 / (1 + floor.roll_bias), 0.02)
    assert within(report["new"]["ticks_per_turn"], 32.0 * (1 + floor.turn_slip_bias), 0.02)
    text = conf.read_text()
    assert "# guessed with a ruler" in text and 'robot_id = "bot"  # mine' in text and "estop = 22" in text
    data = tomllib.loads(text)
    assert data["drive"]["ticks_per_cell"] == report["new"]["ticks_per_cell"]
    assert data["pins"] == {"estop": 22}
    # the simulator's gyro is within 0.05% once calibrated: so is the correction measured
    assert report["old"]["gyro_scale"] == 1.0 and within(report["new"]["gyro_scale"], 1.0, 0.003)
    assert data["sensors"] == {"gyro": True, "gyro_scale": report["new"]["gyro_scale"]}
    assert conf.stat().st_mode & 0o777 == 0o640
    # the file it wrote is a configuration the runtime takes
    from gridcourier.runtime.config import load_runtime_config

    assert load_runtime_config(str(conf)).drive.ticks_per_cell == report["new"]["ticks_per_cell"]


def test_write_needs_the_config_file() -> None:
    done = subprocess.run([EXE, "calibrate", "--backend", "sim", "--yes", "--write"], capture_output=True,
                          text=True, check=False)
    assert done.returncode == 2 and "--write needs --config FILE" in done.stderr


def test_setting_keys_keeps_the_file_and_refuses_what_it_cannot_set_safely() -> None:
    text = "a = 1\n\n[drive]  # calibration\nticks_per_cell = 50.0 # old\n\n[pins]\nena = 12\n"
    out = set_keys(text, "drive", {"ticks_per_cell": 58.7, "deadband": 0.12})
    assert tomllib.loads(out) == {"a": 1, "drive": {"ticks_per_cell": 58.7, "deadband": 0.12},
                                  "pins": {"ena": 12}}
    assert "# old" in out and "# calibration" in out
    assert tomllib.loads(set_keys("", "drive", {"x": 1.5})) == {"drive": {"x": 1.5}}
    with pytest.raises(ConfigError, match="safely"):
        set_keys('drive = { ticks_per_cell = 1.0 }\n', "drive", {"ticks_per_cell": 2.0})


def test_doctor_passes_a_correct_robot(tmp_path: Path) -> None:
    conf = tmp_path / "pi.toml"
    office = Path(__file__).resolve().parents[1] / "examples" / "office.json"
    conf.write_text(f"course_file = {str(office)!r}\n[sensors]\ngyro = true\nrange = true\n")
    done = subprocess.run([EXE, "doctor", "--backend", "sim", "--config", str(conf), "--yes", "--json"],
                          capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    report = json.loads(done.stdout)
    assert report["ok"] is True and report["diagnosis"] == []
    assert all(set(c) == {"check", "expected", "seen", "ok"} and c["ok"] for c in report["checks"])
    names = [c["check"] for c in report["checks"]]
    assert "left wheel turns forward" in names and "e-stop input reads released" in names
    assert "gyro answers, standing still" in names
    assert {f"{side} range sensor ranges" for side in ("front", "left", "right")} <= set(names)
    assert "gyro sees the left motor turn the robot right" in names
    sense = next(c for c in report["checks"] if c["check"].startswith("gyro sees"))
    assert float(sense["seen"].split()[0]) > 5  # the left wheel's half second pivots it well past 2 deg


@pytest.mark.parametrize(("fault", "named"), [
    ("swapped-motor-left", "the left motor's leads are swapped"),
    ("swapped-motor-right", "the right motor's leads are swapped"),
    ("swapped-encoders", "the encoders are swapped"),
    ("dead-encoder-left", "the left encoder is dead or unwired"),
    ("dead-encoder-right", "the right encoder is dead or unwired"),
    ("disconnected-motor-left", "the left motor does not turn"),
    ("disconnected-motor-right", "the right motor does not turn"),
    ("gyro-upside-down", "the gyro reads a right turn as a left one"),
])
def test_doctor_names_each_wiring_fault(fault: str, named: str) -> None:
    from gridcourier.launch.main import SIM_FAULTS

    assert fault in WIRING_FAULTS and SIM_FAULTS == WIRING_FAULTS

    async def go() -> list[str]:
        clock = SimulatedClock()
        sim = SimRobot(clock, seed=2)
        report = await doctor(MiswiredRobot(sim, fault), clock, SimObserver(sim), estop_wired=True, gyro=True)
        assert not report.ok and sim.duty == (0.0, 0.0)
        return report.diagnosis

    diagnosis = asyncio.run(go())
    assert len(diagnosis) == 1 and diagnosis[0].startswith(named), diagnosis


def test_doctor_fails_with_status_1_and_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    from gridcourier.launch.main import main

    assert main(["doctor", "--backend", "sim", "--yes", "--sim-fault", "dead-encoder-right"]) == 1
    out = capsys.readouterr().out
    assert "right encoder ticks (right motor forward)" in out and "NO" in out
    assert "fault: the right encoder is dead or unwired" in out
    assert main(["doctor", "--backend", "sim", "--yes", "--sim-fault", "swapped-encoders", "--json"]) == 1
    assert json.loads(capsys.readouterr().out)["ok"] is False


def test_calibrate_on_a_robot_whose_encoder_is_dead_says_so_in_one_line() -> None:
    done = subprocess.run([EXE, "calibrate", "--backend", "sim", "--yes", "--json", "--sim-fault",
                           "dead-encoder-left"],
                          capture_output=True, text=True, check=False, timeout=60)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "the left wheel's encoder gave no edges" in done.stderr
