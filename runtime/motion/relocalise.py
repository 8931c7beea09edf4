"""Finding the robot again on its map from a rough guess: a spin's range readings against every
pose near the guess.

The robot turns once where it stands and keeps each range reading with how far it had turned
(its gyro and wheels measure that well, whatever it believes of where it is). A pose ``(x, y, h)``
of the robot at the spin's start explains the scan when every beam, cast from there, ends on a
wall of the map: its score is the mean square of each beam end's distance to the nearest wall
(the likelihood field, :mod:`runtime.motion.wallmap`), each capped so a person in a beam costs
no more than a miss. The search::

    coarse   every cell centre within the guess's radius where the body fits, every 10 degrees
             (or the given heading's quarter), on a third of the beams, their centre rays only
    refine   the best dozen, by a pattern search down to a tenth of a cell and half a degree, on
             a hundred beams with their cones (the nearest of the centre and both edges, as the
             localiser places them); then the best four again on every beam
    decide   the best must fit (an RMS miss under ``fit_cells``) and be clearly better than the
             best pose that is not near it (the same corridor's other end, the mirror room):
             else the answer is that the scan cannot tell where the robot is

Pure computation, no numpy: a Pi runs it on a thread while its control loop keeps going.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from gridcourier.runtime.motion.wallmap import WallField, cone_rays

#: One reading of the scan: how far the robot had turned since the start (radians, the
#: estimate's sense), the sensor's index, the distance (cells).
Beam = tuple[float, int, float]


@dataclass(frozen=True)
class Found:
    """Where the robot was at the spin's start, in the map's cells and radians."""

    x: float
    y: float
    h: float
    fit_cells: float
    """The beams' RMS distance from the map's walls there, cells."""
    runner_up: float | None
    """The same for the best pose not near it, cells (None: there was none)."""


@dataclass(frozen=True)
class NotFound:
    """Why the scan cannot place the robot (one line)."""

    reason: str


def search(walls: WallField, scan: Sequence[Beam], mounts: Sequence[tuple[float, float, float]], *,
           guess: tuple[float, float], radius_m: float, body_m: float, cell_m: float, cone: float = 0.0,
           heading: float | None = None, fit_m: float = 0.04, cap_m: float = 0.1, apart_m: float = 0.3,
           apart_rad: float = math.radians(20.0), coarse_m: float = 0.15) -> Found | NotFound:
    """The pose near ``guess`` (cells) that explains ``scan``; ``heading`` (radians) narrows the
    headings tried to its quarter. ``mounts``: each sensor's ``(ahead, left, yaw)``, cells; the
    rest in metres (``cell_m`` the cell's side): how far from the guess to look, the body's
    radius, the RMS miss that fits, a beam's miss at most, how far apart two answers are two
    places, the coarse grid's step."""
    usable = [b for b in scan if math.isfinite(b[2]) and 0 <= b[1] < len(mounts)]
    if len(usable) < 12:
        return NotFound(f"the scan has {len(usable)} readings of walls; it needs 12 (is there a wall "
                        "within the sensors' reach?)")
    per = 1.0 / cell_m
    radius_cells, body_cells, fit_cells = radius_m * per, body_m * per, fit_m * per
    cap2 = (cap_m * per) ** 2
    apart_cells = apart_m * per
    sparse = usable[::max(1, len(usable) // 40)]

    def score(x: float, y: float, h: float, beams: Sequence[Beam], offsets: Sequence[float]) -> float:
        total = 0.0
        for dh, n, d in beams:
            ahead, left, yaw = mounts[n]
            th = h + dh
            c, s = math.cos(th), math.sin(th)
            sx, sy = x + ahead * c + left * s, y + ahead * s - left * c
            best = cap2
            for off in offsets:
                aim = th - yaw + off
                v = walls.value(sx + d * math.cos(aim), sy + d * math.sin(aim))[0]
                best = min(best, v * v)
            total += best
        return total / len(beams)

    if heading is None:
        headings = [math.radians(a) for a in range(0, 360, 10)]
    else:
        headings = [heading + math.radians(a) for a in range(-40, 41, 10)]
    gx, gy = guess
    grid = max(coarse_m * per, 0.25)
    reach = math.ceil(radius_cells / grid)
    coarse: list[tuple[float, float, float, float]] = []
    for j in range(-reach, reach + 1):
        for i in range(-reach, reach + 1):
            if (i * grid) ** 2 + (j * grid) ** 2 > radius_cells * radius_cells:
                continue
            x, y = gx + i * grid, gy + j * grid
            if walls.value(x, y)[0] < body_cells:
                continue  # the body would be in a wall
            for h in headings:
                coarse.append((score(x, y, h, sparse, (0.0,)), x, y, h))
    if not coarse:
        return NotFound(f"no place within {radius_m:.2f} m of the guess has room for the robot")
    coarse.sort()
    offsets = cone_rays(cone)
    middle = usable[::max(1, len(usable) // 100)]
    rough = sorted(_refine(lambda a, b, c: score(a, b, c, middle, offsets), x, y, h)
                   for _, x, y, h in _distinct(coarse, 12, apart_cells / 2, apart_rad / 2))
    refined = sorted(_refine(lambda a, b, c: score(a, b, c, usable, offsets), x, y, h)
                     for _, x, y, h in _distinct(rough, 4, apart_cells / 2, apart_rad / 2))
    best = refined[0]
    others = [r for r in refined[1:] if math.hypot(r[1] - best[1], r[2] - best[2]) > apart_cells
              or abs(_wrap(r[3] - best[3])) > apart_rad]
    fit = math.sqrt(best[0])
    runner = math.sqrt(others[0][0]) if others else None
    if fit > fit_cells:
        return NotFound(f"nothing within {radius_m:.2f} m of the guess fits the scan (the best misses "
                        f"the map's walls by {fit * cell_m:.3f} m RMS): is the guess right?")
    if runner is not None and runner < 1.5 * fit + 0.005 * per:
        apart = math.hypot(others[0][1] - best[1], others[0][2] - best[2]) * cell_m
        return NotFound(f"the scan fits two places about as well ({fit * cell_m:.3f} and "
                        f"{runner * cell_m:.3f} m RMS, {apart:.2f} m apart): give a closer guess or a "
                        "heading")
    return Found(best[1], best[2], _wrap(best[3]), fit, runner)


def _distinct(ranked: Sequence[tuple[float, float, float, float]], count: int, apart: float,
              apart_rad: float) -> list[tuple[float, float, float, float]]:
    """The best ``count`` of ``ranked`` (best first), none near a better one."""
    kept: list[tuple[float, float, float, float]] = []
    for cand in ranked:
        if all(math.hypot(cand[1] - k[1], cand[2] - k[2]) > apart or abs(_wrap(cand[3] - k[3])) > apart_rad
               for k in kept):
            kept.append(cand)
            if len(kept) == count:
                break
    return kept


def _refine(f: Callable[[float, float, float], float], x: float, y: float,
            h: float) -> tuple[float, float, float, float]:
    """A pattern search from ``(x, y, h)``: each step's neighbours, halving the steps when none is
    better, down to a tenth of a cell and half a degree."""
    best = f(x, y, h)
    step, turn = 0.5, math.radians(5.0)
    while step >= 0.1 or turn >= math.radians(0.5):
        moved = False
        for dx, dy, dh in ((step, 0.0, 0.0), (-step, 0.0, 0.0), (0.0, step, 0.0), (0.0, -step, 0.0),
                           (0.0, 0.0, turn), (0.0, 0.0, -turn)):
            value = f(x + dx, y + dy, h + dh)
            if value < best:
                best, x, y, h, moved = value, x + dx, y + dy, h + dh, True
                break
        if not moved:
            step, turn = step / 2, turn / 2
    return best, x, y, h


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
