"""Refinement in deployment never makes a sketch worse than the policy's own closed-loop one:
the rollout draws both and keeps, per target and whole, the one closer to the target.

The shipped pair's few-step refined plans are worse than its closed-loop sketches (the plan is
open loop; the policy corrects itself on its synced canvas), which is what these catch."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.deploy import policy, rollout

FEW = refine.RefineConfig(steps=1)


@pytest.fixture(scope="module")
def pair():
    return policy.load_pair("pretrained")


def sketch(pair, targets, **config):
    return rollout.make_rollout(*pair, rollout.RolloutConfig(**config)).sketch(*pair, targets)


def assert_never_worse_and_whole(plain: rollout.Sketches, refined: rollout.Sketches):
    for score in ("rel_l2_real", "rel_l2_imaginary"):
        before, after = np.asarray(getattr(plain, score)), np.asarray(getattr(refined, score))
        assert np.all(after <= before + 1e-6), (score, before, after)
    kept = np.asarray(refined.errors["refined"])
    assert np.all((kept == kept[:, :1]) & ((kept == 0) | (kept == 1)))
    closed = kept[:, 0] < 0.5
    # Where the closed-loop sketch is kept, it is the unrefined rollout's, every field of it.
    for name in rollout.Sketches._fields:
        if name != "errors":
            np.testing.assert_allclose(np.asarray(getattr(refined, name))[closed],
                                       np.asarray(getattr(plain, name))[closed], atol=1e-6,
                                       err_msg=name)
    for key, values in plain.errors.items():
        np.testing.assert_allclose(np.asarray(refined.errors[key])[closed],
                                   np.asarray(values)[closed], atol=1e-6, err_msg=key)


def test_a_few_refinement_steps_never_worsen_a_kinematic_sketch(pair):
    targets = data.load("builtin:test", limit=4).images
    plain = sketch(pair, targets, sim="kinematic")
    refined = sketch(pair, targets, sim="kinematic", refine=FEW)
    assert_never_worse_and_whole(plain, refined)
    assert "refined" not in plain.errors


@pytest.mark.slow  # native physics for both candidates; the kinematic case stays fast
def test_a_few_refinement_steps_never_worsen_a_native_mujoco_sketch(pair):
    # The native host loop simulates both candidates' strokes as one batch.
    targets = data.load("builtin:test", limit=2).images
    short = dict(sim="mujoco", strokes=6, n_substeps=20)
    assert_never_worse_and_whole(sketch(pair, targets, **short),
                                 sketch(pair, targets, **short, refine=FEW))


def fake_sketch(value: float, real: float, imaginary: float,
                unsafe: float = 0.0) -> rollout.Sketches:
    """One target's sketch of 3 strokes whose every other array is ``value``."""
    shapes = {"imaginary": (4, 4), "real": (4, 4), "joints": (4, 6), "servo_targets": (3, 6),
              "pen": (4, 2), "commanded": (3, 2), "reached": (3, 2), "pen_down": (3,),
              "executed": (3,), "tip_trace": (3, 2, 3), "tip_contact": (3, 2)}
    fields = {name: jnp.full(shape, value) for name, shape in shapes.items()}
    errors = {key: jnp.full((3,), value) for key in (*rollout.ERROR_KEYS, "drift_mm")}
    errors["unsafe"] = jnp.array([0.0, unsafe, 0.0])
    return rollout.Sketches(**fields, rel_l2_real=jnp.float32(real),
                            rel_l2_imaginary=jnp.float32(imaginary), errors=errors)


@pytest.mark.parametrize("real, imaginary, unsafe, kept", [
    (0.2, 0.2, 0.0, 1.0),  # closer to the target: the refined sketch
    (0.2, 0.5, 0.0, 1.0),  # the real canvas closer, the imaginary one as close
    (0.5, 0.2, 0.0, 0.0),  # a tie on the real canvas: the closed-loop one
    (0.8, 0.2, 0.0, 0.0),  # further
    (0.2, 0.6, 0.0, 0.0),  # the real canvas closer, the robot's own further
    (0.2, 0.2, 1.0, 0.0),  # closer, but an unsafe stroke the closed-loop sketch does not have
    (float("nan"), 0.2, 0.0, 0.0),
])
def test_the_chosen_sketch_is_one_candidate_whole(real, imaginary, unsafe, kept):
    closed, refined = fake_sketch(0.0, 0.5, 0.5), fake_sketch(1.0, real, imaginary, unsafe)
    chosen = jax.jit(rollout.choose_sketch)(closed, refined)
    expected = refined if kept else closed
    for name in rollout.Sketches._fields:
        if name != "errors":
            np.testing.assert_array_equal(getattr(chosen, name), getattr(expected, name), name)
    for key, values in expected.errors.items():
        np.testing.assert_array_equal(chosen.errors[key], values, key)
    np.testing.assert_array_equal(chosen.errors["refined"], np.full(3, kept))
