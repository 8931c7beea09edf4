"""Reading floor-plan files: ROS map_server's YAML, PGM images (P2 and P5) and, through
:mod:`rl.raster`, PNG. Every file is hostile until read here: sizes are bounded before anything is
decoded, and each problem is one :class:`MapError` line naming the file and what is wrong.

The YAML is map_server's flat ``key: value`` file, read by a strict reader of that subset (no
anchors, no nesting, so nothing in it can expand)::

    image: office.pgm            # beside the YAML (or an absolute path)
    resolution: 0.05             # metres per pixel
    origin: [-10.0, -5.0, 0.0]   # x, y, yaw of the lower-left pixel
    negate: 0
    occupied_thresh: 0.65
    free_thresh: 0.196
    mode: trinary                # or scale, raw
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from gridcourier.errors import MapError
from gridcourier.untrusted import read_bounded

#: Largest map YAML read, in bytes.
MAX_YAML_BYTES = 64_000

#: Largest image file read, in bytes.
MAX_IMAGE_BYTES = 200_000_000

#: Most pixels an image may have (a 250 m square at 5 cm is 25 million).
MAX_PIXELS = 25_000_000

BAND_ROWS = 256
"""Rows of pixels a floor plan is worked on at a time (reading, occupancy, inflation, cells): the
whole-image copies, float channels and prefix sums of a 25-megapixel plan are hundreds of
megabytes, a band's a few."""

MODES = ("trinary", "scale", "raw")


@dataclass(frozen=True, kw_only=True)
class MapInfo:
    """What the YAML (or the command line, for a bare image) says about a map."""

    image: Path
    """The image file."""
    resolution_m: float
    """Metres per pixel."""
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """``(x, y, yaw)`` of the image's lower-left corner in the map's frame."""
    negate: bool = False
    """Whether white means occupied."""
    occupied_thresh: float = 0.65
    """Occupancy above which a pixel is occupied."""
    free_thresh: float = 0.196
    """Occupancy below which a pixel is free."""
    mode: str = "trinary"
    """How shades become occupancy: ``trinary``, ``scale`` or ``raw``."""

    def __post_init__(self) -> None:
        where = self.image.name
        if not (math.isfinite(self.resolution_m) and 1e-4 <= self.resolution_m <= 100):
            raise MapError(f"{where}: resolution must be between 0.0001 and 100 metres, "
                           f"got {self.resolution_m}")
        if not (0 <= self.free_thresh < self.occupied_thresh <= 1):
            raise MapError(f"thresholds must satisfy 0 <= free_thresh < occupied_thresh <= 1, got "
                           f"free_thresh {self.free_thresh} and occupied_thresh {self.occupied_thresh}")
        if self.mode not in MODES:
            raise MapError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r:.40}")
        if not all(math.isfinite(v) and abs(v) <= 1e6 for v in self.origin):
            raise MapError(f"origin must be three finite numbers, got {list(self.origin)}")


# -- the YAML subset ---------------------------------------------------------------------------
_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:(?:\s+(.*))?$")


def _scalar(text: str) -> Any:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    low = text.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        return text
    return value if math.isfinite(value) else text


def _strip_comment(line: str) -> str:
    quote = None
    for i, ch in enumerate(line):
        if quote:
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return line[:i]
    return line


def parse_map_yaml(text: str, name: str = "map.yaml") -> dict[str, Any]:
    """The keys of a flat map YAML; MapError naming the line that is not ``key: value``."""
    out: dict[str, Any] = {}
    for number, raw in enumerate(text.splitlines(), 1):
        line = _strip_comment(raw).rstrip()
        if not line.strip() or line.strip() in ("---", "..."):
            continue
        match = _KEY.match(line)
        if match is None:
            raise MapError(f"{name} line {number} is not 'key: value' (a map YAML is flat): "
                           f"{line.strip()!r:.60}")
        key, value = match.group(1), (match.group(2) or "").strip()
        if key in out:
            raise MapError(f"{name} line {number}: {key!r} is given twice")
        if value.startswith("["):
            if not value.endswith("]"):
                raise MapError(f"{name} line {number}: {key} has an unclosed list")
            items = [v.strip() for v in value[1:-1].split(",")] if value[1:-1].strip() else []
            out[key] = [_scalar(v) for v in items]
        elif value.startswith(("{", "&", "*", "!", "|", ">")):
            raise MapError(f"{name} line {number}: {key} must be a plain value, got {value!r:.40}")
        else:
            out[key] = _scalar(value)
    return out


def _number(data: dict[str, Any], key: str, name: str, default: float | None = None) -> float:
    value = data.get(key, default)
    if value is None:
        raise MapError(f"{name} has no {key!r}")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f"{name}: {key} must be a number, got {value!r:.40}")
    return float(value)


def read_map_yaml(path: str | os.PathLike[str]) -> MapInfo:
    """Read a map_server YAML: its image (beside it, unless absolute) and how to read it."""
    p = Path(path)
    raw = read_bounded(p, "map YAML", MAX_YAML_BYTES, MapError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MapError(f"{p.name} is not UTF-8 text") from exc
    data = parse_map_yaml(text, p.name)
    if "image" not in data or "resolution" not in data:
        missing = "image" if "image" not in data else "resolution"
        raise MapError(f"{p.name} is not a ROS map YAML: it has no {missing!r}")
    image = data["image"]
    if not isinstance(image, str) or not image.strip():
        raise MapError(f"{p.name}: image must be a file name, got {image!r:.40}")
    origin = data.get("origin", [0.0, 0.0, 0.0])
    if (not isinstance(origin, list) or len(origin) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in origin)):
        raise MapError(f"{p.name}: origin must be [x, y, yaw], got {origin!r:.60}")
    negate = data.get("negate", 0)
    if negate not in (0, 1, True, False):
        raise MapError(f"{p.name}: negate must be 0 or 1, got {negate!r:.40}")
    mode = data.get("mode", "trinary")
    return MapInfo(image=(p.parent / image) if not Path(image).is_absolute() else Path(image),
                   resolution_m=_number(data, "resolution", p.name),
                   origin=(float(origin[0]), float(origin[1]), float(origin[2])), negate=bool(negate),
                   occupied_thresh=_number(data, "occupied_thresh", p.name, 0.65),
                   free_thresh=_number(data, "free_thresh", p.name, 0.196),
                   mode=mode if isinstance(mode, str) else repr(mode))


# -- images ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Image:
    """An image as shades 0 (black) to 1 (white), row 0 at the top, and where it is opaque."""

    shade: np.ndarray
    """float32, ``(height, width)``."""
    opaque: np.ndarray
    """bool, ``(height, width)``: False where an alpha channel makes the pixel see-through."""


def check_size(width: int, height: int, name: str) -> None:
    """MapError unless a ``width`` x ``height`` image is one this reader takes."""
    if width < 1 or height < 1:
        raise MapError(f"{name} is {width}x{height} pixels: empty")
    if width * height > MAX_PIXELS:
        raise MapError(f"{name} is {width}x{height} pixels; the most is {MAX_PIXELS:,} pixels")


def _pgm_header(raw: bytes, name: str) -> tuple[bytes, list[int], int]:
    """The magic, width, height and maxval of a PGM, and where its pixels begin."""
    magic = raw[:2]
    if magic not in (b"P2", b"P5"):
        raise MapError(f"{name} is not a greyscale PGM (P2 or P5): it starts {raw[:8]!r}")
    values: list[int] = []
    pos = 2
    while len(values) < 3:
        while pos < len(raw) and raw[pos:pos + 1].isspace():
            pos += 1
        if pos < len(raw) and raw[pos:pos + 1] == b"#":  # a comment runs to the end of its line
            end = raw.find(b"\n", pos)
            pos = len(raw) if end < 0 else end + 1
            continue
        start = pos
        while pos < len(raw) and raw[pos:pos + 1].isdigit():
            pos += 1
        if start == pos or pos - start > 9:
            what = ("width", "height", "maxval")[len(values)]
            raise MapError(f"{name}: PGM header has no readable {what}")
        values.append(int(raw[start:pos]))
    if pos >= len(raw) or not raw[pos:pos + 1].isspace():
        raise MapError(f"{name}: PGM header must end with one whitespace character")
    return magic, values, pos + 1


def read_pgm(raw: bytes, name: str) -> Image:
    """A PGM image, binary (P5) or ASCII (P2), 8 or 16 bits, with comments in its header."""
    magic, (width, height, maxval), start = _pgm_header(raw, name)
    check_size(width, height, name)
    if not 1 <= maxval <= 65535:
        raise MapError(f"{name}: PGM maxval must be 1-65535, got {maxval}")
    count = width * height
    if magic == b"P5":
        size = 2 if maxval > 255 else 1
        body = raw[start:start + count * size]
        if len(body) < count * size:
            raise MapError(f"{name} is truncated: {width}x{height} needs {count * size} bytes of pixels, "
                           f"it has {len(body)}")
        pixels = np.frombuffer(body, dtype=">u2" if size == 2 else np.uint8).astype(np.float32)
    else:
        tokens = re.sub(rb"#[^\n]*", b" ", raw[start:]).split()
        if len(tokens) < count:
            raise MapError(f"{name} is truncated: {width}x{height} needs {count} pixel values, it has "
                           f"{len(tokens)}")
        try:
            ints = np.array(tokens[:count], dtype=np.int64)
        except ValueError as exc:
            raise MapError(f"{name}: a pixel value of the P2 PGM is not a whole number") from exc
        if ints.min() < 0:
            raise MapError(f"{name}: a pixel value is negative")
        pixels = ints.astype(np.float32)
    if pixels.max() > maxval:
        raise MapError(f"{name}: a pixel value is above the maxval {maxval}")
    pixels /= np.float32(maxval)  # in place: a second float copy of a big plan is 100 MB
    shade = pixels.reshape(height, width)
    return Image(shade=shade, opaque=np.ones((height, width), dtype=bool))


def read_image(path: str | os.PathLike[str]) -> Image:
    """Read a PGM or PNG floor plan (told apart by content, not by name)."""
    p = Path(path)
    raw = read_bounded(p, "map image", MAX_IMAGE_BYTES, MapError)
    if raw[:2] in (b"P2", b"P5"):
        return read_pgm(raw, p.name)
    if raw[:8] == b"\x89PNG\r\n\x1a\n":
        from gridcourier.rl.raster import read_png

        shade, opaque = read_png(raw, p.name)
        return Image(shade=shade, opaque=opaque)
    raise MapError(f"{p.name} is neither a PGM (P2, P5) nor a PNG image")


def occupancy(image: Image, info: MapInfo) -> tuple[np.ndarray, np.ndarray]:
    """``(free, occupied)`` boolean arrays; what is neither is unknown.

    As map_server reads an image: occupancy is ``1 - shade`` (``shade`` when negated); in trinary
    and scale modes above ``occupied_thresh`` is occupied and below ``free_thresh`` free (scale: a
    see-through pixel is unknown; a shade between the thresholds is a probability, so not free).
    In raw mode the shade times 255 is the occupancy in percent (0 free, 100 occupied, above 100
    unknown), read against the same thresholds.
    """
    height, width = image.shade.shape
    free = np.empty((height, width), dtype=bool)
    occupied = np.empty((height, width), dtype=bool)
    for top in range(0, height, BAND_ROWS):  # a band at a time: no float copies of the whole image
        rows = slice(top, top + BAND_ROWS)
        free[rows], occupied[rows] = _occupancy_band(image.shade[rows], info)
        if info.mode == "scale":
            free[rows] &= image.opaque[rows]
            occupied[rows] &= image.opaque[rows]
    return free, occupied


def _occupancy_band(shade: np.ndarray, info: MapInfo) -> tuple[np.ndarray, np.ndarray]:
    if info.mode == "raw":
        percent = np.rint(shade * 255)
        known = percent <= 100
        occ = percent / 100
        return known & (occ < info.free_thresh), known & (occ > info.occupied_thresh)
    occ = shade if info.negate else 1 - shade
    return occ < info.free_thresh, occ > info.occupied_thresh
