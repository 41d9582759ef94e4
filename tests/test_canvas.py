"""The rasteriser against an independent supersampled reference, its gradients, shapes and jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.core import canvas

SHAPE = (42, 42)
SUPERSAMPLE = 16
# Tolerances of the one-pixel distance ramp against exact box-filtered coverage of a capsule.
# Over 40 random segments of width 1.5-3 px the worst pixel erred by 0.099 and the worst mean
# by 0.0011: the ramp is exact for axis-aligned edges and errs most at diagonal edges and caps.
MAX_ABS_TOL = 0.12
MEAN_ABS_TOL = 0.003


def reference_coverage(p0, p1, width, shape=SHAPE, n=SUPERSAMPLE):
    """Fraction of n x n subsamples per pixel within width/2 of the segment (plain numpy)."""
    h, w = shape
    offs = (np.arange(n) + 0.5) / n
    xs = (np.arange(w)[:, None] + offs[None, :]).reshape(-1)
    ys = (np.arange(h)[:, None] + offs[None, :]).reshape(-1)
    px, py = np.meshgrid(xs, ys)  # (h*n, w*n)
    a, b = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    ab = b - a
    t = ((px - a[0]) * ab[0] + (py - a[1]) * ab[1]) / max(ab @ ab, 1e-12)
    t = np.clip(t, 0.0, 1.0)
    dx, dy = px - (a[0] + t * ab[0]), py - (a[1] + t * ab[1])
    inside = (dx * dx + dy * dy) <= (width / 2) ** 2
    return inside.reshape(h, n, w, n).mean(axis=(1, 3))


@pytest.mark.parametrize("seed", range(6))
def test_single_segment_matches_supersampled_reference(seed):
    rng = np.random.default_rng(seed)
    p0, p1 = rng.uniform(4, 38, size=(2, 2))
    width = float(rng.uniform(1.5, 3.0))
    ours = np.asarray(canvas.segment_alpha(jnp.asarray(p0), jnp.asarray(p1), SHAPE, width))
    ref = reference_coverage(p0, p1, width)
    err = np.abs(ours - ref)
    assert err.max() < MAX_ABS_TOL, err.max()
    assert err.mean() < MEAN_ABS_TOL, err.mean()
    # Total ink is the capsule's area, within the discretisation error.
    assert abs(ours.sum() - ref.sum()) < 0.02 * ref.sum() + 0.5


def test_axis_aligned_edges_are_exact():
    # A horizontal stroke whose edges lie on pixel boundaries: coverage is exactly 0 or 1
    # away from the round caps.
    p0, p1 = jnp.array([5.0, 20.0]), jnp.array([30.0, 20.0])
    ours = np.asarray(canvas.segment_alpha(p0, p1, SHAPE, width=2.0))
    ref = reference_coverage(p0, p1, 2.0)
    np.testing.assert_allclose(ours[:, 8:28], ref[:, 8:28], atol=1e-6)
    np.testing.assert_array_equal(ours[19:21, 8:28], 1.0)


def test_overdraw_saturates_and_is_order_free():
    a, b, c = jnp.array([10.0, 10.0]), jnp.array([30.0, 30.0]), jnp.array([30.0, 10.0])
    blank = jnp.zeros(SHAPE)
    once = canvas.draw_segment(blank, a, b)
    twice = canvas.draw_segment(once, a, b)
    assert float(twice.max()) <= 1.0
    assert float(once.max()) == pytest.approx(1.0)
    # Fully inked pixels stay exactly 1 however often they are overdrawn.
    np.testing.assert_array_equal(twice[once == 1.0], 1.0)
    # Partly inked pixels gain ink, but never beyond 1.
    partial = (once > 0) & (once < 1)
    assert bool(jnp.all(twice[partial] > once[partial]))
    ab_then_cb = canvas.draw_segment(canvas.draw_segment(blank, a, b), c, b)
    cb_then_ab = canvas.draw_segment(canvas.draw_segment(blank, c, b), a, b)
    np.testing.assert_allclose(ab_then_cb, cb_then_ab, atol=1e-6)


@pytest.mark.parametrize("extent,width", [(5.0, 1.5), (2.0, 3.0), (12.0, 1.0)])
def test_strokes_drawn_on_windows_are_the_canvas_of_the_whole_strokes(extent, width):
    """Short strokes, many at the canvas's edges and overlapping: inked on the windows
    ``stroke_window`` picks, they lay the same canvas and gradients as on the whole canvas."""
    rng = np.random.default_rng(1)
    p0 = jnp.asarray(rng.uniform(-1.0, 43.0, (64, 2)), jnp.float32).clip(0.0, 42.0)
    p1 = (p0 + jnp.asarray(rng.uniform(-extent, extent, (64, 2)), jnp.float32)).clip(0.0, 42.0)
    down = jnp.asarray(rng.uniform(size=64), jnp.float32)

    def windowed(p1):
        origins, _, distance = jax.vmap(canvas.stroke_window, in_axes=(0, 0, None, None, None))(
            p0, p1, extent, width, SHAPE)
        return canvas.overlay_windows(
            origins, down[:, None, None] * canvas.coverage(distance, width), SHAPE)

    def whole(p1):
        return canvas.render_segments(p0, p1, down, SHAPE, width)

    np.testing.assert_allclose(windowed(p1), whole(p1), atol=1e-6)
    weights = jnp.asarray(rng.uniform(size=SHAPE), jnp.float32)
    grads = [jax.grad(lambda p, f=f: jnp.sum(weights * f(p)))(p1) for f in (windowed, whole)]
    np.testing.assert_allclose(grads[0], grads[1], rtol=1e-4, atol=1e-4)


def test_pen_up_mask_leaves_canvas_unchanged():
    rng = np.random.default_rng(0)
    p0 = jnp.asarray(rng.uniform(0, 42, (8, 2)), jnp.float32)
    p1 = jnp.asarray(rng.uniform(0, 42, (8, 2)), jnp.float32)
    down = jnp.array([1, 0, 1, 0, 0, 1, 1, 0], jnp.float32)
    masked = canvas.render_segments(p0, p1, down, SHAPE)
    kept = down.astype(bool)
    only_down = canvas.render_segments(p0[kept], p1[kept], jnp.ones(int(kept.sum())), SHAPE)
    np.testing.assert_allclose(masked, only_down, atol=1e-6)
    # Sequential drawing and the batched renderer agree.
    seq = jnp.zeros(SHAPE)
    for i in range(8):
        seq = canvas.draw_segment(seq, p0[i], p1[i], down[i])
    np.testing.assert_allclose(seq, masked, atol=1e-5)


def test_gradients_wrt_end_points_match_finite_differences():
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        weights = jnp.asarray(rng.normal(size=SHAPE))
        start = jnp.asarray(rng.uniform(8, 34, size=(2, 2)))

        def loss(points):
            ink = canvas.render_segments(
                points[:1], points[1:], jnp.ones(1), SHAPE, width=2.5
            )
            return jnp.sum(ink * weights)

        grad = np.asarray(jax.grad(loss)(start))
        eps = 1e-4
        fd = np.zeros_like(grad)
        for idx in np.ndindex(*start.shape):
            step = jnp.zeros_like(start).at[idx].set(eps)
            fd[idx] = (loss(start + step) - loss(start - step)) / (2 * eps)
        assert np.abs(grad).max() > 0.1  # the check is not vacuous
        np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6)


def test_batch_shapes_under_vmap():
    b, s = 5, 7
    rng = np.random.default_rng(2)
    p0 = jnp.asarray(rng.uniform(0, 42, (b, s, 2)), jnp.float32)
    p1 = jnp.asarray(rng.uniform(0, 42, (b, s, 2)), jnp.float32)
    down = jnp.ones((b, s))
    out = jax.vmap(canvas.render_segments, in_axes=(0, 0, 0, None))(p0, p1, down, SHAPE)
    assert out.shape == (b, *SHAPE) and out.dtype == jnp.float32
    one = canvas.render_segments(p0[3], p1[3], down[3], SHAPE)
    np.testing.assert_allclose(out[3], one, atol=1e-6)
    canvases = jax.vmap(canvas.draw_segment)(jnp.zeros((b, *SHAPE)), p0[:, 0], p1[:, 0])
    assert canvases.shape == (b, *SHAPE)
    rect = canvas.draw_segment(jnp.zeros((20, 30)), jnp.array([1.0, 1.0]), jnp.array([29.0, 19.0]))
    assert rect.shape == (20, 30) and float(rect[19, 29]) > 0.5


def test_jitted_draw_does_not_retrace():
    traces = []

    @jax.jit
    def step(c, p0, p1, down):
        traces.append(1)
        return canvas.draw_segment(c, p0, p1, down)

    c = jnp.zeros(SHAPE)
    rng = np.random.default_rng(3)
    for _ in range(5):
        p0, p1 = (jnp.asarray(rng.uniform(0, 42, 2), jnp.float32) for _ in range(2))
        c = step(c, p0, p1, jnp.float32(rng.uniform()))
    assert len(traces) == 1


def test_stroke_end_geometry():
    pos = jnp.array([20.0, 20.0])
    half = 5.0
    end, down = canvas.stroke_end(pos, jnp.array([0.9, 1.0, 1.0]), half, SHAPE)
    np.testing.assert_allclose(end, [25.0, 15.0])  # right and UP (smaller image y)
    assert float(down) == 1.0
    end, down = canvas.stroke_end(pos, jnp.array([0.5, 0.0, 0.0]), half, SHAPE)
    np.testing.assert_allclose(end, [15.0, 25.0])  # left and down
    assert float(down) == 0.0  # down <= 0.5 lifts the pen
    end, _ = canvas.stroke_end(pos, jnp.array([1.0, 0.5, 0.5]), half, SHAPE)
    np.testing.assert_allclose(end, pos)
    end, _ = canvas.stroke_end(jnp.array([41.0, 1.0]), jnp.array([1.0, 1.0, 1.0]), half, SHAPE)
    np.testing.assert_allclose(end, [42.0, 0.0])  # clipped to the canvas


def test_pen_channel_peaks_at_the_pen():
    ch = canvas.pen_channel(jnp.array([12.5, 30.5]), SHAPE)
    assert ch.shape == SHAPE
    i, j = np.unravel_index(int(jnp.argmax(ch)), SHAPE)
    assert (i, j) == (30, 12)
    assert float(ch.max()) == pytest.approx(1.0)
