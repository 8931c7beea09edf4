"""``gridcourier decode`` and ``gridcourier drive`` as scripts use them."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gridcourier.launch.main import main


def run(argv: list[str]) -> int | str | None:
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


@pytest.fixture
def plan(tmp_path: Path) -> Path:
    path = tmp_path / "plan.json"
    path.write_text('{"array": ["2", "2", "3", "3", "2", "2", "1", "2", "3", "3"], "start": [2, 0]}')
    return path


def test_decode_prints_one_move_per_line(plan: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["decode", str(plan), "--heading", "up"]) == 0
    lines = capsys.readouterr().out.split()
    assert lines[:3] == ["RIGHT", "FORWARD", "FORWARD"]
    assert lines.count("FORWARD") == 10
    assert set(lines) <= {"FORWARD", "RIGHT", "LEFT", "U-TURN"}
    assert main(["decode", str(plan), "--heading", "0"]) == 0
    assert capsys.readouterr().out.split()[:2] == ["U-TURN", "FORWARD"]


def test_decode_accepts_integer_arrays(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "p.json"
    path.write_text('{"array": [1, 1]}')
    assert main(["decode", str(path), "--heading", "right"]) == 0
    assert capsys.readouterr().out.split() == ["LEFT", "FORWARD", "FORWARD"]


def test_drive_reports_json(plan: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["drive", str(plan), "--backend", "sim", "--seed", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["arrived"] is True
    assert {"final_error_cells", "max_cell_error_cells", "heading_error_deg", "seconds"} <= set(report)
    assert report["final_error_cells"] <= 0.1


def test_drive_with_course_starts_at_its_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    course = tmp_path / "c.json"
    course.write_text('{"rows": 3, "cols": 3, "source": [0, 0], "destination": [2, 2], '
                      '"obstacles": [[1, 1]]}')
    plan = tmp_path / "p.json"
    plan.write_text('{"array": ["2", "2", "3", "3"]}')
    assert main(["drive", str(plan), "--course", str(course), "--json", "--speed", "1.5"]) == 0
    assert json.loads(capsys.readouterr().out)["arrived"] is True
    plan.write_text('{"array": ["3", "2"]}')
    assert run(["drive", str(plan), "--course", str(course)]) == 2
    assert "enters obstacle [1, 1]" in capsys.readouterr().err


@pytest.mark.parametrize(("body", "argv", "message"), [
    ('{"array": ["9"]}', ["decode", "{p}"], "array[0] is not a direction code 0-3: '9'"),
    ("[]", ["decode", "{p}"], "a plan must be a JSON object"),
    ('{"array": []}', ["decode", "{p}", "--heading", "north"], "argument --heading: direction must be"),
    ('{"array": ["2"]}', ["drive", "{p}", "--backend", "pigpio"], "argument --backend: invalid choice"),
    ('{"array": ["2"]}', ["drive", "{p}", "--speed", "9"], "--speed must be between 0.1 and 3"),
    (None, ["decode", "{p}"], "does not exist"),
])
def test_bad_plans_exit_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        body: str | None, argv: list[str], message: str) -> None:
    path = tmp_path / "p.json"
    if body is not None:
        path.write_text(body)
    assert run([a.format(p=path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
