"""Differentiable rasteriser of straight pen strokes, and the Commander's stroke geometry.

Coordinate convention (used everywhere in ddhrl):
  * positions are ``(x, y)`` in pixel units, x to the right, y DOWN (image coordinates);
  * the canvas covers ``[0, W] x [0, H]``; pixel ``[row i, col j]`` is the unit square
    ``[j, j+1] x [i, i+1]`` and its centre is ``(j + 0.5, i + 0.5)``;
  * a canvas is an ``(H, W)`` float32 array of ink in [0, 1] (1 = full ink, 0 = blank paper).

Ink model: a stroke is a capsule (segment with round caps) of diameter ``width``. A pixel's ink
is the box-filtered coverage approximated from its centre's distance ``d`` to the segment:
``clip(width/2 + 1/2 - d, 0, 1)``, a one-pixel linear ramp across the capsule's edge. This is
exact for an axis-aligned edge, smooth enough to differentiate, and costs one distance per
pixel. Strokes composite like alpha: ``ink = 1 - (1 - ink_old) * (1 - down * alpha)``, so
overdrawn ink saturates at 1 and every stroke still receives a gradient.

All functions are pure and shape-static: jit, vmap and grad apply directly.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

PEN_WIDTH = 1.5
"""Default pen width in pixels (also the line width used to rasterise stroke data)."""


def pixel_centres(shape: tuple[int, int]) -> jax.Array:
    """``(H, W, 2)`` array of pixel-centre coordinates ``(x, y)``."""
    h, w = shape
    ys, xs = jnp.meshgrid(jnp.arange(h) + 0.5, jnp.arange(w) + 0.5, indexing="ij")
    return jnp.stack([xs, ys], axis=-1).astype(jnp.float32)


def segment_distance(points: jax.Array, p0: jax.Array, p1: jax.Array) -> jax.Array:
    """Euclidean distance from ``points[..., 2]`` to the segment ``p0 -> p1``."""
    return segment_projection(points, p0, p1)[1]


def segment_projection(points: jax.Array, p0: jax.Array,
                       p1: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(t, distance)`` of ``points[..., 2]`` and the segment ``p0 -> p1``: ``t`` in [0, 1]
    places each point's nearest point on the segment, ``p0 + t (p1 - p0)``."""
    # Written per component: XLA on a CPU runs the (..., 2) reductions far slower.
    px, py = points[..., 0], points[..., 1]
    sx, sy = p1[0] - p0[0], p1[1] - p0[1]
    rx, ry = px - p0[0], py - p0[1]
    # Degenerate (zero-length) segments are dots; the epsilon keeps t finite and differentiable.
    t = jnp.clip((rx * sx + ry * sy) / (sx * sx + sy * sy + 1e-12), 0.0, 1.0)
    dx, dy = rx - t * sx, ry - t * sy
    # sqrt(x + eps): finite gradient where a pixel centre lies exactly on the segment.
    return t, jnp.sqrt(dx * dx + dy * dy + 1e-12)


def segment_alpha(
    p0: jax.Array, p1: jax.Array, shape: tuple[int, int], width: float = PEN_WIDTH
) -> jax.Array:
    """Anti-aliased coverage ``(H, W)`` of one stroke of diameter ``width``."""
    return coverage(segment_distance(pixel_centres(shape), p0, p1), width)


def coverage(distance: jax.Array, width: float = PEN_WIDTH) -> jax.Array:
    """A pixel's ink from its centre's ``distance`` to a stroke of diameter ``width``."""
    return jnp.clip(0.5 * width + 0.5 - distance, 0.0, 1.0)


def composite(canvas: jax.Array, alpha: jax.Array) -> jax.Array:
    """Lay ink ``alpha`` over ``canvas``; saturates at 1."""
    return 1.0 - (1.0 - canvas) * (1.0 - alpha)


def draw_segment(
    canvas: jax.Array,
    p0: jax.Array,
    p1: jax.Array,
    down: jax.Array | float = 1.0,
    width: float = PEN_WIDTH,
) -> jax.Array:
    """Draw the stroke ``p0 -> p1`` on ``canvas`` (``(H, W)``) when ``down`` (0..1) is set."""
    alpha = segment_alpha(p0, p1, canvas.shape, width)
    return composite(canvas, jnp.asarray(down, canvas.dtype) * alpha)


def render_segments(
    p0: jax.Array,
    p1: jax.Array,
    down: jax.Array,
    shape: tuple[int, int],
    width: float = PEN_WIDTH,
) -> jax.Array:
    """Render ``S`` strokes (``p0``, ``p1``: ``(S, 2)``; ``down``: ``(S,)`` mask) on a blank canvas.

    Padding segments with ``down = 0`` leaves the canvas unchanged, so drawings with different
    stroke counts batch under vmap at one padded length.
    """
    alphas = jax.vmap(segment_alpha, in_axes=(0, 0, None, None))(p0, p1, shape, width)
    alphas = alphas * down.astype(alphas.dtype)[:, None, None]
    # Product of (1 - alpha) over strokes in log space would lose exact zeros; a plain product
    # over S <= a few hundred strokes is exact enough in float32.
    return 1.0 - jnp.prod(1.0 - alphas, axis=0)


def stroke_window(p0: jax.Array, p1: jax.Array, extent: float, width: float,
                  shape: tuple[int, int]) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(origin, t, distance)`` of the stroke ``p0 -> p1`` of diameter ``width`` on the
    smallest square window of pixels that holds all its ink whenever it spans at most
    ``extent`` pixels along each axis: ``origin`` is the window's ``(col, row)`` on the canvas,
    ``t`` and ``distance`` (``(n, n)``) are ``segment_projection``'s for its pixels."""
    h, w = shape
    # Ink reaches 0.5 * width + 0.5 from the segment, so at most ``reach`` from its midpoint
    # along an axis; the pixel centres closer than that span 2 * ceil(reach) + 1 pixels.
    reach = 0.5 * extent + 0.5 * width + 0.5
    n = min(2 * math.ceil(reach) + 1, h, w)
    origin = jnp.clip(jnp.floor(0.5 * (p0 + p1)).astype(jnp.int32) - math.ceil(reach), 0,
                      jnp.array([w - n, h - n]))
    cells = jnp.arange(n)
    xs, ys = jnp.meshgrid(origin[0] + cells + 0.5, origin[1] + cells + 0.5)
    return (origin, *segment_projection(jnp.stack([xs, ys], -1).astype(jnp.float32), p0, p1))


def overlay_windows(origins: jax.Array, alphas: jax.Array, shape: tuple[int, int]) -> jax.Array:
    """The canvas of ``S`` strokes' ink laid on a blank page (``composite`` of each in turn,
    in any order, within ~1e-7), the ink given on windows: ``stroke_window``'s ``origins``
    ``(S, 2)`` and ``alphas`` ``(S, n, n)``."""
    h, w = shape
    n = alphas.shape[-1]
    cells = jnp.arange(n)
    index = ((origins[:, 1, None, None] + cells[None, :, None]) * w
             + origins[:, 0, None, None] + cells[None, None, :])
    # Products as sums of logs, so that overlapping windows scatter-add; full ink is kept a
    # hair below 1 to keep the log finite (and its gradient exact where ink is not full).
    clear = jnp.log1p(-jnp.minimum(alphas, 1.0 - 1e-7))
    return 1.0 - jnp.exp(jnp.zeros(h * w, alphas.dtype).at[index.ravel()].add(clear.ravel())
                         ).reshape(h, w)


def pen_channel(pos: jax.Array, shape: tuple[int, int], sigma: float = 1.0) -> jax.Array:
    """Pen-position channel: a unit-height Gaussian bump of ``sigma`` pixels at ``pos``."""
    d2 = jnp.sum((pixel_centres(shape) - pos) ** 2, -1)
    return jnp.exp(-0.5 * d2 / sigma**2)


def stroke_end(
    pos: jax.Array, action: jax.Array, half_size: float, shape: tuple[int, int]
) -> tuple[jax.Array, jax.Array]:
    """The paper's stroke geometry: action ``(down, dx, dy)`` in [0, 1]^3 -> ``(end, down)``.

    ``dx, dy`` place the end point inside the square of half-size ``half_size`` pixels centred
    on the pen: ``dx = 0 / 1`` is its left / right edge and ``dy = 0 / 1`` its bottom / top edge
    (so ``dy = 1`` moves UP, i.e. to smaller image y). The end point is clipped to the canvas
    ``[0, W] x [0, H]``. ``down`` is the pen-down flag ``action[0] > 0.5`` as 0.0 / 1.0.
    """
    a = jnp.clip(action, 0.0, 1.0)
    offset = jnp.stack([2.0 * a[1] - 1.0, 1.0 - 2.0 * a[2]]) * half_size
    h, w = shape
    end = jnp.clip(pos + offset, 0.0, jnp.array([w, h], dtype=pos.dtype))
    down = (a[0] > 0.5).astype(pos.dtype)
    return end, down
