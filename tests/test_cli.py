"""The ``gridcourier`` command, called in-process through ``main(argv)`` and once as installed."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from gridcourier.grid import directions_to_cells
from gridcourier.launch.main import main
from gridcourier.protocol import Plan
from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.course import load_course


@pytest.fixture
def course_file(tmp_path: Path) -> Path:
    path = tmp_path / "course.json"
    assert main(["course", "new", "--rows", "7", "--cols", "9", "--density", "0.25", "--seed", "4",
                 "--out", str(path)]) == 0
    return path


def test_course_new_prints_a_solvable_seeded_course(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["course", "new", "--rows", "6", "--cols", "6", "--density", "0.3", "--seed", "2"]) == 0
    first = json.loads(capsys.readouterr().out)
    assert main(["course", "new", "--rows", "6", "--cols", "6", "--density", "0.3", "--seed", "2"]) == 0
    assert json.loads(capsys.readouterr().out) == first
    assert first["rows"] == 6 and len(first["obstacles"]) == round(0.3 * 34)


@pytest.mark.parametrize("kind", ["spiral", "maze", "room", "u-trap"])
def test_course_new_makes_the_deceptive_kinds(kind: str, tmp_path: Path) -> None:
    out = tmp_path / f"{kind}.json"
    assert main(["course", "new", "--kind", kind, "--rows", "15", "--cols", "15", "--seed", "3",
                 "--out", str(out)]) == 0
    course = load_course(out)
    best = shortest_length(course)
    manhattan = sum(abs(a - b) for a, b in zip(course.source, course.destination, strict=True))
    assert course.rows == course.cols == 15 and best is not None and best > manhattan


def test_course_new_kinds_are_the_generators() -> None:
    from gridcourier.launch.main import COURSE_KINDS
    from gridcourier.rl.cli import NEW_COURSE_KINDS

    assert COURSE_KINDS == NEW_COURSE_KINDS


def test_train_q_writes_the_paper_plan_and_a_json_summary(
        course_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plan.json"
    assert main(["train", str(course_file), "--algo", "q", "--seed", "3", "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert {"algo", "episodes", "steps", "seconds", "path_length", "bfs_length", "optimal"} <= set(summary)
    assert summary["algo"] == "q" and summary["optimal"] is True
    raw = json.loads(out.read_text())
    assert all(isinstance(d, str) and d in "0123" for d in raw["array"])
    course = load_course(course_file)
    plan = Plan.from_dict(raw)
    cells = directions_to_cells(course.source, plan.directions)
    assert cells[-1] == course.destination and len(cells) - 1 == shortest_length(course)


def test_train_without_out_prints_the_plan(course_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", str(course_file), "--algo", "q"]) == 0
    plan = json.loads(capsys.readouterr().out)
    assert plan["algo"] == "q" and plan["array"]


def test_model_file_rederives_the_plan(course_file: Path, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    model = tmp_path / "q.npz"
    assert main(["train", str(course_file), "--algo", "q", "--model", str(model), "--json"]) == 0
    trained = json.loads(capsys.readouterr().out)
    assert main(["path", str(model), "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["array"] == trained["array"]


def test_train_dqn(course_file: Path, capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch")
    assert main(["train", str(course_file), "--algo", "dqn", "--seed", "0", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["algo"] == "dqn" and summary["optimal"] is True


def test_course_show_draws_the_plan(course_file: Path, tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "plan.json"
    assert main(["train", str(course_file), "--algo", "q", "--out", str(out)]) == 0
    capsys.readouterr()
    assert main(["course", "show", str(course_file), str(out)]) == 0
    drawing = capsys.readouterr().out.splitlines()
    assert len(drawing) == 7 and all(len(line) == 9 for line in drawing)
    assert sum(line.count("*") for line in drawing) == shortest_length(load_course(course_file)) - 1


def test_course_show_accepts_the_bare_paper_array(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    course = tmp_path / "c.txt"
    course.write_text("S..\n.#.\n..D\n")
    plan = tmp_path / "p.json"
    plan.write_text('{"array": ["2", "2", "3", "3"]}')
    assert main(["course", "show", str(course), str(plan)]) == 0
    assert capsys.readouterr().out == "S**\n.#*\n..D\n"


@pytest.mark.parametrize(("files", "argv", "message"), [
    ({}, ["train", "{d}/missing.json", "--algo", "q"], "course file '{d}/missing.json' does not exist"),
    ({"c.json": "{oops"}, ["train", "{d}/c.json", "--algo", "q"], "c.json: course is not valid JSON"),
    ({"c.json": '{"rows": 3, "cols": 3, "source": [0, 0], "destination": [2, 2], '
                '"obstacles": [[0, 1], [1, 0], [1, 1]]}'},
     ["train", "{d}/c.json", "--algo", "q"], "no path from [0, 0] to [2, 2]"),
    ({"c.json": '{"rows": 3, "cols": 3, "source": [0, 0], "destination": [5, 2]}'},
     ["train", "{d}/c.json", "--algo", "q"], "destination [5, 2] is outside the 3x3 grid"),
    ({}, ["train", "x.json", "--algo", "sarsa"], "argument --algo: invalid choice: 'sarsa'"),
    ({}, ["train", "x.json"], "the following arguments are required: --algo"),
    ({}, ["course", "new", "--rows", "0", "--cols", "3"], "rows must be between 1 and 1024, got 0"),
    ({}, ["course", "new", "--rows", "three", "--cols", "3"], "argument --rows: invalid int value"),
    ({}, ["course", "new", "--kind", "maze", "--rows", "9", "--cols", "11"],
     "a maze course is square: --rows and --cols must be equal, got 9 and 11"),
    ({}, ["course", "new", "--kind", "spiral", "--rows", "9", "--cols", "9", "--density", "0.1"],
     "a spiral course has no --density"),
    ({}, ["course", "new", "--kind", "room", "--rows", "9", "--cols", "9", "--density", "2"],
     "density must be between 0 and 0.9, got 2.0"),
    ({}, ["course", "new", "--kind", "spiral", "--rows", "2", "--cols", "2"],
     "a spiral needs a side between 3 and 1024, got 2"),
    ({}, ["course", "new", "--kind", "lake", "--rows", "9", "--cols", "9"],
     "argument --kind: invalid choice"),
    ({"c.txt": "S..\n..D\n", "p.json": '{"array": ["7"]}'}, ["course", "show", "{d}/c.txt", "{d}/p.json"],
     "p.json: plan array[0] is not a direction code 0-3: '7'"),
    ({"c.txt": "S..\n..D\n", "p.json": '{"array": ["1"]}'}, ["course", "show", "{d}/c.txt", "{d}/p.json"],
     "move 0 (UP) from [0, 0] leaves the grid"),
    ({"m.npz": "junk"}, ["path", "{d}/m.npz"], "is not a gridcourier model"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                          files: dict[str, str], argv: list[str], message: str) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    assert run([a.format(d=tmp_path) for a in argv]) == 2
    err = capsys.readouterr().err
    assert message.format(d=tmp_path) in err
    assert err.count("\n") == 1 and "Traceback" not in err


def run(argv: list[str]) -> int | str | None:
    """``main(argv)``'s exit status, whether it returns it or argparse exits with it."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def test_argparse_errors_exit_2() -> None:
    with pytest.raises(SystemExit) as info:
        main(["train", "x.json", "--algo", "sarsa"])
    assert info.value.code == 2


def test_installed_console_script_runs(course_file: Path) -> None:
    beside = Path(sys.executable).parent / "gridcourier"
    exe = str(beside) if beside.exists() else shutil.which("gridcourier")
    if exe is None:
        pytest.skip("gridcourier is not installed on PATH")
    done = subprocess.run([exe, "train", str(course_file), "--algo", "q", "--json"],
                          capture_output=True, text=True, check=False, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["optimal"] is True
    bad = subprocess.run([exe, "train", str(course_file) + ".nope", "--algo", "q"],
                         capture_output=True, text=True, check=False, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr
