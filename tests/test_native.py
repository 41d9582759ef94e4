"""Native MuJoCo (ddhrl.stroker.native) against MJX: the same strokes, flags, evaluations and
sketches.

The tolerances: MJX runs in float32 and carries its solver's warm start from stroke to stroke,
native MuJoCo runs in float64 and does not; over a few strokes the two tip traces stay within
a few hundredths of a millimetre, well inside ``TIP_TOLERANCE_MM``. The shipped pair's
sketches are held to ``SKETCH_TIP_TOLERANCE_MM`` instead: its Stroker's command includes the
inverse-kinematics step (``ddhrl.stroker.ik``), whose backtracking and active set are branches, and
joint angles a float32 rounding apart can take different ones, so the same goal is reached by a
slightly different stroke (both within the Stroker's accuracy, not within a hundredth of a
millimetre).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from ddhrl import data
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import conditions, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.native import NativeStrokerEnv, NativeStrokes
from ddhrl.stroker.train import make_stroke_evaluator

UR5E = robot.get("ur5e")


pytestmark = pytest.mark.xdist_group("native")

TIP_TOLERANCE_MM = 0.1
SKETCH_TIP_TOLERANCE_MM = 0.5
"""A tenth of a canvas pixel (5 mm)."""
CONFIG = StrokerConfig(mode="physics", n_substeps=25)


def _envs(config=CONFIG):
    return StrokerEnv(config, sim="mjx"), StrokerEnv(config, sim="mujoco")


def test_scene_tip_is_the_scenes_pen_tip_site():
    env = StrokerEnv(CONFIG, sim="mujoco")
    model = env.mj_model
    d = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        d.qpos[:] = rng.uniform(-3, 3, model.nq)
        d.qpos[6] = rng.uniform(0.0, 0.015)
        mujoco.mj_kinematics(model, d)
        np.testing.assert_allclose(
            np.asarray(UR5E.scene_tip(jnp.asarray(d.qpos))), d.site_xpos[model.site("pen_tip").id],
            atol=2e-6)


@pytest.mark.slow
@pytest.mark.parametrize("condition", ["sim", "crayon_paper"])
def test_native_strokes_are_mjx_strokes(condition):
    # crayon_paper changes every scene field a condition can: spring, friction, contact
    # softness and the surface's height.
    mjx_env, native_env = _envs()
    scene = conditions.scene_fields(native_env.mj_model, conditions.get(condition))
    mjx_env = mjx_env.with_scene(scene)
    native = NativeStrokes(native_env, scene)
    keys = jax.random.split(jax.random.PRNGKey(3), 6)
    on_mjx, on_native = jax.vmap(mjx_env.reset)(keys), jax.vmap(native_env.reset)(keys)
    step = jax.jit(jax.vmap(mjx_env.step))
    command = jax.jit(jax.vmap(native_env.command))
    conclude = jax.jit(jax.vmap(native_env.conclude))
    rng = np.random.default_rng(0)
    unsafe, safe_so_far = 0.0, np.ones(6, bool)
    for _ in range(3):
        # Full-box random actions: some strokes drive the arm into the table (unsafe).
        action = jnp.asarray(rng.uniform(-1, 1, (6, 6)), jnp.float32)
        on_mjx = step(on_mjx, action)
        stroke = command(on_native, action)
        on_native = conclude(on_native, stroke, native.execute(on_native.pipeline_state,
                                                               stroke.q_target))
        gap = np.abs(np.asarray(on_mjx.info["tip_trace"]) - np.asarray(on_native.info["tip_trace"]))
        # Strokes of an arm that crashed before are left out: the evaluation and training
        # would have reset it, and a crashed arm's contacts amplify float32 differences.
        assert 1000 * gap[safe_so_far].max() <= TIP_TOLERANCE_MM
        for key in ("unsafe", "unsafe/joint_limit", "unsafe/table", "unsafe/nonfinite"):
            np.testing.assert_array_equal(np.asarray(on_mjx.metrics[key])[safe_so_far],
                                          np.asarray(on_native.metrics[key])[safe_so_far],
                                          err_msg=key)
        np.testing.assert_allclose(np.asarray(on_mjx.reward)[safe_so_far],
                                   np.asarray(on_native.reward)[safe_so_far], atol=0.05)
        safe_so_far &= np.asarray(on_native.metrics["unsafe"]) < 0.5
        unsafe += float(on_native.metrics["unsafe"].sum())
    assert unsafe > 0, "no unsafe stroke: the flags were not compared where they matter"


def test_held_arms_do_not_move():
    _, env = _envs()
    native = NativeStrokes(env)
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    target = state.pipeline_state.qpos[:, :6] + 0.05
    result = native.execute(state.pipeline_state, target, active=np.array([True, False, True]))
    moved = np.abs(np.asarray(result.joints[:, -1] - state.pipeline_state.qpos[:, :6])).max(-1)
    assert moved[0] > 0.01 and moved[2] > 0.01 and moved[1] == 0.0
    np.testing.assert_array_equal(np.asarray(result.pipeline_state.ctrl[1]),
                                  np.asarray(state.pipeline_state.ctrl[1]))


def test_a_diverging_simulation_is_non_finite_and_unsafe():
    # MuJoCo resets a simulation whose velocities blow up instead of returning NaN (as MJX
    # does); the clock's jump back must still come out as a non-finite, unsafe stroke.
    _, env = _envs()
    native = NativeStrokes(env)
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    wild = state.pipeline_state._replace(qvel=state.pipeline_state.qvel.at[0].set(1e12))
    state = state.replace(pipeline_state=wild)
    stroke = jax.vmap(env.command)(state, jnp.zeros((2, 6)))
    result = native.execute(state.pipeline_state, stroke.q_target)
    after = jax.vmap(env.conclude)(state, stroke, result)
    assert not np.isfinite(np.asarray(result.joints[0])).all()
    np.testing.assert_array_equal(np.asarray(after.metrics["unsafe/nonfinite"]), [1.0, 0.0])
    assert float(after.metrics["unsafe"][0]) == 1.0


def test_native_strokes_called_back_from_jit_are_the_host_strokes():
    """``NativeStrokerEnv.step`` (jitted, vmapped, the physics a host callback) is the host
    path ``command -> NativeStrokes.execute -> conclude``, batched and unbatched."""
    env, host = NativeStrokerEnv(CONFIG), StrokerEnv(CONFIG, sim="mujoco")
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(3), 3))
    action = jax.random.uniform(jax.random.PRNGKey(4), (3, 6), minval=-1.0, maxval=1.0)
    stroke = jax.vmap(host.command)(state, action)
    result = NativeStrokes(host).execute(state.pipeline_state, stroke.q_target)
    expected = jax.vmap(host.conclude)(state, stroke, result)
    stepped = jax.jit(jax.vmap(env.step))(state, action)
    for got, want in ((stepped.pipeline_state, expected.pipeline_state),
                      (stepped.obs, expected.obs), (stepped.reward, expected.reward)):
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6), got,
                     want)
    assert float(jnp.abs(stepped.pipeline_state.qpos - state.pipeline_state.qpos).max()) > 0.01
    one = jax.jit(env.step)(jax.tree.map(lambda x: x[1], state), action[1])
    np.testing.assert_allclose(one.pipeline_state.qpos, expected.pipeline_state.qpos[1], atol=1e-6)


@pytest.mark.slow
def test_the_native_evaluation_is_the_mjx_evaluation():
    mjx_env, native_env = _envs()
    turn = lambda params, obs: jnp.full((obs.shape[0], 6), 0.4) * jnp.sign(obs[:, 6:7] - 0.5)  # noqa: E731
    runs = [jax.device_get(make_stroke_evaluator(env, turn, 4, 3)(None, jax.random.PRNGKey(1)))
            for env in (mjx_env, native_env)]
    assert runs[0]["tip_error_mm"].shape == (12,)
    np.testing.assert_allclose(runs[0]["tip_error_mm"], runs[1]["tip_error_mm"],
                               atol=TIP_TOLERANCE_MM)
    np.testing.assert_array_equal(runs[0]["unsafe"], runs[1]["unsafe"])


@pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained")
@pytest.mark.slow
def test_the_shipped_pair_sketches_alike_in_mjx_and_native_mujoco():
    commander, stroker = policy.load_pair("pretrained")
    targets = data.load("builtin:test", size=commander.config.env.size, limit=2).images
    config = rollout.RolloutConfig(strokes=6, n_substeps=50)
    out = {sim: jax.device_get(rollout.make_rollout(
        commander, stroker, dataclasses.replace(config, sim=sim)).sketch(
            commander, stroker, targets)) for sim in ("mjx", "mujoco")}
    for key in ("rel_l2_imaginary", "rel_l2_real"):
        np.testing.assert_allclose(getattr(out["mjx"], key), getattr(out["mujoco"], key),
                                   atol=0.01, err_msg=key)
    gap = np.abs(out["mjx"].tip_trace - out["mujoco"].tip_trace).max()
    assert 1000 * gap <= SKETCH_TIP_TOLERANCE_MM
    np.testing.assert_array_equal(out["mjx"].executed, out["mujoco"].executed)


def test_a_smooth_ramp_moves_the_arm_as_far_with_a_fraction_of_the_acceleration():
    """The linear ramp's velocity jump at a stroke's start is what the servos turn into the
    joint-acceleration spikes the export checks; the smoothstep ramp starts and ends at rest."""
    q0 = np.asarray(UR5E.initial_poses[:4], np.float64)
    target = q0 + np.array([0.1, -0.1, 0.1, -0.1, 0.1, 0.1])

    def stroke(profile):
        config = dataclasses.replace(CONFIG, n_substeps=100, target_profile=profile)
        native = NativeStrokes(StrokerEnv(config, sim="mujoco"), threads=1)
        trace, _, _ = native.simulate(np.concatenate([q0, np.zeros((4, 1))], 1),
                                      np.zeros((4, 7)), q0, target)
        q = np.concatenate([np.broadcast_to(q0[:, None], (4, 2, 6)), trace[..., :6]], 1)
        return trace[:, -1, :6], np.abs(np.diff(q, 2, axis=1)).max() / native.model.opt.timestep**2

    linear_end, linear_peak = stroke("linear")
    smooth_end, smooth_peak = stroke("smooth")
    assert smooth_peak < 0.6 * linear_peak
    np.testing.assert_allclose(smooth_end, target, atol=2e-3)
    np.testing.assert_allclose(smooth_end, linear_end, atol=1e-3)


def test_the_ramp_profiles_start_at_the_old_targets_and_end_at_the_new():
    from ddhrl.stroker.env import _ramp_fractions

    for profile in ("linear", "smooth"):
        f = np.asarray(_ramp_fractions(dataclasses.replace(CONFIG, target_profile=profile)))
        assert f[0] > 0 and np.all(np.diff(f) >= 0) and f[-1] == 1.0
    smooth = np.asarray(_ramp_fractions(dataclasses.replace(CONFIG, target_profile="smooth")))
    linear = np.asarray(_ramp_fractions(CONFIG))
    assert smooth[0] < linear[0] and np.argmax(smooth == 1.0) == np.argmax(linear == 1.0)
    with pytest.raises(ValueError, match="target_profile"):
        StrokerConfig(target_profile="cubic")
