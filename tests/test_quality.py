"""The sketch measures that forgive a pixel: blurred rel-L2 and the chamfer distance."""

import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.core import canvas, quality
from ddhrl.core.quality import relative_l2


def line(shape=(42, 42), y=10.5, x0=5.0, x1=30.0):
    return canvas.render_segments(jnp.array([[x0, y]]), jnp.array([[x1, y]]), jnp.ones(1), shape)


def test_distance_to_ink_is_the_brute_force_euclidean_distance():
    rng = np.random.default_rng(0)
    ink = rng.random((42, 30)) < 0.03
    rows, cols = np.nonzero(ink)
    yy, xx = np.mgrid[:42, :30]
    brute = np.sqrt(((yy[..., None] - rows) ** 2 + (xx[..., None] - cols) ** 2).min(-1))
    np.testing.assert_allclose(quality.distance_to_ink(jnp.asarray(ink)), brute, atol=1e-4)
    empty = quality.distance_to_ink(jnp.zeros((42, 30), bool))
    np.testing.assert_allclose(empty, np.hypot(42, 30), rtol=1e-6)


def test_a_copy_scores_zero_and_the_blank_canvas_the_worst():
    target = line()
    for key, value in quality.sketch_quality(target, target).items():
        assert float(value) == pytest.approx(0.0, abs=1e-6), key
    blank = quality.sketch_quality(jnp.zeros_like(target), target)
    assert float(blank["rel_l2"]) == pytest.approx(1.0)
    assert float(blank["rel_l2_blur"]) == pytest.approx(1.0)
    assert float(blank["chamfer_px"]) == pytest.approx(np.hypot(42, 42), rel=1e-6)


def test_a_shifted_copy_is_forgiven_by_the_blur_and_measured_in_pixels_by_chamfer():
    target = line()
    for shift in (1.0, 3.0):
        moved = line(y=10.5 + shift)
        scores = quality.sketch_quality(moved, target)
        # By raw L2 a copy one pixel off is worse than drawing nothing.
        assert float(scores["rel_l2"]) > 1.0
        assert float(scores["chamfer_px"]) == pytest.approx(shift, rel=1e-3)
    near = quality.blurred_relative_l2(line(y=11.5), target)
    far = quality.blurred_relative_l2(line(y=13.5), target)
    assert float(near) < 0.8 < float(far)


def test_half_a_drawing_is_half_way_by_chamfer_on_its_own_side():
    target = line(x0=5.0, x1=35.0)
    half = line(x0=5.0, x1=20.0)
    scores = quality.sketch_quality(half, target)
    # Every drawn pixel lies on the target (0); the target's far half is up to 15 px away.
    d = np.asarray(quality.distance_to_ink(half >= quality.INK))
    ink = np.asarray(target) >= quality.INK
    assert float(scores["chamfer_px"]) == pytest.approx(0.5 * d[ink].mean(), rel=1e-5)
    assert float(relative_l2(half, target)) < 1.0


def test_measures_batch_over_leading_axes():
    targets = jnp.stack([line(y=y) for y in (8.5, 20.5, 30.5)])
    sketches = jnp.stack([targets, targets[::-1]])  # (2, 3, H, W)
    scores = quality.sketch_quality(sketches, targets)
    for key in quality.KEYS:
        assert scores[key].shape == (2, 3), key
    np.testing.assert_allclose(scores["chamfer_px"][0], 0.0, atol=1e-6)
    np.testing.assert_allclose(scores["chamfer_px"][1], [22.0, 0.0, 22.0], rtol=1e-3)
