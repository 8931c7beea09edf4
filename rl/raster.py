"""PNG in and out, the one module that uses Pillow: floor plans read as shades, pictures written.

Pillow reads the header first; the size is checked (:func:`rl.mapfile.check_size`) before a single
pixel is decoded, and Pillow's own errors leave here as one :class:`MapError` line.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from gridcourier.errors import MapError

if TYPE_CHECKING:
    from PIL import Image as PILImage


def read_png(raw: bytes, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(shade, opaque)`` of a PNG: shades 0-1 (the mean of the colour channels, as map_server
    reads them) and where the alpha channel, if any, is fully opaque."""
    from PIL import Image, UnidentifiedImageError

    from gridcourier.rl.mapfile import check_size

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img: Image.Image = Image.open(io.BytesIO(raw), formats=["PNG"])
            check_size(img.width, img.height, name)
            img.load()
            if img.mode == "P":
                img = img.convert("RGBA")
            if img.mode in ("I;16", "I;16B", "I"):
                values = np.asarray(img, dtype=np.float32)
                top = 65535.0 if img.mode.startswith("I;16") or values.max() > 255 else 255.0
                return values / np.float32(top), np.ones(values.shape, dtype=bool)
            if img.mode not in ("L", "LA", "RGB", "RGBA"):
                img = img.convert("RGBA")
            return _shades(img)
    except MapError:
        raise
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError, Image.DecompressionBombError,
            Image.DecompressionBombWarning) as exc:
        raise MapError(f"{name} is not a readable PNG: {exc}") from exc




def _shades(img: PILImage.Image) -> tuple[np.ndarray, np.ndarray]:
    """Shades and opacity of an L, LA, RGB or RGBA image, a band of rows at a time."""
    from gridcourier.rl.mapfile import BAND_ROWS

    width, height = img.size
    channels = len(img.getbands())
    shade = np.empty((height, width), dtype=np.float32)
    opaque = np.ones((height, width), dtype=bool)
    colours = 1 if channels <= 2 else 3
    for top in range(0, height, BAND_ROWS):
        bottom = min(top + BAND_ROWS, height)
        pixels = np.asarray(img.crop((0, top, width, bottom)))
        if pixels.ndim == 2:
            pixels = pixels[..., None]
        total = pixels[..., :colours].sum(axis=2, dtype=np.uint16)
        shade[top:bottom] = total.astype(np.float32) / np.float32(255 * colours)
        if channels in (2, 4):
            opaque[top:bottom] = pixels[..., -1] == 255
    return shade, opaque


# -- pictures ----------------------------------------------------------------------------------
Colour = tuple[int, int, int]


class Canvas:
    """An RGB picture to draw a course on, in pixels; :meth:`png` gives its bytes."""

    def __init__(self, width: int, height: int, background: Colour = (255, 255, 255)) -> None:
        from PIL import Image, ImageDraw

        self._image = Image.new("RGB", (width, height), background)
        self._draw = ImageDraw.Draw(self._image)
        self.width, self.height = width, height

    def paste_shades(self, shade: np.ndarray, left: int, top: int) -> None:
        """Lay a greyscale image (shades 0-1) with its top-left corner at ``(left, top)``."""
        from PIL import Image

        grey = Image.fromarray(np.clip(shade * 255 + 0.5, 0, 255).astype(np.uint8), mode="L")
        self._image.paste(grey.convert("RGB"), (left, top))

    def fill_mask(self, mask: np.ndarray, colour: Colour, opacity: float, left: int = 0,
                  top: int = 0) -> None:
        """Tint the pixels where ``mask`` (same shape as a region at ``(left, top)``) is True."""
        from PIL import Image

        region = Image.new("RGB", (mask.shape[1], mask.shape[0]), colour)
        alpha = Image.fromarray((mask * int(255 * opacity)).astype(np.uint8), mode="L")
        self._image.paste(region, (left, top), alpha)

    def line(self, points: Sequence[tuple[float, float]], colour: Colour, width: int = 1) -> None:
        """A polyline through ``points``."""
        if len(points) >= 2:
            self._draw.line(list(points), fill=colour, width=width, joint="curve")

    def disc(self, centre: tuple[float, float], radius: float, fill: Colour,
             outline: Colour | None = None) -> None:
        """A filled circle."""
        x, y = centre
        self._draw.ellipse((x - radius, y - radius, x + radius, y + radius), fill=fill, outline=outline)

    def text(self, at: tuple[float, float], text: str, colour: Colour, size: int = 12) -> None:
        """A label with its top-left corner at ``at`` (Pillow's built-in font: no font files)."""
        from PIL import ImageFont

        font = ImageFont.load_default(size=size)
        x, y = at
        for dx, dy in ((-1, 0), (1, 0), (0, -1), (0, 1)):  # a white halo keeps it readable on walls
            self._draw.text((x + dx, y + dy), text, fill=(255, 255, 255), font=font)
        self._draw.text((x, y), text, fill=colour, font=font)

    def label(self, point: tuple[float, float], gap: float, text: str, colour: Colour,
              size: int = 12) -> None:
        """``text`` beside ``point``: to its right, or to its left where it would run off the picture."""
        from PIL import ImageFont

        width = ImageFont.load_default(size=size).getlength(text)
        x, y = point
        left = x + gap if x + gap + width <= self.width else x - gap - width
        top = min(max(0.0, y - size / 2), self.height - size - 2)
        self.text((max(0.0, left), top), text, colour, size)

    def png(self) -> bytes:
        """The picture as PNG bytes."""
        out = io.BytesIO()
        self._image.save(out, format="PNG", optimize=False)
        return out.getvalue()
