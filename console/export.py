"""Export the course with its planned path and the robot's driven trail as an SVG picture.

The paper's two figures (the course with its path, and the run) in one image: obstacles dark,
source green, destination red, the plan a yellow polyline, the driven trail a dashed blue one.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from xml.sax.saxutils import escape

from gridcourier.fileio import atomic_write_text
from gridcourier.grid import Cell, Course

CELL_PX = 24


def _centre(cell: Cell) -> tuple[float, float]:
    return cell[1] * CELL_PX + CELL_PX / 2, cell[0] * CELL_PX + CELL_PX / 2


def _polyline(cells: Sequence[Cell], colour: str, width: float, dash: str = "") -> str:
    points = " ".join(f"{x:g},{y:g}" for x, y in map(_centre, cells))
    dashing = f' stroke-dasharray="{dash}"' if dash else ""
    return (f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="{width}" '
            f'stroke-linecap="round" stroke-linejoin="round"{dashing}/>')


def course_svg(course: Course, path: Sequence[Cell] = (), trail: Sequence[Cell] = ()) -> str:
    """The picture as SVG text."""
    w, h = course.cols * CELL_PX, course.rows * CELL_PX
    title = escape(course.name or f"{course.rows}x{course.cols} course")
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h + 20}" '
             f'viewBox="0 0 {w} {h + 20}">',
             f"<title>{title}</title>",
             f'<rect width="{w}" height="{h}" fill="#fafafa" stroke="#999"/>']
    for r in range(1, course.rows):
        parts.append(f'<line x1="0" y1="{r * CELL_PX}" x2="{w}" y2="{r * CELL_PX}" stroke="#e0e0e0"/>')
    for c in range(1, course.cols):
        parts.append(f'<line x1="{c * CELL_PX}" y1="0" x2="{c * CELL_PX}" y2="{h}" stroke="#e0e0e0"/>')
    for r, c in sorted(course.obstacles):
        parts.append(f'<rect class="obstacle" x="{c * CELL_PX}" y="{r * CELL_PX}" width="{CELL_PX}" '
                     f'height="{CELL_PX}" fill="#333"/>')
    for cell, colour, label in ((course.source, "#2e7d32", "S"), (course.destination, "#c62828", "D")):
        x, y = _centre(cell)
        parts.append(f'<rect x="{cell[1] * CELL_PX + 2}" y="{cell[0] * CELL_PX + 2}" width="{CELL_PX - 4}" '
                     f'height="{CELL_PX - 4}" rx="4" fill="{colour}"/>')
        parts.append(f'<text x="{x:g}" y="{y + 5:g}" font-family="sans-serif" font-size="14" '
                     f'text-anchor="middle" fill="#fff">{label}</text>')
    if len(path) > 1:
        parts.append(_polyline(path, "#f9a825", CELL_PX / 4))
    if len(trail) > 1:
        parts.append(_polyline(trail, "#1565c0", CELL_PX / 8, dash="4 3"))
    legend = f"{title}: plan {max(0, len(path) - 1)} moves"
    if trail:
        legend += f", driven {max(0, len(trail) - 1)} cells"
    parts.append(f'<text x="4" y="{h + 15}" font-family="sans-serif" font-size="12">{legend}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def export_svg(path: str | os.PathLike[str], course: Course, plan: Sequence[Cell] = (),
               trail: Sequence[Cell] = ()) -> None:
    """Write the picture to ``path`` atomically."""
    atomic_write_text(path, course_svg(course, plan, trail))
