"""Reading, checking, writing and drawing course files."""

from __future__ import annotations

import itertools
import random
from pathlib import Path

import pytest

from gridcourier.errors import CourseError
from gridcourier.grid import Course
from gridcourier.rl.bfs import shortest_length, shortest_path
from gridcourier.rl.course import load_course, parse_course, parse_text_map, render_map, save_course
from gridcourier.rl.generate import random_course

TEXT = """\
S..#
.#..
...D
"""


def test_text_map_parses_to_the_same_course_as_json(tmp_path: Path) -> None:
    course = parse_text_map(TEXT)
    assert course.rows == 3 and course.cols == 4
    assert course.source == (0, 0) and course.destination == (2, 3)
    assert course.obstacles == {(0, 3), (1, 1)}
    json_file = tmp_path / "c.json"
    save_course(json_file, course)
    assert load_course(json_file) == course
    txt_file = tmp_path / "c.txt"
    save_course(txt_file, course)
    assert txt_file.read_text() == TEXT
    assert load_course(txt_file).obstacles == course.obstacles


@pytest.mark.parametrize(("text", "message"), [
    ("{not json", "course is not valid JSON"),
    ("S..\n.x.\n..D\n", "text map has unknown character 'x' at [1, 1]"),
    ("S..\n..\n..D\n", "text map row 1 has 2 cells, row 0 has 3"),
    ("...\n..D\n", "text map has no source 'S'"),
    ("S..\n...\n", "text map has no destination 'D'"),
    ("SS.\n..D\n", "text map has a second source at [0, 1]"),
    ("", "text map is empty"),
    ('{"rows": 3, "cols": 3, "source": [0, 0], "destination": [2, 2], "obstacles": [[1, 0], [1, 1], [1, 2]]}',
     "no path from [0, 0] to [2, 2]"),
    ('{"rows": 2000, "cols": 3, "source": [0, 0], "destination": [2, 2]}',
     "rows must be between 1 and 1024, got 2000"),
])
def test_bad_courses_get_one_clear_message(text: str, message: str) -> None:
    with pytest.raises(CourseError) as info:
        parse_course(text)
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_load_course_file_errors(tmp_path: Path) -> None:
    with pytest.raises(CourseError, match="does not exist"):
        load_course(tmp_path / "missing.json")
    with pytest.raises(CourseError, match="is a directory"):
        load_course(tmp_path)
    binary = tmp_path / "bin.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(CourseError, match="not UTF-8"):
        load_course(binary)


def test_source_equal_to_destination_is_valid() -> None:
    course = parse_course('{"rows": 2, "cols": 2, "source": [1, 1], "destination": [1, 1]}')
    assert shortest_length(course) == 0
    assert shortest_path(course) == [(1, 1)]


def test_render_map_marks_path() -> None:
    course = parse_text_map(TEXT)
    path = shortest_path(course)
    assert path is not None
    drawing = render_map(course, path)
    assert drawing.count("*") == len(path) - 2
    assert drawing.splitlines()[0].startswith("S")


def test_bfs_shortest_path_is_valid_and_shortest() -> None:
    course = parse_text_map("S.#.\n..#.\n....\n#..D\n")
    path = shortest_path(course)
    assert path is not None
    assert len(path) - 1 == shortest_length(course) == 6
    assert all(course.is_free(c) for c in path)
    assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in itertools.pairwise(path))


@pytest.mark.parametrize(("rows", "cols", "density", "seed"),
                         [(10, 10, 0.3, 1), (30, 20, 0.4, 7), (50, 50, 0.45, 3)])
def test_random_course_is_seeded_solvable_and_dense(rows: int, cols: int, density: float, seed: int) -> None:
    a = random_course(rows, cols, density, seed)
    b = random_course(rows, cols, density, seed)
    assert a == b
    assert a != random_course(rows, cols, density, seed + 1)
    assert shortest_length(a) is not None
    assert len(a.obstacles) == round(density * (rows * cols - 2))


@pytest.mark.parametrize(("kw", "message"), [
    ({"rows": 0}, "rows must be between 1 and 1024"),
    ({"density": 0.95}, "density must be between 0 and 0.9"),
])
def test_random_course_rejects_bad_arguments(kw: dict[str, float], message: str) -> None:
    args: dict[str, float] = {"rows": 5, "cols": 5, "density": 0.2, "seed": 0}
    args.update(kw)
    with pytest.raises(CourseError, match=message):
        random_course(int(args["rows"]), int(args["cols"]), args["density"], int(args["seed"]))


def test_course_equality_ignores_obstacle_order() -> None:
    a = Course(rows=3, cols=3, source=(0, 0), destination=(2, 2), obstacles=frozenset({(1, 1), (0, 2)}))
    assert Course.from_dict(a.to_dict()) == a


def test_the_quick_connectivity_check_agrees_with_the_breadth_first_search() -> None:
    from gridcourier.grid import Course
    from gridcourier.rl.bfs import connected, shortest_length

    rng = random.Random(5)
    for _ in range(300):
        rows, cols = rng.randint(1, 12), rng.randint(1, 12)
        cells = [(r, c) for r in range(rows) for c in range(cols)]
        source, destination = rng.choice(cells), rng.choice(cells)
        blocked = {c for c in cells if rng.random() < 0.35} - {source, destination}
        course = Course(rows=rows, cols=cols, source=source, destination=destination,
                        obstacles=frozenset(blocked))
        assert connected(course) == (shortest_length(course) is not None)
