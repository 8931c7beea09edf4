"""A course as a PNG: the floor plan under it at the map's own scale, the grid, the route, the stops
and the driven trail.

A course imported from a floor plan is drawn one image pixel per map pixel, the plan pasted with its
lower-left corner at the grid's (the map's origin), and the cells the robot may not enter tinted, so
the inflation shows. A course drawn by hand has no image: each cell is a square of a few pixels.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gridcourier.errors import MapError
from gridcourier.grid import Cell, Course
from gridcourier.rl.mapfile import read_image
from gridcourier.rl.raster import Canvas

ROUTE = (21, 101, 192)
TRAIL = (239, 108, 0)
STOP = (198, 40, 40)
SOURCE = (46, 125, 50)
BLOCKED = (183, 28, 28)
GRID = (200, 200, 200)


@dataclass(frozen=True)
class Picture:
    """A drawn course: PNG bytes and how it was scaled."""

    png: bytes
    width: int
    height: int
    px_per_cell: float
    floor_plan: bool
    """Whether the floor-plan image is under the grid."""


def _scale(course: Course, course_dir: Path | None) -> tuple[float, np.ndarray | None]:
    """Pixels per cell, and the floor-plan shades when the course has a readable image."""
    frame = course.frame
    if frame is not None and frame.image and frame.resolution_m:
        image_path = Path(frame.image)
        if not image_path.is_absolute() and course_dir is not None:
            image_path = course_dir / image_path
        try:
            image = read_image(image_path)
        except MapError:
            image = None
        if image is not None:
            return frame.cell_m / frame.resolution_m, image.shade
    return float(max(2, min(24, 2400 // max(course.rows, course.cols)))), None


def draw_course(course: Course, *, route: Sequence[Cell] = (), stops: Sequence[tuple[str, Cell]] = (),
                trail: Sequence[tuple[float, float]] = (), course_dir: str | os.PathLike[str] | None = None,
                labels: bool = True) -> Picture:
    """Draw ``course``; ``trail`` is ``(row, col)`` points in cell units from the grid's top-left corner
    (a cell's centre is at ``(r + 0.5, c + 0.5)``), as the robot's odometry reports them."""
    k, shade = _scale(course, Path(course_dir) if course_dir is not None else None)
    width, height = math.ceil(course.cols * k), math.ceil(course.rows * k)
    canvas = Canvas(width, height, (250, 250, 250))
    if shade is not None:
        canvas.paste_shades(shade, 0, height - shade.shape[0])
    # blocked cells: tinted over a floor plan (the plan shows the walls), solid without one
    blocked = np.zeros((course.rows, course.cols), dtype=bool)
    if course.obstacles:
        rows, cols = zip(*course.obstacles, strict=True)
        blocked[list(rows), list(cols)] = True
    mask = _cells_to_pixels(blocked, k, width, height)
    if shade is not None:
        canvas.fill_mask(mask, BLOCKED, 0.18)
    else:
        canvas.fill_mask(mask, (51, 51, 51), 1.0)
    # the grid, on the free cells only: every cell's edge when cells are big enough to see, else
    # every 5th, 10th... cell's
    every = next(n for n in (1, 5, 10, 50, 100, 500, 1000) if n * k >= 6)
    ys, xs = np.arange(height), np.arange(width)
    on_row = np.floor(ys / k + 1e-9) != np.floor((ys + 1) / k + 1e-9)
    on_col = np.floor(xs / k + 1e-9) != np.floor((xs + 1) / k + 1e-9)
    on_row &= (np.floor((ys + 1) / k + 1e-9) % every) == 0
    on_col &= (np.floor((xs + 1) / k + 1e-9) % every) == 0
    lines = (on_row[:, None] | on_col[None, :]) & ~mask
    canvas.fill_mask(lines, GRID, 0.6)

    def centre(cell: tuple[float, float]) -> tuple[float, float]:
        return ((cell[1] + 0.5) * k, (cell[0] + 0.5) * k)

    line = max(2, round(k / 4), round(min(width, height) / 400))
    if len(route) > 1:
        canvas.line([centre(c) for c in route], ROUTE, line)
    if len(trail) > 1:
        canvas.line([(c * k, r * k) for r, c in trail], TRAIL, max(1, line // 2 + 1))
    dot = max(3.0, k * 0.45, min(width, height) / 160)
    names = {cell: name for name, cell in course.places}
    stopped = {cell for _, cell in stops}
    if labels:  # the places first, so a stop's label is drawn over theirs
        for name, cell in course.places:
            if cell not in stopped:
                canvas.disc(centre(cell), max(2.0, dot / 2), (90, 90, 90))
                canvas.label(centre(cell), dot, name, (60, 60, 60), size=11)
    canvas.disc(centre(course.source), dot, SOURCE, (255, 255, 255))
    for number, (name, cell) in enumerate(stops, 1):
        canvas.disc(centre(cell), dot, STOP, (255, 255, 255))
        if labels:
            canvas.label(centre(cell), dot + 2, f"{number} {names.get(cell, name)}", STOP, size=13)
    if not stops:
        canvas.disc(centre(course.destination), dot, STOP, (255, 255, 255))
    return Picture(png=canvas.png(), width=width, height=height, px_per_cell=k, floor_plan=shade is not None)


def _cells_to_pixels(cells: np.ndarray, k: float, width: int, height: int) -> np.ndarray:
    """A per-cell boolean array stretched to the picture's pixels (``k`` pixels per cell)."""
    rows = np.minimum((np.arange(height) + 0.5) / k, cells.shape[0] - 1).astype(np.int64)
    cols = np.minimum((np.arange(width) + 0.5) / k, cells.shape[1] - 1).astype(np.int64)
    return cells[np.ix_(rows, cols)]
