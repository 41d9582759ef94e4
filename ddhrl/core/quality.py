"""How close a sketch is to its target: rel-L2, and two measures that forgive a pixel.

Pixel L2 on 1.5 px lines scores a copy shifted by one pixel about as badly as a missing
stroke. Beside ``relative_l2`` (``|V - I| / |I|``, 1 for the blank canvas):

* ``blurred_relative_l2``: rel-L2 after a Gaussian blur of ``sigma`` px (default 1) of both
  canvas and target; the paper beyond the canvas is blank (zero padding), the kernel is cut at
  3 sigma and normalised.
* ``chamfer_px``: the symmetric chamfer distance in pixels. *Ink* is a pixel whose value is at
  least ``INK`` (0.5); the distance between two pixels is the Euclidean distance of their
  centres. It is the mean of (the mean distance from each canvas ink pixel to the nearest
  target ink pixel) and (the same from target to canvas). A side without ink has every
  distance to it set to the canvas diagonal, so a blank canvas scores the diagonal (59.4 px
  on 42 x 42) and a perfect copy 0.

All functions take ``(..., H, W)`` canvases and targets, return ``(...)``, and are jittable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

INK = 0.5
"""A pixel holds ink (for ``chamfer_px``) from this value up."""
BLUR_SIGMA = 1.0
"""Pixels: the Gaussian of ``blurred_relative_l2``."""

KEYS = ("rel_l2", "rel_l2_blur", "chamfer_px")
"""``sketch_quality``'s keys, in the order tables show them."""


def gaussian_blur(image: jax.Array, sigma: float = BLUR_SIGMA) -> jax.Array:
    """``(..., H, W)`` blurred separably by a Gaussian of ``sigma`` px, zero outside."""
    radius = max(1, int(3 * sigma + 0.5))
    taps = jnp.arange(-radius, radius + 1, dtype=jnp.float32)
    kernel = jnp.exp(-0.5 * (taps / sigma) ** 2)
    kernel = kernel / kernel.sum()
    h, w = image.shape[-2:]
    padded = jnp.pad(image, [(0, 0)] * (image.ndim - 2) + [(radius, radius)] * 2)
    rows = sum(kernel[k] * padded[..., k:k + h, :] for k in range(2 * radius + 1))
    return sum(kernel[k] * rows[..., :, k:k + w] for k in range(2 * radius + 1))


def blurred_relative_l2(canvas: jax.Array, target: jax.Array,
                        sigma: float = BLUR_SIGMA) -> jax.Array:
    return relative_l2(gaussian_blur(canvas, sigma), gaussian_blur(target, sigma))


def distance_to_ink(ink: jax.Array) -> jax.Array:
    """``(H, W)`` Euclidean distance (px) from each pixel centre to the nearest ``True`` pixel
    of the mask ``ink`` (exact: the squared distance separates into a pass over columns, then
    over rows); the canvas diagonal where the mask is empty."""
    h, w = ink.shape
    diagonal = float((h * h + w * w) ** 0.5)
    big = jnp.float32(4 * diagonal**2)
    cols = jnp.arange(w, dtype=jnp.float32)
    rows = jnp.arange(h, dtype=jnp.float32)
    # along each row: g[i, j] = min_l (j - l)^2 over ink pixels (i, l)
    g = jnp.min(jnp.where(ink[:, None, :], (cols[:, None] - cols[None, :])[None] ** 2, big),
                axis=-1)
    # then down the columns: d2[i, j] = min_k (i - k)^2 + g[k, j]
    d2 = jnp.min((rows[:, None] - rows[None, :])[:, :, None] ** 2 + g[None], axis=1)
    return jnp.minimum(jnp.sqrt(d2), diagonal)


def _chamfer_one(canvas: jax.Array, target: jax.Array) -> jax.Array:
    a, b = canvas >= INK, target >= INK
    h, w = canvas.shape
    diagonal = jnp.float32((h * h + w * w) ** 0.5)

    def mean_over(mask, distance):
        count = mask.sum()
        return jnp.where(count > 0, jnp.sum(distance * mask) / jnp.maximum(count, 1), diagonal)

    return 0.5 * (mean_over(a, distance_to_ink(b)) + mean_over(b, distance_to_ink(a)))


def chamfer_px(canvas: jax.Array, target: jax.Array) -> jax.Array:
    flat_c = canvas.reshape(-1, *canvas.shape[-2:])
    flat_t = jnp.broadcast_to(target, canvas.shape).reshape(flat_c.shape)
    return jax.vmap(_chamfer_one)(flat_c, flat_t).reshape(canvas.shape[:-2])


def sketch_quality(canvas: jax.Array, target: jax.Array) -> dict[str, jax.Array]:
    """Every measure of ``KEYS`` of ``canvas`` against ``target``."""
    return {
        "rel_l2": relative_l2(canvas, target),
        "rel_l2_blur": blurred_relative_l2(canvas, target),
        "chamfer_px": chamfer_px(canvas, target),
    }


def l2_distance(canvas_: jax.Array, target: jax.Array) -> jax.Array:
    """Euclidean distance over the last two (pixel) axes."""
    return jnp.sqrt(jnp.sum((canvas_ - target) ** 2, axis=(-2, -1)))


def relative_l2(canvas_: jax.Array, target: jax.Array) -> jax.Array:
    """``|V - I| / |I|``: the L2 distance relative to that of the blank canvas (which is 1)."""
    # Targets are checked non-blank on construction; the floor only keeps traced calls finite.
    return l2_distance(canvas_, target) / jnp.maximum(l2_distance(jnp.zeros_like(target), target),
                                                      1e-6)
