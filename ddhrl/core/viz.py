"""Image grids of canvases (targets, sketches) as PNG files.

Canvases are ink in [0, 1] (ink = 1); they are shown as dark ink on white paper, each pixel
upscaled to ``scale x scale`` (nearest neighbour, so 42 x 42 pixels stay crisp), every tile
framed in light grey so the canvas edge is visible.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

BACKGROUND = 200  # grey between tiles
FRAME = 160  # grey frame around each canvas
TEXT = 0
CAPTION_H = 14


def _fit_text(draw: ImageDraw.ImageDraw, text: str, font, width: int) -> str:
    """``text`` on one line (a label may hold newlines or tabs), shortened until it is at most
    ``width`` pixels wide."""
    text = " ".join(text.split())
    while text and draw.textlength(text, font=font) > width:
        text = text[:-1]
    return text


def save_grid(images: np.ndarray, path: str | Path, **layout) -> Path:
    """Save ``grid_image(images, **layout)`` as a PNG at ``path`` (parent folders are created)
    and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    grid_image(images, **layout).save(path)
    return path


def grid_image(
    images: np.ndarray,
    *,
    cols: int | None = None,
    labels: Sequence[str] | None = None,
    row_labels: Sequence[str] | None = None,
    scale: int = 4,
    pad: int = 4,
) -> Path:
    """Canvases as one grid image (greyscale).

    Args:
      images: ``(N, H, W)`` laid out ``cols`` per row (default ``ceil(sqrt(N))``), or
        ``(R, C, H, W)`` laid out as ``R`` rows of ``C``.
      labels: a caption under each tile (``N`` or ``R * C`` strings), shortened to fit.
      row_labels: a caption left of each row.
      scale: screen pixels per canvas pixel.
      pad: grey pixels between tiles.
    """
    images = np.asarray(images, dtype=np.float32)
    if images.ndim == 4:
        rows, cols = images.shape[:2]
        images = images.reshape(-1, *images.shape[2:])
    elif images.ndim == 3 and len(images):
        cols = cols or math.ceil(math.sqrt(len(images)))
        rows = math.ceil(len(images) / cols)
    else:
        raise ValueError(f"grid_image wants (N, H, W) or (R, C, H, W) images, got {images.shape}")
    if not np.isfinite(images).all():
        raise ValueError("grid_image: images contain NaN or inf")
    if labels is not None and len(labels) != len(images):
        raise ValueError(f"grid_image: {len(labels)} labels for {len(images)} images")
    if row_labels is not None and len(row_labels) != rows:
        raise ValueError(f"grid_image: {len(row_labels)} row labels for {rows} rows")

    font = ImageFont.load_default()
    measure = ImageDraw.Draw(Image.new("L", (1, 1)))
    h, w = images.shape[1] * scale, images.shape[2] * scale
    tile_w, tile_h = w + 2, h + 2 + (CAPTION_H if labels is not None else 0)
    left = pad
    if row_labels is not None:
        left += int(max(measure.textlength(str(t), font=font) for t in row_labels)) + pad
    sheet = Image.new("L", (left + cols * (tile_w + pad), pad + rows * (tile_h + pad)), BACKGROUND)
    draw = ImageDraw.Draw(sheet)

    paper = np.round(255.0 * (1.0 - np.clip(images, 0.0, 1.0))).astype(np.uint8)
    for k, canvas in enumerate(paper):
        r, c = divmod(k, cols)
        x, y = left + c * (tile_w + pad), pad + r * (tile_h + pad)
        draw.rectangle([x, y, x + w + 1, y + h + 1], outline=FRAME)
        tile = Image.fromarray(canvas).resize((w, h), Image.Resampling.NEAREST)
        sheet.paste(tile, (x + 1, y + 1))
        if labels is not None:
            draw.text(
                (x + 1, y + h + 3), _fit_text(draw, str(labels[k]), font, w), fill=TEXT, font=font
            )
    for r, text in enumerate(row_labels or []):
        draw.text((pad, pad + r * (tile_h + pad) + h // 2 - 5), str(text), fill=TEXT, font=font)
    return sheet
