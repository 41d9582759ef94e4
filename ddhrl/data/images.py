"""Raster sources: Google ``numpy_bitmap`` ``.npy`` files and PNG/JPG images.

Both become ``(N, size, size)`` float32 ink in [0, 1] (ink = 1) by bilinear resampling (PIL,
antialiased when shrinking). ``numpy_bitmap`` rows are 28x28 greyscale with ink = high values;
their label is the file name (Google names each file after its category). Images are read as
greyscale (transparent pixels count as white paper); the paper colour is the median of the
border pixels, and on light paper (the usual dark ink on white) the grey levels are inverted
so ink = 1. Non-square images are padded with paper to a square (aspect kept) before resizing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from ddhrl.data.base import DataError

BITMAP_SIDE = 28
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
BLANK_INK = 0.1
"""A raster drawing whose every pixel is below this ink is empty."""


def resize(ink: np.ndarray, size: int) -> np.ndarray:
    """Square float image -> ``(size, size)`` float32 in [0, 1], bilinear."""
    image = Image.fromarray(np.asarray(ink, np.float32))
    resized = np.asarray(image.resize((size, size), Image.Resampling.BILINEAR), np.float32)
    return np.clip(resized, 0.0, 1.0)


def read_bitmap_npy(path: Path, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Google numpy_bitmap ``(N, 784)`` uint8 -> (images ``(N, size, size)``, file-stem labels)."""
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise DataError(f"{path}: unreadable .npy: {e or 'empty file'}") from None
    if array.ndim != 2 or array.shape[1] != BITMAP_SIDE**2 or array.dtype != np.uint8:
        raise DataError(
            f"{path}: numpy_bitmap must be uint8 of shape (N, {BITMAP_SIDE**2}), "
            f"got {array.dtype} {array.shape}"
        )
    grids = array.reshape(-1, BITMAP_SIDE, BITMAP_SIDE).astype(np.float32) / 255.0
    images = np.stack([resize(g, size) for g in grids]) if len(grids) else np.zeros((0, size, size))
    return images.astype(np.float32), np.full(len(images), path.stem)


def _ink_from_grey(grey: np.ndarray) -> np.ndarray:
    """Grey levels in [0, 1] -> ink in [0, 1], inverted when the paper is light."""
    border = np.concatenate([grey[0], grey[-1], grey[:, 0], grey[:, -1]])
    return 1.0 - grey if np.median(border) >= 0.5 else grey


def _pad_square(ink: np.ndarray) -> np.ndarray:
    h, w = ink.shape
    side = max(h, w)
    top, left = (side - h) // 2, (side - w) // 2
    return np.pad(ink, ((top, side - h - top), (left, side - w - left)))


def read_image(path: Path, size: int) -> np.ndarray:
    """A PNG/JPG drawing -> ``(size, size)`` float32 ink."""
    try:
        with Image.open(path) as image:
            rgba = image.convert("RGBA")
    except (OSError, UnidentifiedImageError, ValueError) as e:
        raise DataError(f"{path}: unreadable image: {e}") from None
    white = Image.new("RGBA", rgba.size, (255, 255, 255, 255))
    grey = np.asarray(Image.alpha_composite(white, rgba).convert("L"), np.float32) / 255.0
    return resize(_pad_square(_ink_from_grey(grey)), size)


def is_blank(images: np.ndarray) -> np.ndarray:
    """``(N, H, W)`` -> ``(N,)`` bool: no pixel reaches ``BLANK_INK``."""
    return images.max(axis=(1, 2), initial=0.0) < BLANK_INK
