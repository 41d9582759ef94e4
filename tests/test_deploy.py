"""Deployment: loading trained policies, the composed rollout, drawing conditions, the eval CLI,
the video, the demo and the notebook.

One module fixture trains a Commander and a Stroker for a few env steps with the trainers'
own ``run`` (4-stroke Commander episodes, 4 physics substeps per stroke), so every test loads
exactly what the trainers write. Rollouts run in kinematic mode (seconds to compile) except
the ones that test physics, which keep to a few strokes and substeps.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ddhrl import data
from ddhrl.cli import eval as eval_cli
from ddhrl.cli import policy as policy_cli
from ddhrl.commander import config as commander_config
from ddhrl.commander import env as commander_env
from ddhrl.commander import refine
from ddhrl.commander import train as tc
from ddhrl.core import canvas
from ddhrl.core.checkpoint import CheckpointError, from_jsonable, to_jsonable
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout, video
from ddhrl.sac import driver
from ddhrl.stroker import conditions, robot
from ddhrl.stroker import config as stroker_config
from ddhrl.stroker import train as ts
from ddhrl.stroker.config import XML_PATH, default_sim
from ddhrl.stroker.env import StrokerEnv
from experiments.paper import condition_probe

UR5E = robot.get("ur5e")


pytestmark = [
    pytest.mark.xdist_group("deploy"),
    # Orbax abandons its pending reads of a corrupt checkpoint after the first error; the
    # coroutines are reported whenever they are collected, in whichever test runs then.
    pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning"),
]

ROOT = Path(__file__).resolve().parents[1]
STROKES = 4
SUBSTEPS = 4


def _commander_config() -> commander_config.CommanderTrainConfig:
    c = commander_config.PRESETS["tiny"]
    # The L2 reward: deployment loads only the actor, and the discriminator's training is a
    # third of the fixture's compile time (test_train trains a Commander with it).
    return dataclasses.replace(
        c, reward="l2", data_limit=8, eval_limit=4, sketches=2, save_every=64,
        env=dataclasses.replace(c.env, episode_length=STROKES),
        sac=dataclasses.replace(
            c.sac, episode_length=STROKES, num_timesteps=64, num_envs=16, min_replay_size=32,
            replay_size=64, log_every=32, eval_every=64, num_eval_envs=4, batch_size=16,
            updates_per_step=1, hidden=(32, 32),
        ),
    )


def _stroker_config() -> stroker_config.StrokerTrainConfig:
    s = stroker_config.PRESETS["tiny"]
    return dataclasses.replace(
        s, eval_envs=2, eval_strokes=1, save_every=128,
        env=dataclasses.replace(s.env, n_substeps=SUBSTEPS),
        sac=dataclasses.replace(
            s.sac, num_timesteps=128, num_envs=16, min_replay_size=32, replay_size=128,
            log_every=64, eval_every=128, num_eval_envs=4, batch_size=16, updates_per_step=1,
            hidden=(32, 32),
        ),
    )


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("deploy") / "run"
    options = driver.RunOptions(out=out, progress=False)
    tc.run(_commander_config(), options)
    ts.run(_stroker_config(), options)
    return out


@pytest.fixture(scope="module")
def pair(runs):
    return policy.load_pair(runs)


@pytest.fixture(scope="module")
def targets():
    return data.load("builtin:test", limit=2).images


def _constant(agent: policy.Policy, action) -> policy.Policy:
    """The policy with its actor replaced by a constant: the deterministic ``action`` in
    [-1, 1] (the first outputs of the last layer are the mean before tanh)."""
    params = jax.tree.map(lambda x: x, agent.actor_params)
    last = params["params"]["MLP_0"]["dense_2"]
    action = jnp.asarray(action, jnp.float32)
    bias = jnp.zeros_like(last["bias"]).at[: len(action)].set(jnp.arctanh(action))
    params["params"]["MLP_0"]["dense_2"] = {"kernel": jnp.zeros_like(last["kernel"]), "bias": bias}
    return agent._replace(actor_params=params)


def _driving(stroker: policy.Policy, joint: int, action: float) -> policy.Policy:
    """The Stroker acting ``action`` on one joint and 0 on the others, whatever it sees."""
    return _constant(stroker, jnp.zeros(6).at[joint].set(action))


# ----------------------------------------------------------------------------- configs


def test_from_jsonable_inverts_to_jsonable_for_every_preset():
    kinds = ((commander_config.CommanderTrainConfig, commander_config.PRESETS),
             (stroker_config.StrokerTrainConfig, stroker_config.PRESETS))
    for cls, presets in kinds:
        for config in presets.values():
            restored = from_jsonable(cls, json.loads(json.dumps(to_jsonable(config))))
            assert restored == config
            assert isinstance(restored.sac.hidden, tuple)


def test_from_jsonable_rejects_unknown_fields_and_non_objects():
    with pytest.raises(ValueError, match="unknown field.*bogus"):
        from_jsonable(stroker_config.StrokerTrainConfig, {"bogus": 1})
    with pytest.raises(ValueError, match="expected a JSON object"):
        from_jsonable(stroker_config.StrokerTrainConfig, {"env": [1, 2]})


# ----------------------------------------------------------------------------- loading


def test_load_pair_restores_the_trained_actors(runs, pair):
    commander, stroker = pair
    assert commander.config == _commander_config()
    assert stroker.config == _stroker_config()
    obs = jnp.zeros((2, *commander.networks.obs_shape))
    loc, scale = commander.networks.actor.apply(commander.actor_params, obs)
    assert loc.shape == (2, 3) and bool(jnp.all(scale > 0))
    assert stroker.networks.obs_shape == (24,)  # the tiny preset's kinematic features
    loc, _ = stroker.networks.actor.apply(stroker.actor_params, jnp.zeros((2, 24)))
    assert loc.shape == (2, 6)
    # Trained, not freshly initialised: biases start at zero and gradient steps move them.
    for actor in (commander, stroker):
        bias = actor.actor_params["params"]["MLP_0"]["dense_2"]["bias"]
        assert float(jnp.abs(bias).max()) > 0


def test_exported_actors_load_and_act_alike(runs, pair, tmp_path):
    dest = policy.export_pair(runs, tmp_path / "exported")
    assert sorted(p.name for p in (dest / "commander").iterdir()) == ["actor.msgpack",
                                                                      "config.json"]
    for old, new in zip(pair, policy.load_pair(dest), strict=True):
        assert new.config == old.config
        for a, b in zip(jax.tree.leaves(old.actor_params), jax.tree.leaves(new.actor_params),
                        strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # Parameters of other networks than the config's are one line, not a crash.
    commander_cfg = json.loads((dest / "commander" / "config.json").read_text())
    commander_cfg["sac"]["hidden"] = [16, 16]
    (dest / "commander" / "config.json").write_text(json.dumps(commander_cfg))
    with pytest.raises(CheckpointError, match="actor.msgpack"):
        policy.load_commander(dest / "commander")
    (dest / "stroker" / "actor.msgpack").write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot read actor parameters"):
        policy.load_stroker(dest / "stroker")


def test_one_trainers_run_exports_on_its_own(runs, pair, tmp_path, capsys):
    commander, _ = pair
    assert policy_cli.main(["export", str(runs / "commander"), str(tmp_path / "c")]) == 0
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["actor.msgpack",
                                                                  "config.json"]
    exported = policy.load_commander(tmp_path / "c")
    for a, b in zip(jax.tree.leaves(commander.actor_params),
                    jax.tree.leaves(exported.actor_params), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # A trainer's directory under another name is a one-line error, not a guess of its kind.
    shutil.copytree(runs / "stroker", tmp_path / "renamed")
    assert policy_cli.main(["export", str(tmp_path / "renamed"), str(tmp_path / "s")]) == 2
    assert "neither a pair" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_a_run_keeps_its_best_validated_actor(pair, tmp_path):
    _, stroker = pair
    scaled = lambda k: jax.tree.map(lambda x: k * x, stroker.actor_params)  # noqa: E731
    best = driver.BestActor(tmp_path / "best", stroker.config, "eval/tip_error_mm")
    kept = [best.offer(step, {"eval/tip_error_mm": value}, scaled(step))
            for step, value in ((1, 3.0), (2, 2.0), (3, 2.5), (4, float("nan")))]
    assert kept == [True, True, False, False]
    loaded = policy.load_stroker(tmp_path / "best")
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6),
                 loaded.actor_params, scaled(2))
    again = driver.BestActor(tmp_path / "best", stroker.config, "eval/tip_error_mm")
    assert again.value == 2.0 and not again.offer(5, {"eval/tip_error_mm": 2.1}, scaled(5))
    with pytest.raises(ValueError, match="no metric"):
        again.offer(6, {"eval/other": 1.0}, scaled(6))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best"]


def test_pretrained_resolves_to_the_shipped_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(policy, "PRETRAINED", tmp_path / "shipped")
    (tmp_path / "shipped").mkdir()
    assert policy.resolve_checkpoint("pretrained") == tmp_path / "shipped"
    assert policy.resolve_checkpoint(Path("pretrained")) == tmp_path / "shipped"
    assert policy.resolve_checkpoint("runs/x") == Path("runs/x")
    monkeypatch.setattr(policy, "PRETRAINED", tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="no pretrained models"):
        policy.resolve_checkpoint("pretrained")
    (tmp_path / "pretrained").mkdir()  # a folder of that name here wins
    assert policy.resolve_checkpoint("pretrained") == Path("pretrained")
    shipped = tmp_path / "checkpoints"
    monkeypatch.setattr(policy, "PRETRAINED", shipped / "pretrained")
    (shipped / "ego").mkdir(parents=True)  # another shipped pair, beside the pretrained one
    assert policy.resolve_checkpoint("ego") == shipped / "ego"
    assert policy.resolve_checkpoint("paper") == Path("paper")  # not shipped: as given


def test_load_errors_are_one_line(runs, tmp_path):
    cases = {}
    cases["missing"] = tmp_path / "nothing"
    empty = tmp_path / "empty"
    (empty / "commander").mkdir(parents=True)
    cases["no config"] = empty
    no_steps = tmp_path / "no_steps"
    shutil.copytree(runs, no_steps)
    for step in (no_steps / "commander").iterdir():
        if step.name.isdigit():
            shutil.rmtree(step)
    cases["no checkpoint"] = no_steps
    swapped = tmp_path / "swapped"
    swapped.mkdir()
    shutil.copytree(runs / "stroker", swapped / "commander")
    shutil.copytree(runs / "stroker", swapped / "stroker")
    cases["wrong kind"] = swapped
    corrupt = tmp_path / "corrupt"
    shutil.copytree(runs, corrupt)
    for f in (corrupt / "commander").glob("*/state/ocdbt.process_0/d/*"):
        f.write_bytes(b"garbage")
    cases["corrupt"] = corrupt
    expected = {
        "missing": "no checkpoint directory",
        "no config": "cannot read",
        "no checkpoint": "no checkpoint in",
        "wrong kind": "is not a commander run config",
        "corrupt": "cannot read checkpoint step",
    }
    for name, path in cases.items():
        with pytest.raises(CheckpointError, match=expected[name]) as error:
            policy.load_pair(path)
        assert "\n" not in str(error.value), name


def test_other_canvases_and_robots_are_rejected(runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs, run)
    for kind, other in [("commander", {"canvas_px": 21, "metres_per_px": 0.01}),
                        ("stroker", {"half_size_px": 4.0})]:
        path = run / kind / "config.json"
        original = path.read_text()
        saved = json.loads(original)
        saved["env"]["geometry"] |= other
        path.write_text(json.dumps(saved))
        with pytest.raises(CheckpointError, match="not this build's ddhrl.core.geometry.GEOMETRY"):
            policy.load_pair(run)
        path.write_text(original)
    # A different arm: the forearm 3 cm shorter than the UR5e's.
    other = tmp_path / "other_arm.xml"
    other.write_text(XML_PATH.read_text().replace('pos="-0.3922 0 0"', 'pos="-0.3622 0 0"'))
    saved = json.loads((run / "stroker" / "config.json").read_text())
    saved["env"]["xml_path"] = str(other)
    (run / "stroker" / "config.json").write_text(json.dumps(saved))
    with pytest.raises(CheckpointError, match="is not the UR5e its spec models"):
        policy.load_pair(run)


def test_a_run_copied_from_another_checkout_finds_its_scene_here(runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs, run)
    saved = json.loads((run / "stroker" / "config.json").read_text())
    saved["env"]["xml_path"] = "/elsewhere/xml/ur5e_pen.xml"
    (run / "stroker" / "config.json").write_text(json.dumps(saved))
    _, stroker = policy.load_pair(run)
    assert stroker.config.env.xml_path is None  # the arm's own: exports load anywhere


# ----------------------------------------------------------------------------- rollout


def test_draw_trace_unites_a_dense_trace_into_one_line():
    blank = jnp.zeros((16, 16))
    p0, p1 = jnp.array([3.0, 4.0]), jnp.array([12.0, 9.0])
    points = p0 + jnp.linspace(0.0, 1.0, 40)[:, None] * (p1 - p0)
    line = rollout.draw_trace(blank, points, jnp.ones(40), width=1.5)
    np.testing.assert_allclose(line, canvas.draw_segment(blank, p0, p1, 1.0, 1.5), atol=1e-5)
    # Only pieces with both ends on the paper are ink: the first half of the trace.
    half = rollout.draw_trace(blank, points, (jnp.arange(40) < 20).astype(jnp.float32), 1.5)
    middle = points[19]
    np.testing.assert_allclose(half, canvas.draw_segment(blank, p0, middle, 1.0, 1.5), atol=1e-5)
    light = rollout.draw_trace(blank, points, jnp.ones(40), width=1.5, ink=0.5)
    np.testing.assert_allclose(light, 0.5 * line, atol=1e-6)


def test_sync_moves_the_commanders_pen_to_the_reached_tip(pair, targets):
    commander, stroker = pair
    config = rollout.RolloutConfig(sim="kinematic", stop_on_unsafe=False)
    deployment = rollout.make_rollout(commander, stroker, config)
    out = deployment.sketch(commander, stroker, targets)
    n = len(targets)
    assert out.imaginary.shape == out.real.shape == (n, 42, 42)
    assert out.joints.shape == (n, STROKES + 1, 6)
    assert out.tip_trace.shape == (n, STROKES, SUBSTEPS, 3)
    np.testing.assert_allclose(out.joints[:, 0], np.tile(UR5E.initial_poses[4], (n, 1)), atol=1e-6)
    # The start pose's tip is over the canvas centre, where the Commander's pen starts.
    np.testing.assert_allclose(out.pen[:, 0], 21.0, atol=0.01)
    np.testing.assert_allclose(out.pen[:, 1:], jnp.clip(out.reached, 0.0, 42.0), atol=1e-5)
    # The reached tip is the last tip of the recorded trace, in canvas pixels.
    np.testing.assert_allclose(
        out.reached, UR5E.world_to_canvas(out.tip_trace[:, :, -1, :2], 42, 0.005), atol=1e-4
    )
    # The imaginary canvas is the ink of the tip the robot tracks by forward kinematics of its
    # joints; in kinematic mode that is the real pen, so the two canvases are one.
    np.testing.assert_allclose(out.imaginary, out.real, atol=1e-5)
    assert set(out.errors) == {*rollout.ERROR_KEYS, "drift_mm"}
    assert bool(jnp.all(out.executed == 1.0))


def test_canvases_by_stroke_end_on_the_sketch_they_replay(pair, targets):
    """What the studio shows stroke by stroke: the real canvases are the rollout's ink stroke
    after stroke; without sync the imaginary ones are the Commander's canvas exactly."""
    commander, stroker = pair
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="kinematic", stop_on_unsafe=False))
    for sync in (True, False):
        out = jax.device_get(deployment.sketch(commander, stroker, targets, sync=sync))
        one = jax.tree.map(lambda x: x[0], out)
        imaginary, real = video.canvases_by_stroke(
            deployment.stroker_env.config, one.tip_trace, one.tip_contact, one.executed,
            one.pen, one.pen_down, line_width=commander.config.env.pen_width)
        assert imaginary.shape == real.shape == (STROKES, 42, 42)
        np.testing.assert_allclose(real[-1], one.real, atol=1e-5)
        assert np.all(np.diff(real.sum(axis=(1, 2))) >= -1e-4)  # ink only ever added
        if not sync:
            np.testing.assert_allclose(imaginary[-1], one.imaginary, atol=1e-5)


def test_the_imaginary_canvas_is_drawn_with_the_tool_the_robot_holds(pair, targets):
    """A thick, light tool: with sync the robot's canvas is the paper's (kinematic: the tracked
    tip is the real one); without, the commanded segments are drawn with that tool too."""
    commander, stroker = pair
    tool = conditions.DrawingCondition("thick", line_width=2.5, ink=0.6)
    config = rollout.RolloutConfig(sim="kinematic", stop_on_unsafe=False)
    deployment = rollout.make_rollout(commander, stroker, config)
    out = deployment.sketch(commander, stroker, targets[:2], tool)
    np.testing.assert_allclose(out.imaginary, out.real, atol=1e-5)
    plain = deployment.sketch(commander, stroker, targets[:2], tool, sync=False)
    segments = jax.vmap(lambda p, d: canvas.render_segments(p[:-1], p[1:], d * 0.6, (42, 42),
                                                             2.5))(plain.pen, plain.pen_down)
    np.testing.assert_allclose(plain.imaginary, segments, atol=1e-5)


def test_sync_inks_a_landing_stroke_only_where_the_pen_is_down(pair, targets):
    """The Commander always draws (pen down, 3 px right); the arm lowers its lifted pen, which
    lands part of the way along the first stroke: the synced canvas is the real one, without
    the start of that stroke, which a canvas of segments would ink."""
    commander, stroker = pair
    drawing = _constant(commander, [0.9, 0.6, 0.0])
    pressing = _driving(stroker, joint=1, action=0.35)
    config = rollout.RolloutConfig(sim="kinematic", stop_on_unsafe=False)
    deployment = rollout.make_rollout(drawing, pressing, config)
    out = deployment.sketch(drawing, pressing, targets[:1])
    assert bool(jnp.all(out.pen_down == 1.0))
    np.testing.assert_allclose(out.imaginary, out.real, atol=1e-5)
    segments = canvas.render_segments(out.pen[0, :-1], out.pen[0, 1:], out.pen_down[0],
                                      (42, 42), commander.config.env.pen_width)
    landed = float(jnp.sum(out.imaginary))
    assert 1.0 < landed < float(jnp.sum(segments)) - 1.0
    assert float(out.tip_contact[0, 0, 0]) == 0.0 and float(out.tip_contact[0, 0, -1]) == 1.0


def test_without_sync_the_commander_draws_as_if_alone(pair, targets):
    commander, stroker = pair
    config = rollout.RolloutConfig(sim="kinematic", stop_on_unsafe=False)
    deployment = rollout.make_rollout(commander, stroker, config)
    out = deployment.sketch(commander, stroker, targets, sync=False)
    sketcher = commander_env.make_sketcher(deployment.commander_env, commander.networks.actor)
    alone, scores = sketcher(commander.actor_params, jnp.asarray(targets))
    np.testing.assert_allclose(out.imaginary, alone, atol=1e-6)
    np.testing.assert_allclose(out.rel_l2_imaginary, scores["rel_l2"], atol=1e-6)
    np.testing.assert_allclose(out.pen[:, 1:], out.commanded, atol=1e-6)
    drift = 1000 * 0.005 * jnp.linalg.norm(out.commanded - out.reached, axis=-1)
    np.testing.assert_allclose(out.errors["drift_mm"], drift, rtol=1e-4, atol=1e-3)


@pytest.mark.slow
def test_a_refined_plan_is_drawn_as_planned_and_never_worse(pair, targets):
    commander, stroker = pair
    plain = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="kinematic", stop_on_unsafe=False))
    steps = refine.RefineConfig(steps=20)
    refined = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="kinematic", stop_on_unsafe=False, refine=steps))
    before = plain.sketch(commander, stroker, targets, sync=False)
    after = refined.sketch(commander, stroker, targets, sync=False)
    assert np.all(np.asarray(after.rel_l2_imaginary) <= np.asarray(before.rel_l2_imaginary) + 1e-5)
    # Without sync the pen follows the plan exactly: the imaginary canvas is the refined plan's.
    cfg = commander.config.env
    env = refined.commander_env
    for i, target in enumerate(jnp.asarray(targets)):
        pen = before.pen[i, 0]
        _, plan = commander_env.play_episode(env, commander.networks.actor,
                                             commander.actor_params, target, pen)
        planned, ends, _ = refine.draw_plan(cfg, pen, refine.refine_plan(cfg, steps, target, pen,
                                                                         plan))
        np.testing.assert_allclose(after.imaginary[i], planned, atol=1e-4)
        np.testing.assert_allclose(after.commanded[i], ends[:STROKES], atol=1e-4)
    # With sync it still tracks the plan's end points from the reached tips.
    synced = refined.sketch(commander, stroker, targets, sync=True)
    assert np.all(np.isfinite(np.asarray(synced.rel_l2_real)))


def test_an_unsafe_stroke_is_a_protective_stop(pair, targets):
    commander, stroker = pair
    diving = _driving(stroker, joint=1, action=0.99)  # shoulder down: the pen into the table
    deployment = rollout.make_rollout(commander, diving, rollout.RolloutConfig(sim="kinematic"))
    out = deployment.sketch(commander, diving, targets)
    np.testing.assert_array_equal(out.executed, np.array([[1.0, 0, 0, 0]] * len(targets)))
    assert bool(jnp.all(out.errors["unsafe"][:, 0] == 1.0))
    np.testing.assert_allclose(out.joints[:, 2:], out.joints[:, 1:2].repeat(STROKES - 1, 1))
    np.testing.assert_allclose(out.pen[:, 2:], out.pen[:, 1:2].repeat(STROKES - 1, 1))
    assert float(out.tip_contact[:, 1:].sum()) == 0.0


# MJX on a CPU takes a minute here (native MuJoCo seconds): it runs with the slow tests, and
# tests/test_native.py checks MJX strokes against native ones in the quick ones.
@pytest.mark.parametrize("sim", [pytest.param("mjx", marks=pytest.mark.slow), "mujoco"])
def test_physics_rollout_draws_on_a_raised_compliant_surface(pair, targets, sim):
    commander, stroker = pair
    pressing = _driving(stroker, joint=1, action=0.35)  # lowers the pen ~1 cm a stroke
    condition = conditions.DrawingCondition(
        "test", pen_stiffness=300.0, contact_friction=0.5, contact_timeconst=0.01,
        surface_height=0.003, line_width=2.0, ink=0.9,
    )
    config = rollout.RolloutConfig(sim=sim, strokes=3, n_substeps=25, stop_on_unsafe=False)
    deployment = rollout.make_rollout(commander, pressing, config)
    out = deployment.sketch(commander, pressing, targets[:1], condition)
    tips_z = np.asarray(out.tip_trace[..., 2])
    assert np.all(np.isfinite(tips_z))
    # Pressed down, the pen comes to rest on the raised surface (MuJoCo's soft contact lets
    # it sink a little); on the unraised one the same strokes end below z = 0.
    resting = np.asarray(out.tip_contact[..., -1]) > 0.5
    assert resting.any()
    assert np.all(tips_z[..., -1][resting] > 0.003 - 1.5e-3)
    assert float(out.real.max()) > 0.5
    # A stroke's 0.2 s in fewer, longer physics steps: the scene's timestep is overridden.
    assert deployment.stroker_env.mj_model.opt.timestep == pytest.approx(0.002)
    coarse = rollout.make_rollout(commander, pressing, dataclasses.replace(
        config, physics={"timestep": 0.004, "integrator": "implicitfast"}))
    assert coarse.stroker_env.mj_model.opt.timestep == pytest.approx(0.004)
    assert coarse.stroker_env.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert deployment.stroker_env.mj_model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert coarse.stroker_env.config.physics.solver_loop == pressing.config.env.physics.solver_loop
    with pytest.raises(ValueError, match="RolloutConfig.physics: timestep"):
        rollout.RolloutConfig(physics={"timestep": 0.0})
    with pytest.raises(ValueError, match="RolloutConfig.physics: integrator"):
        rollout.RolloutConfig(physics={"integrator": "verlet"})
    with pytest.raises(ValueError, match="no PhysicsOptions field substeps"):
        rollout.RolloutConfig(physics={"substeps": 50})


def test_conditions_presets_and_validation(pair):
    assert set(conditions.CONDITIONS) == {"sim", "marker_whiteboard", "ballpoint_a4",
                                          "crayon_paper"}
    assert not conditions.get("sim").changes_physics
    model = mujoco.MjModel.from_xml_path(str(XML_PATH))
    before = conditions.physics_summary(model)
    conditions.apply_to_model(model, conditions.get("sim"))
    assert conditions.physics_summary(model) == before
    for name in ("marker_whiteboard", "ballpoint_a4", "crayon_paper"):
        assert conditions.get(name).changes_physics
    crayon = conditions.get("crayon_paper")
    conditions.apply_to_model(model, crayon)
    assert conditions.physics_summary(model) == pytest.approx({
        "pen_stiffness": crayon.pen_stiffness, "contact_friction": crayon.contact_friction,
        "contact_timeconst": crayon.contact_timeconst,
        "surface_height": before["surface_height"] + crayon.surface_height,
    })
    with pytest.raises(ValueError, match="unknown drawing condition"):
        conditions.get("chalk")
    with pytest.raises(ValueError, match="contact_timeconst"):
        conditions.DrawingCondition(contact_timeconst=0.001)
    kinematic = rollout.make_rollout(*pair, rollout.RolloutConfig(sim="kinematic"))
    with pytest.raises(ValueError, match="physics mode"):
        kinematic.setting(crayon)


@pytest.mark.parametrize("name", ["marker_whiteboard", "crayon_paper"])
def test_a_condition_as_arrays_is_the_condition_compiled_in(name):
    # The rollout gives MJX a condition's scene fields as arrays; the model must be the one
    # MJX builds from the MuJoCo model with the condition set (nothing derived left stale).
    condition = conditions.get(name)
    env = StrokerEnv(dataclasses.replace(_stroker_config().env, mode="physics"))
    as_arrays = env.with_scene(conditions.scene_fields(env.mj_model, condition)).mjx_model
    conditions.apply_to_model(env.mj_model, condition)
    compiled_in = mjx.put_model(env.mj_model, impl=env.config.physics.impl)
    leaves, tree = jax.tree.flatten(as_arrays)
    expected, expected_tree = jax.tree.flatten(compiled_in)
    assert tree == expected_tree
    for got, want in zip(leaves, expected, strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert not np.array_equal(as_arrays.geom_friction, env.mjx_model.geom_friction)


# ----------------------------------------------------------------------------- CLIs


def test_a_deployer_measures_every_condition_and_sync_with_one_compile(pair, targets, tmp_path):
    deployer = deploy.Deployer(pair, rollout.RolloutConfig(sim="kinematic"))
    synced = deployer.evaluate(targets, sync=True)
    unsynced = deployer.evaluate(targets, sync=False)
    assert len(deployer._compiled) == 1  # one per batch shape, whatever the setting
    assert synced.metrics["sync"] and not unsynced.metrics["sync"]
    assert synced.metrics["n_targets"] == len(targets) == len(synced.sketches.real)
    np.testing.assert_allclose(synced.metrics["rel_l2_real"],
                               synced.sketches.rel_l2_real.mean(), rtol=1e-6)
    np.testing.assert_allclose(synced.per_target["rel_l2_imaginary"],
                               synced.sketches.rel_l2_imaginary)
    assert synced.grid().size[1] > 3 * 42  # three rows of canvases
    out = deploy.save(synced, tmp_path / "eval", extra={"note": "x"})
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["note"] == "x" and saved["rel_l2_real"] == synced.metrics["rel_l2_real"]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not an evaluation's"):
        deploy.save(synced, tmp_path / "other")
    with pytest.raises(ValueError, match="shape"):
        deployer.evaluate(np.zeros((2, 40, 40), np.float32))


def test_eval_cli_writes_metrics_images_and_video(runs, tmp_path):
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "ddhrl.eval", "--ckpt", str(runs), "--targets", "builtin:test",
           "--limit", "2", "--substeps", str(SUBSTEPS), "--condition", "ballpoint_a4",
           "--video"]
    checkpoint = sorted(runs.rglob("*"))
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    # By default under runs/eval/<checkpoint's name>/<settings>, never inside the checkpoint.
    settings = f"builtin-test_ballpoint_a4_sync_{default_sim()}_substeps{SUBSTEPS}_limit2"
    out = tmp_path / "runs" / "eval" / runs.name / settings
    assert sorted(runs.rglob("*")) == checkpoint
    metrics = json.loads((out / "metrics.json").read_text())
    for key in ("n_targets", "l2_blank", "l2_imaginary", "l2_real", "rel_l2_imaginary",
                "rel_l2_real", "rel_l2_blur_imaginary", "rel_l2_blur_real",
                "chamfer_px_imaginary", "chamfer_px_real", "pos_error_mm", "angle_error_deg",
                "euler_error_deg", "sync", "condition", "sketches_per_s", "device"):
        assert key in metrics, key
    assert metrics["n_targets"] == 2 and metrics["sync"] is True
    assert metrics["condition"] == "ballpoint_a4" and metrics["sim"] == default_sim()
    assert metrics["strokes"] == STROKES and metrics["substeps"] == SUBSTEPS
    assert metrics["l2_blank"] > 0 and metrics["sketches_per_s"] > 0
    rows = (out / "per_target.csv").read_text().splitlines()
    assert len(rows) == 3
    per_target = [dict(zip(rows[0].split(","), r.split(","), strict=True)) for r in rows[1:]]
    rel = np.mean([float(r["rel_l2_real"]) for r in per_target])
    assert rel == pytest.approx(metrics["rel_l2_real"], rel=1e-4)
    for name in ("sketches.png", "targets/0000.png", "targets/0001.png", "video.gif"):
        assert (out / name).stat().st_size > 0, name
    import imageio.v3 as iio

    # Frames: the arm (320 x 240) beside the Commander's canvas (240 x 240).
    frames = iio.imread(out / "video.gif")
    assert frames.shape[1:] == (240, 560, 3)
    assert frames[0, :, :320].std() > 20  # the scene, not a blank render


def test_eval_cli_exit_code_2_on_bad_input(runs, tmp_path, capsys):
    corrupt = tmp_path / "corrupt"
    shutil.copytree(runs, corrupt)
    for f in (corrupt / "stroker").glob("*/state/ocdbt.process_0/d/*"):
        f.write_bytes(b"garbage")
    bad = {
        "missing": ["--ckpt", str(tmp_path / "none"), "--targets", "builtin:test"],
        "corrupt": ["--ckpt", str(corrupt), "--targets", "builtin:test"],
        "targets": ["--ckpt", str(runs), "--targets", str(tmp_path / "no_such.npz")],
    }
    a_file = tmp_path / "a_file"
    a_file.write_text("mine")
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine")
    bad["out is a file"] = ["--ckpt", str(runs), "--targets", "builtin:test", "--out", str(a_file)]
    bad["out holds other files"] = ["--ckpt", str(runs), "--targets", "builtin:test", "--out",
                                    str(theirs)]
    for name, argv in bad.items():
        assert eval_cli.main(argv) == 2, name
        err = capsys.readouterr().err.strip()
        assert err.startswith("eval: ") and "\n" not in err, (name, err)
    assert a_file.read_text() == "mine" and (theirs / "notes.txt").read_text() == "mine"


@pytest.mark.slow
def test_eval_counts_what_it_did_not_sketch(runs, tmp_path, capsys):
    folder = tmp_path / "targets"
    folder.mkdir()
    np.save(folder / "two.npy", np.stack([np.zeros(784), np.full(784, 255)]).astype(np.uint8))
    (folder / "readme.txt").write_text("not a drawing")
    assert eval_cli.main(["--ckpt", str(runs), "--targets", str(folder), "--sim", "kinematic",
                          "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err
    assert "dropped 1 empty drawings" in err
    assert "skipped 1 files of" in err and "(readme.txt)" in err
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert (metrics["n_targets"], metrics["targets_dropped"],
            metrics["targets_skipped_files"]) == (1, 1, 1)
    # The file says how to make it again.
    assert metrics["command"] == (f"python -m ddhrl.eval --ckpt {runs} --targets {folder} "
                                  f"--sim kinematic --out {tmp_path / 'out'}")
    assert metrics["commit"] and metrics["commit"] != "unknown"


@pytest.mark.slow
def test_eval_replaces_its_own_earlier_output_whole(runs, tmp_path):
    out = tmp_path / "eval"
    common = ["--ckpt", str(runs), "--targets", "builtin:test", "--sim", "kinematic",
              "--out", str(out)]
    assert eval_cli.main([*common, "--limit", "3"]) == 0
    assert len(list((out / "targets").glob("*.png"))) == 3
    assert eval_cli.main([*common, "--limit", "2"]) == 0
    assert len(list((out / "targets").glob("*.png"))) == 2  # no stale third target
    assert json.loads((out / "metrics.json").read_text())["n_targets"] == 2
    assert [p.name for p in tmp_path.iterdir()] == ["eval"]  # no staging folder left behind


@pytest.mark.slow
def test_demo_sketches_with_an_existing_checkpoint(runs, tmp_path, capsys):
    from ddhrl.cli import demo

    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--ckpt", str(runs), "--sketches", "2", "--kinematic",
                      "--no-video"]) == 0
    assert (out / "builtin_targets.png").is_file()
    metrics = json.loads((out / "sketch" / "metrics.json").read_text())
    assert metrics["n_targets"] == 2 and metrics["sim"] == "kinematic"
    assert (out / "sketch" / "sketches.png").is_file()


def test_figures_from_a_run(runs, tmp_path, monkeypatch):
    from experiments.paper import figures

    out = tmp_path / "figures"
    assert figures.main(["--ckpt", str(runs), "--out", str(out), "--only", "4,5"]) == 0
    assert (out / "fig4_training.png").is_file()
    assert (out / "fig5_sketches_over_training.png").is_file()
    results = json.loads((out / "results.json").read_text())
    assert np.isfinite(results["fig4"]["eval/rel_l2"])
    assert np.isfinite(results["fig4"]["eval/tip_error_mm"])
    assert set(figures.FIG9_CONDITIONS) <= set(conditions.CONDITIONS)
    # Figure 9's evaluations through ddhrl.eval: kinematic (so only the "sim" condition) and on
    # builtin targets here.
    monkeypatch.setattr(figures, "FIG9_TARGETS", "builtin:test")
    monkeypatch.setattr(figures, "FIG9_CONDITIONS", ("sim",))
    assert figures.main(["--ckpt", str(runs), "--out", str(out), "--only", "9", "--limit", "2",
                         "--sim", "kinematic"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert list(results["fig9"]) == ["sim", "sim no sync"]
    assert (out / "fig9_conditions.png").is_file()
    assert "no sync" in (out / "results.md").read_text()
    assert figures.main(["--ckpt", str(tmp_path / "none"), "--out", str(out)]) == 2


@pytest.mark.slow
def test_a_refined_plan_inked_as_the_arm_inks_is_the_sketch_the_arm_draws():
    """The shipped pair's arm lands its pen late on a pen-down stroke after a pen-up one; with
    the measured timing the refined plan's own canvas is close to what the arm draws of it."""
    pair = policy.load_pair("pretrained")
    config = rollout.RolloutConfig(sim="kinematic", refine=refine.RefineConfig(steps=20))
    timed = deploy.with_ink_timing(pair, config, limit=4)
    landing, lifting = timed.refine.landing, timed.refine.lifting
    assert 0.5 < landing < 0.99 and 0.0 < lifting < 0.5, (landing, lifting)
    targets = data.load("builtin:test", limit=3, seed=1).images
    env = pair.commander.config.env

    def model_gap(deployed: rollout.RolloutConfig) -> float:
        """Mean |the plan's canvas as its refinement drew it - the real canvas|, no sync."""
        out = rollout.make_rollout(*pair, deployed).sketch(*pair, targets, sync=False)
        modelled = [refine.draw_plan(env, out.pen[i, 0], plan_actions(out, i, env), None,
                                     deployed.refine.landing, deployed.refine.lifting)[0]
                    for i in range(len(targets))]
        return float(np.mean(np.abs(np.asarray(modelled) - np.asarray(out.real))))

    whole, timed_gap = model_gap(config), model_gap(timed)
    assert timed_gap < 0.7 * whole, (timed_gap, whole)


def plan_actions(out: rollout.Sketches, i: int, env) -> jnp.ndarray:
    """The policy actions that move the pen along ``out``'s commanded ends with its pen-down
    flags (without sync the pen follows the plan exactly)."""
    starts = jnp.concatenate([out.pen[i, :1], out.commanded[i, :-1]])
    offset = (out.commanded[i] - starts) / env.half_size
    return jnp.stack([jnp.where(out.pen_down[i] > 0.5, 0.5, -0.5), offset[:, 0],
                      -offset[:, 1]], axis=-1)


def test_the_solver_loop_and_unroll_reach_the_stroker_and_bad_ones_are_refused():
    from ddhrl.stroker.config import PhysicsOptions

    pair = policy.load_pair("pretrained")
    fixed = rollout.make_rollout(*pair, rollout.RolloutConfig(
        sim="mjx", physics={"solver_loop": "fixed"}))
    assert fixed.stroker_env.config.physics.solver_loop == "fixed"
    default = rollout.make_rollout(*pair, rollout.RolloutConfig(sim="mjx"))
    assert default.stroker_env.config.physics.solver_loop == "while"
    assert default.stroker_env.config.physics.substep_unroll == 1
    unrolled = rollout.make_rollout(*pair, rollout.RolloutConfig(
        sim="mjx", physics={"substep_unroll": 4}))
    assert unrolled.stroker_env.config.physics.substep_unroll == 4
    with pytest.raises(ValueError, match="solver_loop"):
        rollout.RolloutConfig(physics={"solver_loop": "for"})
    with pytest.raises(ValueError, match="solver_loop"):
        PhysicsOptions(solver_loop="for")
    with pytest.raises(ValueError, match="substep_unroll"):
        rollout.RolloutConfig(physics={"substep_unroll": 0})
    with pytest.raises(ValueError, match="substep_unroll"):
        PhysicsOptions(substep_unroll=0)


def test_a_condition_is_named_or_given_whole(pair, targets):
    deployer = deploy.Deployer(pair, rollout.RolloutConfig(sim="kinematic", strokes=4))
    named = deployer.evaluate(targets, condition="sim").metrics
    given = deployer.evaluate(targets, condition=conditions.get("sim")).metrics
    assert given["condition"] == conditions.get("sim").description
    apart = ("condition", "sketches_per_s")  # the label, and a timing
    assert {k: v for k, v in given.items() if k not in apart} == {
        k: v for k, v in named.items() if k not in apart}


def test_the_condition_probe_changes_one_field_at_a_time():
    variants = condition_probe.variants("marker_whiteboard")
    whole = conditions.get("marker_whiteboard")
    assert variants.pop("marker_whiteboard") == whole
    assert len(variants) == len(condition_probe.PHYSICS_FIELDS)  # it changes all four
    scene = conditions.get("sim")
    for label, variant in variants.items():
        changed = [f for f in condition_probe.PHYSICS_FIELDS
                   if getattr(variant, f) != getattr(scene, f)]
        assert len(changed) == 1 and label.startswith(f"only {changed[0]}=")
        assert getattr(variant, changed[0]) == getattr(whole, changed[0])
