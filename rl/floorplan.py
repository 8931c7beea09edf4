"""A floor plan becomes a course: inflate the obstacles by the robot, then reduce pixels to cells.

::

    map pixels:  free / occupied / unknown        (rl.mapfile.occupancy; unknown counts as occupied)
        |  inflate by robot radius + margin      (a disc, as Nav2's inflation layer: a pixel is
        v                                          blocked when the robot centred on it would touch)
    safe pixels: where the robot's centre may be
        |  cells of --cell metres, anchored at the map's origin (its lower-left corner)
        v
    course:      a cell is free only if every pixel it touches is safe, so the robot fits
                 anywhere in it; cells past the image's edge are unknown, so blocked

Two operations run over the whole map, each O(pixels x radius) in numpy: the inflation (a disc
is a stack of horizontal runs, each a sliding-window sum) and the reduction (an integral image).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gridcourier.errors import CourseError, MapError
from gridcourier.grid import MAX_SIDE, Cell, Course
from gridcourier.places import MapFrame, read_places, resolve_where
from gridcourier.rl.mapfile import BAND_ROWS, MapInfo, occupancy, read_image, read_map_yaml
from gridcourier.untrusted import load_json, load_toml, read_bounded

#: Largest places file read, in bytes.
MAX_PLACES_BYTES = 1_000_000


@dataclass(frozen=True, kw_only=True)
class ImportReport:
    """What an import did, for ``--json`` and the log."""

    course: Course
    pixels: tuple[int, int]
    """The image's ``(width, height)``."""
    inflation_px: int
    """The inflation radius, in pixels."""
    seconds: float
    unreachable: tuple[str, ...] = ()
    """Places the robot cannot reach from the source."""

    def summary(self) -> dict[str, Any]:
        """One JSON object."""
        c = self.course
        return {"rows": c.rows, "cols": c.cols, "free": c.rows * c.cols - len(c.obstacles),
                "blocked": len(c.obstacles), "cell_m": c.frame.cell_m if c.frame else None,
                "pixels": list(self.pixels), "inflation_px": self.inflation_px,
                "source": list(c.source), "destination": list(c.destination),
                "places": {n: list(cell) for n, cell in c.places}, "unreachable": list(self.unreachable),
                "seconds": round(self.seconds, 3)}




def inflate(blocked: np.ndarray, radius_px: float) -> np.ndarray:
    """``blocked`` grown by a disc of ``radius_px`` pixels (pixel centres within the radius)."""
    reach = math.floor(radius_px + 1e-9)
    if reach <= 0:
        return blocked.copy()
    height, width = blocked.shape
    out = np.zeros_like(blocked)
    halves = [math.floor(math.sqrt(max(radius_px * radius_px - dy * dy, 0.0)) + 1e-9)
              for dy in range(-reach, reach + 1)]
    for top in range(0, height, BAND_ROWS):
        bottom = min(top + BAND_ROWS, height)
        # the band's source rows: reach more on each side, clipped to the image
        src_top, src_bottom = max(top - reach, 0), min(bottom + reach, height)
        # prefix sums along each row, padded so that a window can run past either edge
        padded = np.zeros((src_bottom - src_top, width + 2 * reach + 1), dtype=np.int32)
        padded[:, reach + 1:reach + 1 + width] = blocked[src_top:src_bottom]
        prefix = np.cumsum(padded, axis=1, dtype=np.int32)
        band = out[top:bottom]
        for dy, half in zip(range(-reach, reach + 1), halves, strict=True):
            # output row y takes source row y - dy; keep the rows where that is on the image
            first, last = max(top, dy), min(bottom, height + dy)
            if first >= last:
                continue
            # run of half-width `half` around each pixel: prefix[x + half + 1] - prefix[x - half]
            lo = reach - half
            src = prefix[first - dy - src_top:last - dy - src_top]
            band[first - top:last - top] |= (src[:, lo + 2 * half + 1:lo + 2 * half + 1 + width]
                                             - src[:, lo:lo + width]) > 0
    return out


def _edges(count: int, per_cell: float, pixels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First and one-past-last pixel each cell touches within ``pixels`` (a pixel on a boundary
    counts for both), and whether the cell reaches past them."""
    index = np.arange(count, dtype=np.float64)
    start = np.floor(index * per_cell + 1e-9)
    end = np.ceil((index + 1) * per_cell - 1e-9)
    past = end > pixels
    return (np.clip(start, 0, pixels).astype(np.int64), np.clip(end, 0, pixels).astype(np.int64), past)


def reduce_to_cells(unsafe: np.ndarray, resolution_m: float, cell_m: float) -> np.ndarray:
    """Blocked cells (row 0 at the top) of a grid anchored at the image's lower-left corner.

    A cell that reaches past the image's top or right edge covers unknown ground: it is blocked.
    Nothing is allocated beyond the image itself, so a tiny image with huge cells costs nothing.
    """
    height, width = unsafe.shape
    per_cell = cell_m / resolution_m
    cols = math.ceil(width / per_cell - 1e-9)
    rows = math.ceil(height / per_cell - 1e-9)
    if rows > MAX_SIDE or cols > MAX_SIDE:
        raise MapError(f"at {cell_m:g} m cells the map is {rows}x{cols} cells; the most is {MAX_SIDE} a side "
                       "(use larger cells)")
    # a band of pixel rows a cell row at a time, counted from the bottom row
    flipped = unsafe[::-1, :]
    y0, y1, past_y = _edges(rows, per_cell, height)
    x0, x1, past_x = _edges(cols, per_cell, width)
    blocked = np.zeros((rows, cols), dtype=bool)
    for row in range(rows):
        hit = np.zeros(width + 1, dtype=np.int32)
        if y1[row] > y0[row]:
            hit[1:] = np.cumsum(flipped[y0[row]:y1[row]].any(axis=0), dtype=np.int32)
        blocked[row] = (hit[x1] - hit[x0]) > 0
    return (blocked | past_y[:, None] | past_x[None, :])[::-1, :]


def _region_from(open_: bytearray, width: int, start: int) -> list[int]:
    """The cells reachable from ``start``, nearest first (flat indices of a grid padded with a blocked
    border, so no move needs a bounds check); they are marked closed in ``open_``."""
    open_[start] = 0
    order, head = [start], 0
    while head < len(order):
        i = order[head]
        head += 1
        for j in (i - width, i + width, i - 1, i + 1):
            if open_[j]:
                open_[j] = 0
                order.append(j)
    return order


def _padded(free: np.ndarray) -> tuple[bytearray, int]:
    rows, cols = free.shape
    pad = np.zeros((rows + 2, cols + 2), dtype=np.uint8)
    pad[1:-1, 1:-1] = free
    return bytearray(pad.tobytes()), cols + 2


def unreachable_places(blocked: np.ndarray, course: Course) -> list[str]:
    """The places the robot cannot drive to from the course's source (a door narrower than the
    robot and its margin, a closed room): a delivery to one would only fail later."""
    open_, width = _padded(~blocked)
    region = set(_region_from(open_, width, (course.source[0] + 1) * width + course.source[1] + 1))
    return [name for name, (r, c) in course.places if (r + 1) * width + c + 1 not in region]


def default_ends(blocked: np.ndarray, frame: MapFrame, source: Cell | None = None) -> tuple[Cell, Cell]:
    """A source and destination for a map: unless ``source`` is given, the free cell nearest the map
    frame's ``(0, 0)`` (where a mapping run usually began) in the largest free region; and the cell of
    its region farthest (in moves) from it."""
    rows = blocked.shape[0]
    free = ~blocked
    total = int(free.sum())
    if total < 2:
        raise MapError("the map has fewer than two free cells the robot fits in (check --cell, "
                       "--robot-radius and --margin, or the map's thresholds)")
    open_, width = _padded(free)

    def flat(cell: Cell) -> int:
        return (cell[0] + 1) * width + cell[1] + 1

    if source is not None:
        region = _region_from(open_, width, flat(source))
    else:
        target = frame.cell_at(0.0, 0.0, rows)
        cells = np.argwhere(free)
        order = np.argsort(np.abs(cells[:, 0] - target[0]) + np.abs(cells[:, 1] - target[1]), kind="stable")
        region, left = [], total
        for index in order:  # nearest first; a closet by the origin loses to the building around it
            start = flat((int(cells[index][0]), int(cells[index][1])))
            if not open_[start]:
                continue
            found = _region_from(open_, width, start)
            left -= len(found)
            if len(found) > len(region):
                region = found
            if len(region) >= left:
                break
    def cell(i: int) -> Cell:
        r, c = divmod(i, width)
        return (r - 1, c - 1)

    if len(region) < 2:
        raise MapError(f"the source {list(cell(region[0]))} is shut in: no other free cell can be reached")
    return cell(region[0]), cell(region[-1])


def read_places_file(path: str | os.PathLike[str]) -> Any:
    """A places file's document: JSON, or TOML (``.toml``) with one table per place."""
    p = Path(path)
    raw = read_bounded(p, "places", MAX_PLACES_BYTES, MapError)
    if p.suffix == ".toml":
        return load_toml(raw, f"places file {p.name}", error=MapError)
    return load_json(raw, f"places file {p.name}", max_bytes=MAX_PLACES_BYTES, max_depth=3, error=MapError)


def import_map(map_path: str | os.PathLike[str], *, cell_m: float, robot_radius_m: float = 0.0,
               margin_m: float = 0.0, clearance_m: float = 0.0, resolution_m: float | None = None,
               origin: tuple[float, float, float] = (0.0, 0.0, 0.0), places: Any = None,
               source: str | None = None, destination: str | None = None, name: str | None = None,
               course_dir: str | os.PathLike[str] | None = None) -> ImportReport:
    """Read a map (a ROS map YAML, or a bare PGM/PNG with ``resolution_m``) and make its course.

    ``clearance_m``: how far routes keep from obstacles where there is room (:mod:`rl.clearance`).
    ``places``: a places document (:func:`gridcourier.places.read_places`); ``source`` and
    ``destination``: a place name or ``ROW,COL`` (else :func:`default_ends`); ``course_dir``: where
    the course will be written, so the image is recorded relative to it.
    """
    begun = time.perf_counter()
    for label, value, most in (("--cell", cell_m, 100), ("--robot-radius", robot_radius_m, 100),
                               ("--margin", margin_m, 100), ("--clearance", clearance_m, 10)):
        if not math.isfinite(value) or value < 0 or (label == "--cell" and value <= 0) or value > most:
            raise MapError(f"{label} must be a number of metres (above 0 for --cell, at most {most}), "
                           f"got {value}")
    path = Path(map_path)
    if path.suffix.lower() in (".yaml", ".yml"):
        info = read_map_yaml(path)
    else:
        if resolution_m is None:
            raise MapError(f"{path.name} is an image without a map YAML: give its --resolution "
                           "(metres per pixel)")
        info = MapInfo(image=path, resolution_m=resolution_m, origin=origin)
    free, _ = occupancy(read_image(info.image), info)  # the shades (4 bytes a pixel) go here
    radius_px = (robot_radius_m + margin_m) / info.resolution_m
    if radius_px > 500:
        raise MapError(f"robot radius plus margin is {radius_px:.0f} pixels at {info.resolution_m:g} m; "
                       "the most is 500")
    np.logical_not(free, out=free)  # unknown is an obstacle: everything not free is inflated
    unsafe = inflate(free, radius_px)
    edge = math.floor(radius_px + 1e-9)
    if edge > 0:  # past the image's edge is unknown too: the robot keeps its radius from it
        unsafe[:edge] = unsafe[-edge:] = True
        unsafe[:, :edge] = unsafe[:, -edge:] = True
    pixels = (free.shape[1], free.shape[0])
    del free
    blocked = reduce_to_cells(unsafe, info.resolution_m, cell_m)
    image_ref = str(info.image.resolve())
    if course_dir is not None:
        image_ref = os.path.relpath(info.image.resolve(), Path(course_dir).resolve())
    frame = MapFrame(cell_m=cell_m, origin=info.origin, image=image_ref, resolution_m=info.resolution_m,
                     clearance_m=clearance_m or None)
    rows, cols = blocked.shape
    obstacles = frozenset((int(r), int(c)) for r, c in np.argwhere(blocked))
    # a provisional course (ends anywhere free) to resolve places and the ends against
    free_cells = np.argwhere(~blocked)
    if len(free_cells) == 0:
        raise MapError("no cell of the map is free for the robot (check --cell, --robot-radius and --margin)")
    anywhere = (int(free_cells[0][0]), int(free_cells[0][1]))
    course = Course(rows=rows, cols=cols, source=anywhere, destination=anywhere, obstacles=obstacles,
                    name=name or path.stem, frame=frame)
    if places is not None:
        course = course.with_changes(places=read_places(places, course, frame))
    try:
        src = resolve_where(course, source, "source") if source is not None else None
        dst = resolve_where(course, destination, "destination") if destination is not None else None
    except CourseError as exc:
        raise MapError(str(exc)) from exc
    if src is None or dst is None:
        default_src, far = default_ends(blocked, frame, src)
        src, dst = src or default_src, dst or far
    course = course.with_changes(source=src, destination=dst)
    return ImportReport(course=course, pixels=pixels,
                        inflation_px=math.floor(radius_px + 1e-9), seconds=time.perf_counter() - begun,
                        unreachable=tuple(unreachable_places(blocked, course)))
