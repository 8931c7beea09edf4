"""Seeded office floor plans for benchmarks and the example map: a corridor, rooms on both sides
with doors of random widths (some too narrow for the robot), desks, and a region never mapped.

Shades as map_server reads them: 254 free, 0 occupied, 205 unknown.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

FREE, WALL, UNKNOWN = 254, 0, 205


def building(width_m: float, height_m: float, resolution_m: float, seed: int,
             ) -> tuple[np.ndarray, dict[str, tuple[float, float]]]:
    """The image (row 0 at the top) and each room's centre in metres from the lower-left corner."""
    rng = np.random.default_rng(seed)
    px = 1.0 / resolution_m
    w, h = round(width_m * px), round(height_m * px)
    img = np.full((h, w), FREE, dtype=np.uint8)
    wall = max(2, round(0.15 * px))

    def box(x0: float, y0: float, x1: float, y1: float, shade: int) -> None:
        """Fill the rectangle between metres (x0, y0) and (x1, y1), y up from the bottom."""
        c0, c1 = round(x0 * px), round(x1 * px)
        r0, r1 = h - round(y1 * px), h - round(y0 * px)
        img[max(r0, 0):max(r1, 0), max(c0, 0):max(c1, 0)] = shade

    t = wall / px
    box(0, 0, width_m, t, WALL)
    box(0, height_m - t, width_m, height_m, WALL)
    box(0, 0, t, height_m, WALL)
    box(width_m - t, 0, width_m, height_m, WALL)
    corridor = 2.0
    low = (height_m - corridor) / 2
    high = low + corridor
    rooms: dict[str, tuple[float, float]] = {}
    for side, (y0, y1) in (("north", (high, height_m)), ("south", (0.0, low))):
        box(0, y0 if side == "north" else y1 - t, width_m, (y0 + t) if side == "north" else y1, WALL)
        x = 0.0
        number = 1
        while x < width_m - 2:
            room = float(rng.uniform(3.0, 6.0))
            x1 = min(width_m, x + room)
            if x > 0:
                box(x, y0, x + t, y1, WALL)  # the wall between two rooms
            door = float(rng.choice([0.5, 0.8, 0.9, 1.0, 1.2]))
            centre = float(rng.uniform(x + 0.5 + door / 2, max(x + 0.6 + door / 2, x1 - 0.5 - door / 2)))
            wall_y = y0 if side == "north" else y1 - t
            box(centre - door / 2, wall_y, centre + door / 2, wall_y + t, FREE)
            desks = int(rng.integers(0, 3))
            for _ in range(desks if x1 - x >= 2.4 else 0):  # desks (where a room has room for one)
                dx, dy = float(rng.uniform(x + 0.8, x1 - 1.6)), float(rng.uniform(y0 + 0.8, y1 - 1.4))
                box(dx, dy, dx + 1.2, dy + 0.6, WALL)
            rooms[f"{side} {number}"] = ((x + x1) / 2, y0 + 0.5 if side == "north" else y1 - 0.5)
            x, number = x1, number + 1
    # a corner the mapping run never reached
    ux = float(rng.uniform(0.2, 0.7)) * width_m
    box(ux, 0, min(width_m, ux + 4.0), 1.5, UNKNOWN)
    return img, rooms


def png_bytes(img: np.ndarray) -> bytes:
    """The image as a greyscale PNG."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(img, mode="L").save(out, format="PNG", optimize=True)
    return out.getvalue()


def write_ros_map(folder: Path, name: str, img: np.ndarray, resolution_m: float,
                  origin: tuple[float, float, float] = (0.0, 0.0, 0.0), image_format: str = "pgm") -> Path:
    """``<name>.yaml`` beside ``<name>.pgm`` (or ``.png``), as map_server's map_saver writes them."""
    folder.mkdir(parents=True, exist_ok=True)
    h, w = img.shape
    image = f"{name}.{image_format}"
    if image_format == "pgm":
        (folder / image).write_bytes(b"P5\n# CREATOR: gridcourier bench %.3f m/pix\n%d %d\n255\n"
                                     % (resolution_m, w, h) + img.tobytes())
    else:
        (folder / image).write_bytes(png_bytes(img))
    yaml = folder / f"{name}.yaml"
    yaml.write_text(f"image: {image}\nmode: trinary\nresolution: {resolution_m}\n"
                    f"origin: [{origin[0]}, {origin[1]}, {origin[2]}]\nnegate: 0\n"
                    "occupied_thresh: 0.65\nfree_thresh: 0.25\n")
    return yaml
