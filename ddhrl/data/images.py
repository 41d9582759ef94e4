"""Raster sources: Google ``numpy_bitmap`` ``.npy`` files and PNG/JPG images.

Both become ``(N, size, size)`` float32 ink in [0, 1] (ink = 1) by bilinear resampling (PIL,
antialiased when shrinking). ``numpy_bitmap`` rows are 28x28 greyscale with ink = high values;
their label is the file name (Google names each file after its category). Images are read as
greyscale (transparent pixels count as white paper; 16- and 32-bit grey levels are scaled to
[0, 1] by their own range, not clipped to 8 bits); the paper colour is the median of the border
pixels, and on light paper (the usual dark ink on white) the grey levels are inverted so
ink = 1. Non-square images are resized so their longer side is ``size`` (aspect kept), then
padded with paper to a square: padding first would make a long thin image a huge square.

Only Pillow's PNG and JPEG decoders are used, whatever the file holds, and an image of more
than ``MAX_PIXELS`` (or one Pillow calls a decompression bomb) is refused before decoding.
``read_image`` reads a path or an open binary file (an upload held in memory), under a pixel
cap of the caller's if it wants a lower one.
"""

from __future__ import annotations

import struct
import warnings
from pathlib import Path
from typing import BinaryIO

import numpy as np
from PIL import Image, UnidentifiedImageError

from ddhrl.data import npyfile
from ddhrl.data.base import DataError, first_line

BITMAP_SIDE = 28
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BLANK_INK = 0.1
"""A raster drawing whose every pixel is below this ink is empty."""
IMAGE_FORMATS = ("PNG", "JPEG")
"""Pillow decoders tried, whatever the suffix: no others' bugs (or Ghostscript) are reachable."""
MAX_PIXELS = 2**26
"""Largest image decoded (an 8192 x 8192 scan); a few bytes of PNG can claim far more."""
WHITE_LEVELS = {"I;16": 65535, "I;16L": 65535, "I;16B": 65535, "I;16N": 65535, "I": 65535,
                "F": 255}
"""White of the modes Pillow cannot convert without clipping to 8 bits ("I" is how Pillow
holds 16-bit samples; "F" follows Pillow's own 0..255 convention)."""


def resize(ink: np.ndarray, size: int) -> np.ndarray:
    """Square float image -> ``(size, size)`` float32 in [0, 1], bilinear."""
    image = Image.fromarray(np.asarray(ink, np.float32))
    resized = np.asarray(image.resize((size, size), Image.Resampling.BILINEAR), np.float32)
    return np.clip(resized, 0.0, 1.0)


def read_bitmap_npy(path: Path, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Google numpy_bitmap ``(N, 784)`` uint8 -> (images ``(N, size, size)``, file-stem labels)."""
    array = npyfile.read_npy(path)  # never unpickles; checks the header against the file size
    if array.ndim != 2 or array.shape[1] != BITMAP_SIDE**2 or array.dtype != np.uint8:
        raise DataError(
            f"{path}: numpy_bitmap must be uint8 of shape (N, {BITMAP_SIDE**2}), "
            f"got {array.dtype} {array.shape}"
        )
    grids = array.reshape(-1, BITMAP_SIDE, BITMAP_SIDE).astype(np.float32) / 255.0
    images = np.stack([resize(g, size) for g in grids]) if len(grids) else np.zeros((0, size, size))
    return images.astype(np.float32), np.full(len(images), path.stem)


def ink_from_grey(grey: np.ndarray) -> np.ndarray:
    """Grey levels in [0, 1] -> ink in [0, 1], inverted when the paper is light."""
    border = np.concatenate([grey[0], grey[-1], grey[:, 0], grey[:, -1]])
    return 1.0 - grey if np.median(border) >= 0.5 else grey


def fit_square(ink: np.ndarray, size: int) -> np.ndarray:
    """``(h, w)`` ink -> ``(size, size)``: longer side resized to ``size``, aspect kept, centred
    on blank paper. Resizing first keeps memory to the image's own pixels."""
    h, w = ink.shape
    side = max(h, w)
    new_h, new_w = max(1, round(h * size / side)), max(1, round(w * size / side))
    image = Image.fromarray(np.asarray(ink, np.float32))
    small = np.asarray(image.resize((new_w, new_h), Image.Resampling.BILINEAR), np.float32)
    top, left = (size - new_h) // 2, (size - new_w) // 2
    out = np.zeros((size, size), np.float32)
    out[top : top + new_h, left : left + new_w] = np.clip(small, 0.0, 1.0)
    return out


def grey_levels(image: Image.Image) -> np.ndarray:
    """An opened image -> ``(h, w)`` float32 grey in [0, 1], transparent pixels white."""
    white = WHITE_LEVELS.get(image.mode)
    if white is None and not image.has_transparency_data:  # 8-bit modes and palettes
        return np.asarray(image.convert("L"), np.float32) / 255.0
    if white is None:  # alpha channel, palette alpha or a transparent colour: onto white
        rgba = image.convert("RGBA")
        paper = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
        return np.asarray(Image.alpha_composite(paper, rgba).convert("L"), np.float32) / 255.0
    levels = np.asarray(image)
    grey = np.nan_to_num(levels.astype(np.float32) / white, nan=1.0)
    transparent = image.info.get("transparency")
    if isinstance(transparent, int):  # PNG tRNS: the one grey level that is see-through
        grey[levels == transparent] = 1.0
    return np.clip(grey, 0.0, 1.0)


def _decoded_grey(source: Path | BinaryIO, name: str, max_pixels: int) -> np.ndarray:
    """The grey levels of ``source``, refusing images too large to decode safely."""
    with warnings.catch_warnings():
        # Pillow only warns between its two limits; both are refusals here.
        warnings.simplefilter("error", Image.DecompressionBombWarning)
        with Image.open(source, formats=IMAGE_FORMATS) as image:
            w, h = image.size
            if w * h > max_pixels:
                raise DataError(f"{name}: a {w} x {h} image has more than the {max_pixels:,} "
                                "pixels this loader decodes")
            return grey_levels(image)


def decode_grey(source: Path | BinaryIO, *, name: str | None = None,
                max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """A PNG/JPG (a path or an open binary file) -> its ``(h, w)`` float32 grey levels in
    [0, 1] (``grey_levels``), decoded safely (the module docstring) or ``DataError`` in one
    line; ``name`` is what its errors call it (default: the path)."""
    name = str(source) if name is None else name
    try:
        return _decoded_grey(source, name, min(max_pixels, MAX_PIXELS))
    except DataError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning) as e:
        raise DataError(f"{name}: refusing a decompression bomb: {first_line(e)}") from None
    except UnidentifiedImageError:  # its message names the file object, not the file
        raise DataError(f"{name}: unreadable image: not a PNG or JPEG image") from None
    # Damaged files fail in Pillow's decoders with any of these.
    except (OSError, ValueError, SyntaxError, EOFError, struct.error, IndexError,
            ZeroDivisionError) as e:
        raise DataError(f"{name}: unreadable image: {first_line(e)}") from None


def read_image(source: Path | BinaryIO, size: int, *, max_pixels: int = MAX_PIXELS,
               name: str | None = None) -> np.ndarray:
    """A PNG/JPG drawing (a path or an open binary file) -> ``(size, size)`` float32 ink;
    ``name`` is what its errors call it (default: the path). ``ddhrl.data.preprocess`` adds
    contrast, edges and a choice of inversion to the same steps."""
    grey = decode_grey(source, name=name, max_pixels=max_pixels)
    return fit_square(ink_from_grey(grey), size)


def is_blank(images: np.ndarray) -> np.ndarray:
    """``(N, H, W)`` -> ``(N,)`` bool: no pixel reaches ``BLANK_INK``."""
    return images.max(axis=(1, 2), initial=0.0) < BLANK_INK
