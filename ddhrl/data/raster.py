"""Fitting drawings to the canvas and rasterising them with
:func:`ddhrl.core.canvas.render_segments`.

Fitting (the choice for every stroke source): a drawing's bounding box is scaled uniformly,
aspect kept, so that its longer side spans ``size - 2 * MARGIN`` pixels, and centred on the
canvas. ``MARGIN = 2`` px keeps all ink inside: the pen's ink reaches ``PEN_WIDTH / 2 + 0.5``
= 1.25 px beyond the line (half the width plus the anti-aliasing ramp). A drawing without
extent (a single dot) lands in the centre. Lines are ``canvas.PEN_WIDTH`` wide and drawn by the
same renderer the Commander draws with, so every target is something the agent can reproduce.

Speed: drawings are grouped by segment count into buckets of geometric lengths (8, 12, 16, 24,
32, ...), padded with ``down = 0`` segments (which leave the canvas unchanged) and rendered in
fixed-size batches by one jitted ``vmap`` of ``render_segments``: one compile per bucket length
(and batch size, a power of two below the memory budget).
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import numpy as np

from ddhrl.core import canvas
from ddhrl.data.base import DataError, Drawing

MARGIN = 2.0
"""Pixels between a fitted drawing's bounding box and the canvas edge."""
PIXEL_SEGMENT_BUDGET = 2**23
"""Batch x segments x pixels evaluated per call: about 32 MiB per float32 intermediate."""

_render_batch = jax.jit(
    jax.vmap(canvas.render_segments, in_axes=(0, 0, 0, None, None)), static_argnums=(3, 4)
)


def fit_to_canvas(drawing: Drawing, size: int, margin: float = MARGIN) -> Drawing:
    """Scale and centre ``drawing`` (any units) into a ``size x size`` canvas, in pixels.

    The loaders bound coordinates (``base.MAX_COORDINATE``); here the arithmetic avoids overflow
    anyway: the centre is a sum of halves, and points are divided by the extent before they are
    scaled (a tiny extent would overflow the scale). A bounding box wider than the float range
    raises DataError instead of collapsing the drawing to a dot.
    """
    points = np.concatenate(drawing)
    low, high = points.min(axis=0), points.max(axis=0)
    with np.errstate(over="ignore", invalid="ignore"):
        extent = float((high - low).max())
    if not np.isfinite(extent):
        raise DataError(f"a drawing's bounding box ({low} to {high}) overflows the float range")
    centre = 0.5 * low + 0.5 * high
    if extent == 0:
        return [np.full(s.shape, 0.5 * size) for s in drawing]  # a dot, centred
    span = size - 2.0 * margin
    return [(s - centre) / extent * span + 0.5 * size for s in drawing]


def to_segments(drawing: Drawing) -> tuple[np.ndarray, np.ndarray]:
    """Drawing -> segment end points ``(p0, p1)``, each ``(S, 2)``; a one-point stroke is a dot."""
    starts = [s[:-1] if len(s) > 1 else s for s in drawing]
    ends = [s[1:] if len(s) > 1 else s for s in drawing]
    if not starts:
        return np.zeros((0, 2)), np.zeros((0, 2))
    return np.concatenate(starts), np.concatenate(ends)


def bucket_length(n_segments: int) -> int:
    """Padded length for ``n_segments``: the smallest of 8, 12, 16, 24, 32, 48, ... that fits."""
    length = 8
    while length < n_segments:
        length = length * 3 // 2 if length & (length - 1) == 0 else length * 4 // 3
    return length


def rasterise(
    drawings: Sequence[Drawing], size: int, width: float = canvas.PEN_WIDTH
) -> np.ndarray:
    """Render drawings given in pixel coordinates -> ``(N, size, size)`` float32 ink in [0, 1]."""
    segments = [to_segments(d) for d in drawings]
    buckets = np.array([bucket_length(len(p0)) for p0, _ in segments], dtype=int)
    images = np.zeros((len(drawings), size, size), np.float32)
    for length in np.unique(buckets):
        members = np.flatnonzero(buckets == length)
        # Full batches fill the budget; a bucket with fewer members gets a power-of-two batch,
        # so small loads do not render thousands of blank canvases (at most log2 extra compiles).
        batch = min(
            max(1, PIXEL_SEGMENT_BUDGET // (int(length) * size * size)),
            1 << int(len(members) - 1).bit_length(),
        )
        for start in range(0, len(members), batch):
            chunk = members[start : start + batch]
            p0 = np.zeros((batch, length, 2), np.float32)
            p1 = np.zeros((batch, length, 2), np.float32)
            down = np.zeros((batch, length), np.float32)
            for row, i in enumerate(chunk):
                a, b = segments[i]
                p0[row, : len(a)], p1[row, : len(a)], down[row, : len(a)] = a, b, 1.0
            rendered = _render_batch(p0, p1, down, (size, size), width)
            images[chunk] = np.asarray(rendered)[: len(chunk)]
    return images
