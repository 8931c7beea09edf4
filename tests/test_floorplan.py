"""Floor plans become courses: maps the tests draw (rooms, corridors, doors, unknown space) in every
format map_server reads, the inflation rule, the frame, and one line for each bad map."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from gridcourier.errors import MapError
from gridcourier.grid import Course
from gridcourier.places import MapFrame
from gridcourier.rl.bfs import shortest_length
from gridcourier.rl.course import load_course
from gridcourier.rl.floorplan import import_map, inflate, reduce_to_cells
from gridcourier.rl.mapfile import parse_map_yaml

EXE = str(Path(sys.executable).parent / "gridcourier")
RES = 0.05  # metres per pixel
FREE, WALL, UNKNOWN = 254, 0, 205


def building(door_m: float, *, width_m: float = 6.0, height_m: float = 3.0) -> np.ndarray:
    """Two rooms side by side, an outer wall, a dividing wall with one door of ``door_m``, and an
    unknown strip along the bottom (a place the mapping run never saw)."""
    w, h = round(width_m / RES), round(height_m / RES)
    img = np.full((h, w), FREE, dtype=np.uint8)
    t = 2  # wall thickness: 0.1 m
    img[:t, :] = img[-t:, :] = img[:, :t] = img[:, -t:] = WALL
    mid = w // 2
    img[:, mid - 1:mid + 1] = WALL
    door = round(door_m / RES)
    top = h // 2 - door // 2
    img[top:top + door, mid - 1:mid + 1] = FREE
    img[-12:-t, t:w // 4] = UNKNOWN
    return img


def write_map(folder: Path, img: np.ndarray, *, kind: str = "P5", yaml_extra: str = "",
              origin: str = "[-1.0, -2.0, 0.0]", negate: int = 0) -> Path:
    """The map as ``map.yaml`` beside its image, in the format ``kind``."""
    h, w = img.shape
    if kind == "P5":
        name, data = "map.pgm", b"P5\n# CREATOR: the tests\n%d %d\n255\n" % (w, h) + img.tobytes()
    elif kind == "P2":
        rows = "\n".join(" ".join(str(v) for v in row) for row in img)
        name, data = "map.pgm", f"P2\n# an ASCII map\n{w} # width\n{h}\n# max:\n255\n{rows}\n".encode()
    elif kind == "P5-16":
        name = "map.pgm"
        data = b"P5\n%d %d\n65535\n" % (w, h) + (img.astype(">u2") * 257).tobytes()
    elif kind in ("PNG", "PNG-RGBA"):
        name = "map.png"
        picture = Image.fromarray(img, mode="L")
        if kind == "PNG-RGBA":
            picture = picture.convert("RGBA")
        out = io.BytesIO()
        picture.save(out, format="PNG", optimize=True)
        data = out.getvalue()
    else:
        raise AssertionError(kind)
    (folder / name).write_bytes(data)
    yaml = folder / "map.yaml"
    yaml.write_text(f"# a map_server map\nimage: {name}\nresolution: {RES}\norigin: {origin}\n"
                    f"negate: {negate}\noccupied_thresh: 0.65\nfree_thresh: 0.196  # ROS's defaults\n"
                    f"{yaml_extra}")
    return yaml


def cell_of(course: Course, x: float, y: float) -> tuple[int, int]:
    assert course.frame is not None
    return course.frame.cell_at(x, y, course.rows)


# in the map's frame (origin [-1, -2]): the left room's centre and the right room's
LEFT_ROOM, RIGHT_ROOM = (-1.0 + 1.5, -2.0 + 1.5), (-1.0 + 4.5, -2.0 + 1.5)


def rooms_connected(course: Course) -> bool:
    a, b = cell_of(course, *LEFT_ROOM), cell_of(course, *RIGHT_ROOM)
    return shortest_length(course.with_changes(source=a, destination=b)) is not None


@pytest.mark.parametrize(("door_m", "radius_m", "margin_m", "open_"), [
    (0.8, 0.15, 0.05, True),    # 0.8 m door, 0.4 m robot with its margin: it passes
    (0.35, 0.15, 0.05, False),  # narrower than the robot plus margin: closed
    (0.35, 0.0, 0.0, True),     # the same door for a point robot: open (the inflation closed it)
    (0.5, 0.2, 0.05, False),    # narrower than the robot alone
])
def test_a_door_narrower_than_the_robot_plus_margin_is_closed(tmp_path: Path, door_m: float,
                                                              radius_m: float, margin_m: float,
                                                              open_: bool) -> None:
    yaml = write_map(tmp_path, building(door_m))
    course = import_map(yaml, cell_m=0.1, robot_radius_m=radius_m, margin_m=margin_m).course
    assert rooms_connected(course) is open_


def test_a_free_cell_keeps_the_robot_clear_of_every_wall_and_unknown_pixel(tmp_path: Path) -> None:
    img = building(0.8)
    radius = 0.15 + 0.05
    report = import_map(write_map(tmp_path, img), cell_m=0.1, robot_radius_m=0.15, margin_m=0.05)
    course = report.course
    blocked_px = np.argwhere(img != FREE)  # walls and unknown, in pixels (row 0 at the top)
    h = img.shape[0]
    # every free cell: its whole square is at least `radius` from the centre of any non-free pixel
    free = [(r, c) for r in range(course.rows) for c in range(course.cols) if course.is_free((r, c))]
    for r, c in free[::7]:
        x0, x1 = c * 0.1, (c + 1) * 0.1                      # metres from the image's left edge
        y0, y1 = (course.rows - r - 1) * 0.1, (course.rows - r) * 0.1  # from its bottom edge
        px = (blocked_px[:, 1] + 0.5) * RES
        py = (h - blocked_px[:, 0] - 0.5) * RES
        dx = np.maximum(np.maximum(x0 - px, 0), px - x1)
        dy = np.maximum(np.maximum(y0 - py, 0), py - y1)
        assert np.sqrt(dx * dx + dy * dy).min() > radius - RES, (r, c)
    # the unknown strip and what lies past the image are not free
    assert not course.is_free(cell_of(course, -1.0 + 0.5, -2.0 + 0.3))
    assert report.summary()["inflation_px"] == 4


def test_free_pixels_at_the_images_edge_keep_the_robot_off_it(tmp_path: Path) -> None:
    """Past the image's edge nothing is known: a map whose free space runs to the edge (a mapping
    run that stopped there) gives no free cell whose robot would reach beyond it. (A course cell
    0.15 m from an open edge was free, and the robot's body came 2 cm from it.)"""
    img = np.full((40, 60), FREE, dtype=np.uint8)  # 3 m x 2 m, free to every edge
    course = import_map(write_map(tmp_path, img), cell_m=0.1, robot_radius_m=0.15).course
    free = [(r, c) for r in range(course.rows) for c in range(course.cols) if course.is_free((r, c))]
    assert free and min(min(r, c, course.rows - 1 - r, course.cols - 1 - c) for r, c in free) == 2
    plain = import_map(write_map(tmp_path, img), cell_m=0.1).course  # no radius: nothing to keep
    assert not plain.obstacles


@pytest.mark.parametrize("kind", ["P2", "P5-16", "PNG", "PNG-RGBA"])
def test_every_image_format_gives_the_same_course(tmp_path: Path, kind: str) -> None:
    img = building(0.8)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    ref = import_map(write_map(tmp_path / "a", img), cell_m=0.1, robot_radius_m=0.1).course
    other = import_map(write_map(tmp_path / "b", img, kind=kind), cell_m=0.1, robot_radius_m=0.1).course
    assert other.obstacles == ref.obstacles and (other.rows, other.cols) == (ref.rows, ref.cols)


def test_negate_scale_and_raw_modes_read_as_map_server_reads_them(tmp_path: Path) -> None:
    img = building(0.8)
    plain = import_map(write_map(tmp_path, img), cell_m=0.1).course
    negated = import_map(write_map(tmp_path, 255 - img, negate=1), cell_m=0.1).course
    assert negated.obstacles == plain.obstacles
    # scale: a shade between the thresholds is a probability, so not free; raw: 0 free, 100 occupied
    grey = img.copy()
    grey[40:44, 10:14] = 150  # occupancy 0.41: between free_thresh and occupied_thresh
    scaled = import_map(write_map(tmp_path, grey, yaml_extra="mode: scale\n"), cell_m=0.1).course
    assert len(scaled.obstacles) > len(plain.obstacles)
    raw = np.where(img == FREE, 0, np.where(img == WALL, 100, 255)).astype(np.uint8)
    from_raw = import_map(write_map(tmp_path, raw, yaml_extra="mode: raw\n"), cell_m=0.1).course
    assert from_raw.obstacles == plain.obstacles


def test_cells_map_back_to_metres_in_the_maps_frame(tmp_path: Path) -> None:
    yaml = write_map(tmp_path, building(0.8), origin="[-1.0, -2.0, 0.0]")
    places = {"left": {"x": LEFT_ROOM[0], "y": LEFT_ROOM[1]}, "desk": {"cell": [5, 40]}}
    course = import_map(yaml, cell_m=0.1, places=places, source="left", destination="desk").course
    image = str((tmp_path / "map.pgm").resolve())
    assert course.frame == MapFrame(cell_m=0.1, origin=(-1.0, -2.0, 0.0), image=image, resolution_m=RES)
    left = course.place_map()["left"]
    x, y = course.frame.centre_of(left, course.rows)
    assert abs(x - LEFT_ROOM[0]) <= 0.05 + 1e-9 and abs(y - LEFT_ROOM[1]) <= 0.05 + 1e-9
    assert (course.source, course.destination) == (left, (5, 40))
    # a rotated frame: the same point in and out
    turned = MapFrame(cell_m=0.25, origin=(3.0, -1.0, math.pi / 6))
    for cell in [(0, 0), (7, 3), (19, 11)]:
        assert turned.cell_at(*turned.centre_of(cell, 20), 20) == cell


def test_the_course_file_keeps_places_and_frame_and_plans_leave_them_out(tmp_path: Path) -> None:
    yaml = write_map(tmp_path, building(0.8))
    out = tmp_path / "office.json"
    places = tmp_path / "places.toml"
    places.write_text(f'[left]\nx = {LEFT_ROOM[0]}\ny = {LEFT_ROOM[1]}\n\n["lab 2"]\ncell = [10, 45]\n')
    done = subprocess.run([EXE, "course", "import", str(yaml), "--cell", "0.1", "--robot-radius", "0.15",
                           "--margin", "0.05", "--places", str(places), "--out", str(out), "--json"],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["places"] == {"left": list(cell_of(load_course(out), *LEFT_ROOM)), "lab 2": [10, 45]}
    course = load_course(out)
    assert course.frame is not None and course.frame.image == "map.pgm"  # beside the course: relative
    trained = subprocess.run([EXE, "train", str(out), "--algo", "q", "--from", "left", "--to", "lab 2",
                              "--json", "--out", str(tmp_path / "plan.json")],
                             capture_output=True, text=True, check=False)
    assert trained.returncode == 0, trained.stderr
    assert json.loads(trained.stdout)["optimal"] is True
    plan = json.loads((tmp_path / "plan.json").read_text())
    assert plan["start"] == summary["places"]["left"]
    assert "places" not in plan["course"] and "map" not in plan["course"]
    picture = subprocess.run([EXE, "course", "export", str(out), str(tmp_path / "run.png"), "--plan",
                              str(tmp_path / "plan.json"), "--stops", "left,lab 2", "--json"],
                             capture_output=True, text=True, check=False)
    assert picture.returncode == 0, picture.stderr
    shown = json.loads(picture.stdout)
    with Image.open(tmp_path / "run.png") as png:
        assert png.size == (shown["width"], shown["height"]) == (120, 60)  # the map's own pixels
    assert shown["floor_plan"] is True and shown["route_moves"] == len(plan["array"])


def test_inflation_is_the_disc_of_the_radius() -> None:
    rng = np.random.default_rng(4)
    for radius in (0.0, 1.0, 1.5, 2.0, 3.7):
        grid = rng.random((23, 31)) < 0.03
        got = inflate(grid, radius)
        want = np.zeros_like(grid)
        for y, x in np.argwhere(grid):
            yy, xx = np.ogrid[:23, :31]
            want |= (yy - y) ** 2 + (xx - x) ** 2 <= radius * radius + 1e-9
        assert (got == want).all(), radius


def test_cells_that_do_not_divide_the_pixels_are_blocked_if_any_pixel_they_touch_is() -> None:
    unsafe = np.zeros((11, 10), dtype=bool)
    unsafe[10, 4] = True  # bottom row, fifth column
    blocked = reduce_to_cells(unsafe, 0.1, 0.25)  # 2.5 pixels a cell: 5 rows (the top one partly off) x 4
    assert blocked.shape == (5, 4)
    # pixel column 4 (4-5) touches cell 1 (2.5-5), not cell 2 (5-7.5); the grid is anchored at the
    # bottom-left, so the bottom pixel row is in the bottom cell row
    assert blocked[4, 1] and not blocked[4, 2] and not blocked[3, 1]
    assert blocked[0].all()  # the top cell row reaches past the image: unknown


def test_bands_give_what_the_whole_image_gives(monkeypatch: pytest.MonkeyPatch) -> None:
    """Inflation and the reduction to cells work a band of rows at a time: the bands' edges (a disc
    reaching across one, a cell straddling one) change nothing."""
    from gridcourier.rl import floorplan

    rng = np.random.default_rng(9)
    grid = rng.random((97, 61)) < 0.01
    whole_inflated = inflate(grid, 4.6)
    whole_cells = reduce_to_cells(whole_inflated, 0.05, 0.17)
    for rows in (1, 5, 13):
        monkeypatch.setattr(floorplan, "BAND_ROWS", rows)
        assert (inflate(grid, 4.6) == whole_inflated).all(), rows
    assert (reduce_to_cells(whole_inflated, 0.05, 0.17) == whole_cells).all()
    # the reduction against a cell-by-cell count of the pixels each cell touches
    per_cell = 0.17 / 0.05
    flipped = whole_inflated[::-1]
    for row in range(whole_cells.shape[0]):
        for col in range(whole_cells.shape[1]):
            y0, y1 = math.floor(row * per_cell + 1e-9), math.ceil((row + 1) * per_cell - 1e-9)
            x0, x1 = math.floor(col * per_cell + 1e-9), math.ceil((col + 1) * per_cell - 1e-9)
            want = y1 > grid.shape[0] or x1 > grid.shape[1] or bool(flipped[y0:y1, x0:x1].any())
            assert whole_cells[-1 - row, col] == want, (row, col)


def test_a_big_plan_costs_a_few_bytes_a_pixel(tmp_path: Path) -> None:
    """A 35 KB PNG of 25 megapixels took 730 MB to import (whole-image RGBA copies, float channels
    and 64-bit prefix sums); now the shades and a few boolean planes."""
    import tracemalloc

    img = np.full((5000, 5000), FREE, dtype=np.uint8)
    img[100:200, 100:4000] = WALL
    png = tmp_path / "big.png"
    Image.fromarray(img, "L").save(png)
    tracemalloc.start()
    try:
        report = import_map(png, cell_m=0.3, robot_radius_m=0.1, resolution_m=0.01)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert report.course.rows == report.course.cols == 167
    assert peak < 10 * 25_000_000, f"{peak / 1e6:.0f} MB"


@pytest.mark.parametrize(("setup", "message"), [
    (lambda d: (d / "map.pgm").unlink(), "map image file '.*map.pgm' does not exist"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution: 0.05\nfree_thresh: 0.7\n"),
     "thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1"),
    (lambda d: (d / "map.pgm").write_bytes((d / "map.pgm").read_bytes()[:-100]), "map.pgm is truncated"),
    (lambda d: (d / "map.yaml").write_text("name: a robot\nspeed: 3\n"),
     "is not a ROS map YAML: it has no 'image'"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution:\n  x: 1\n"), "is not 'key: value'"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution: &a 0.05\n"), "must be a plain value"),
    (lambda d: (d / "map.pgm").write_bytes(b"GIF89a" + b"\0" * 50), "neither a PGM"),
    (lambda d: (d / "map.pgm").write_bytes(b"P5\n99999 99999\n255\n"), "the most is 25,000,000 pixels"),
    (lambda d: (d / "map.pgm").write_bytes(b"P5\n4 4\n255\n" + bytes([0, 255, 9, 255] * 3)),
     "truncated: 4x4 needs 16 bytes"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution: -1\n"), "resolution must be between"),
    (lambda d: (d / "map.yaml").write_text("image: map.pgm\nresolution: 0.05\nmode: fancy\n"),
     "mode must be one of"),
    (lambda d: (d / "map.yaml").write_bytes(b"image: \xff\n"), "not UTF-8"),
])
def test_a_bad_map_is_one_line_and_exit_status_2(tmp_path: Path, setup: object, message: str,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    import re

    from gridcourier.launch.main import main

    write_map(tmp_path, building(0.8))
    setup(tmp_path)  # type: ignore[operator]
    status = main(["course", "import", str(tmp_path / "map.yaml"), "--cell", "0.1", "--out",
                   str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert status == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert re.search(message, err), err
    assert not (tmp_path / "c.json").exists()


def test_bad_import_arguments_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    yaml = write_map(tmp_path, building(0.8))
    cases = [(["--cell", "0.001"], "the most is 1024 a side"),
             (["--cell", "0.1", "--robot-radius", "-1"], "--robot-radius must be"),
             (["--cell", "0.1", "--robot-radius", "2"],
              "fewer than two free cells|no cell of the map is free"),
             (["--cell", "0.1", "--source", "kitchen"], "neither ROW,COL nor a place"),
             (["--cell", "0.1", "--source", "0,0"], "source \\[0, 0\\] is on an obstacle")]
    import re

    from gridcourier.launch.main import main

    for extra, message in cases:
        status = main(["course", "import", str(yaml), *extra, "--out", str(tmp_path / "c.json")])
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1, (extra, err)
        assert re.search(message, err), (extra, err)
    bare = subprocess.run([EXE, "course", "import", str(tmp_path / "map.pgm"), "--cell", "0.1", "--out",
                           str(tmp_path / "c.json")], capture_output=True, text=True, check=False)
    assert bare.returncode == 2 and "give its --resolution" in bare.stderr


def test_a_bare_image_with_a_resolution_and_origin_imports(tmp_path: Path) -> None:
    write_map(tmp_path, building(0.8))
    report = import_map(tmp_path / "map.pgm", cell_m=0.1, resolution_m=RES, origin=(-1.0, -2.0, 0.0))
    assert rooms_connected(report.course)


def test_the_yaml_reader_takes_map_servers_subset_only() -> None:
    data = parse_map_yaml("image: 'my map.pgm'  # quoted\nresolution: 0.05\norigin: [-1, 2.5, 0]\n"
                          "negate: no\n---\n")
    assert data == {"image": "my map.pgm", "resolution": 0.05, "origin": [-1, 2.5, 0], "negate": False}
    with pytest.raises(MapError, match="given twice"):
        parse_map_yaml("image: a\nimage: b\n")
    with pytest.raises(MapError, match="unclosed list"):
        parse_map_yaml("origin: [1, 2\n")


def test_the_readmes_floor_plan_example_runs_as_written(tmp_path: Path) -> None:
    import re
    import shlex

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    block = re.search(r"### Floor plans\n\n```sh\n(.*?)```", readme, re.S)
    assert block is not None
    commands = block.group(1).replace("\\\n", " ").splitlines()
    assert len(commands) == 3
    for line in commands:
        words = shlex.split(line.split("#")[0])
        assert words[0] == "gridcourier"
        words = [str(root / w) if w.startswith("examples/") else w for w in words]
        done = subprocess.run([EXE, *words[1:]], cwd=tmp_path, capture_output=True, text=True, check=False)
        assert done.returncode == 0, (line, done.stderr)
    with Image.open(tmp_path / "delivery.png") as png:
        assert png.size == (600, 400)
    job = json.loads((tmp_path / "job.json").read_text())
    assert [s["name"] for s in job["stops"]] == ["north 3", "south 5", "north 6"]


def test_a_tiny_image_with_huge_cells_costs_nothing(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """The image was padded to whole cells before any bound was checked: a 67-byte PNG with a large
    --cell asked numpy for terabytes (a traceback, exit 1)."""
    from gridcourier.launch.main import main

    png = tmp_path / "tiny.png"
    Image.new("L", (1, 1), 255).save(png)
    status = main(["course", "import", str(png), "--resolution", "0.0001", "--cell", "100",
                   "--out", str(tmp_path / "c.json")])
    err = capsys.readouterr().err
    assert status == 2 and err.count("\n") == 1 and "free" in err
    # and the grid anchored at the lower-left corner blocks cells past the image, as before
    unsafe = np.zeros((3, 5), dtype=bool)
    assert reduce_to_cells(unsafe, 1.0, 2.0).tolist() == [[True, True, True], [False, False, True]]


def test_hostile_places_and_fifos_are_one_line_errors(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """TOML places bypassed the bounded loader (deep nesting, huge integers: tracebacks), and a FIFO
    named as the image, the places or the course hung the command for ever."""
    import os

    from gridcourier.launch.main import main

    yaml = write_map(tmp_path, building(0.8))
    deep = tmp_path / "deep.toml"
    deep.write_text("a = " + "[" * 5000 + "]" * 5000 + "\n")
    huge = tmp_path / "huge.toml"
    huge.write_text(f"[kitchen]\ncell = [{'9' * 4000}, 1]\n")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    cases = [["course", "import", str(yaml), "--cell", "0.1", "--places", str(deep)],
             ["course", "import", str(yaml), "--cell", "0.1", "--places", str(huge)],
             ["course", "import", str(yaml), "--cell", "0.1", "--places", str(fifo)],
             ["course", "import", str(fifo), "--cell", "0.1", "--resolution", "0.05"],
             ["course", "show", str(fifo)],
             ["publish", str(fifo), "--mqtt", "mqtt://127.0.0.1:1"]]
    for argv in cases:
        status = main([*argv, *(["--out", str(tmp_path / "c.json")] if argv[1] == "import" else [])])
        err = capsys.readouterr().err
        assert status == 2 and err.count("\n") == 1, (argv, err)
    assert not (tmp_path / "c.json").exists()


def test_places_the_robot_cannot_reach_are_named_at_import_and_train_names_them(tmp_path: Path) -> None:
    """course import accepted places no robot can reach without a word, and train's "no path"
    named only cells."""
    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "office.json"
    done = subprocess.run([EXE, "course", "import", str(root / "examples" / "office.yaml"), "--cell", "0.1",
                           "--robot-radius", "0.18", "--margin", "0.05", "--places",
                           str(root / "examples" / "office-places.toml"), "--source", "south 1", "--out",
                           str(out), "--json"], capture_output=True, text=True, check=False)
    assert done.returncode == 0
    summary = json.loads(done.stdout)
    assert summary["unreachable"] and set(summary["unreachable"]) <= set(summary["places"])
    assert done.stderr.count("\n") == 1 and repr(summary["unreachable"][0]) in done.stderr
    shut = summary["unreachable"][0]
    train = subprocess.run([EXE, "train", str(out), "--algo", "q", "--from", "south 1", "--to", shut],
                           capture_output=True,
                           text=True, check=False)
    assert train.returncode == 2 and f"({shut})" in train.stderr and "(south 1)" in train.stderr
