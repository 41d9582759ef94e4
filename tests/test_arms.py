"""Any arm is a Stroker: the Franka Panda beside the UR5e through the configs, the checkpoints,
the deployment and the export (the scenes themselves: tests/test_scene.py)."""

from __future__ import annotations

import dataclasses
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.cli import eval as eval_cli
from ddhrl.cli import export, train_stroker
from ddhrl.core.checkpoint import CheckpointError, from_jsonable, to_jsonable
from ddhrl.deploy import policy, rollout, trajectory
from ddhrl.recipes import registry
from ddhrl.sac.networks import init_params, make_networks
from ddhrl.stroker import networks as stroker_networks
from ddhrl.stroker.config import PRESETS, StrokerConfig, StrokerTrainConfig

pytestmark = pytest.mark.xdist_group("pretrained")
STROKES = 12


def test_a_config_s_sizes_follow_its_arm_s_joints():
    for name, n in (("ur5e", 6), ("panda", 7)):
        config = StrokerConfig(robot=name, kinematic_features=True)
        assert config.joint_count == config.action_size == n
        assert config.observation_size == n + 3 + 15 and config.goal_slice == slice(n, n + 3)
        assert config.scene_path.name == f"{name}_pen.xml"
        assert config.pen_angles == config.arm.preferred_pen_angles
    with pytest.raises(ValueError, match="unknown robot 'kuka'"):
        StrokerConfig(robot="kuka")


def test_a_run_saved_before_arms_had_names_is_the_ur5e_s():
    saved = to_jsonable(PRESETS["tiny"])
    del saved["env"]["robot"]
    assert from_jsonable(StrokerTrainConfig, saved) == PRESETS["tiny"]
    for name in ("pretrained", "ego", "paper"):
        stroker = policy.resolve_checkpoint(name) / "stroker"
        assert "robot" not in (stroker / "config.json").read_text()
        assert policy.read_config(stroker, StrokerTrainConfig, "stroker").env.robot == "ur5e"
    # Trained since: it names its arm.
    stroker = policy.resolve_checkpoint("scratch") / "stroker"
    assert json.loads((stroker / "config.json").read_text())["env"]["robot"] == "ur5e"


def test_robot_picks_the_arm_of_every_trainer_preset_and_stroker_recipe():
    for preset in PRESETS:
        args = train_stroker.parse_args(["--preset", preset, "--robot", "panda"])
        assert train_stroker.build_config(args).env.robot == "panda"
    assert train_stroker.build_config(train_stroker.parse_args([])).env.robot == "ur5e"
    assert registry.recipe_config("scratchcpu", robot="panda").env.robot == "panda"
    with pytest.raises(ValueError, match="--robot is for Stroker recipes"):
        registry.recipe_config("ego", robot="panda")


def test_a_pair_without_a_panda_stroker_says_so_in_one_line(tmp_path, capsys):
    args = ["--ckpt", "paper", "--robot", "panda", "--targets", "builtin:test"]
    assert eval_cli.main([*args, "--out", str(tmp_path / "eval")]) == 2
    assert export.main([*args, "--format", "csv", "--out", str(tmp_path / "a.csv")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert [line.split(":")[0] for line in lines] == ["eval", "export"]
    assert all("has no panda Stroker" in line and line.endswith("--ckpt pretrained or scratch "
                                                                  "ships one") for line in lines)
    assert not any(tmp_path.iterdir())


def test_the_pretrained_pair_deploys_the_one_shipped_panda_stroker(tmp_path):
    ckpt = policy.resolve_checkpoint("pretrained")
    shipped = policy.resolve_checkpoint("scratch") / "stroker_panda"
    assert policy.stroker_dir(ckpt, "panda") == shipped  # referenced, not copied
    assert not (ckpt / "stroker_panda").exists()
    assert "strokers.json" in (ckpt / "MODEL_CARD.md").read_text()
    commander, stroker = policy.load_pair("pretrained", "panda")
    assert stroker.config == policy.load_stroker(shipped).config
    assert commander.config == policy.load_commander(ckpt / "commander").config
    targets = data.load("builtin:test", size=commander.config.env.size, limit=1).images
    config = rollout.RolloutConfig(sim="kinematic", strokes=2)
    sketches = rollout.make_rollout(commander, stroker, config).sketch(commander, stroker,
                                                                       targets)
    assert sketches.executed.shape == (1, 2) and np.isfinite(sketches.rel_l2_real).all()
    # Asked for its own arm, the pair keeps its own Stroker.
    assert policy.stroker_dir(ckpt, "ur5e") == ckpt / "stroker"


def test_a_pair_s_stroker_references_are_checked_and_name_the_pairs_that_ship_an_arm(
        tmp_path, monkeypatch):
    shelf = tmp_path / "checkpoints"
    pair = shelf / "pretrained"
    shutil.copytree(policy.resolve_checkpoint("pretrained") / "commander", pair / "commander")
    monkeypatch.setattr(policy, "PRETRAINED", pair)
    with pytest.raises(CheckpointError, match=r"has no panda Stroker .*; no shipped pair has one$"):
        policy.stroker_dir(pair, "panda")
    for entries, error in (("[", "cannot read"), ('["panda"]', "not an object"),
                           ('{"kuka": "x"}', "'kuka' is not an arm"),
                           ('{"panda": "/abs"}', "is not a folder relative to"),
                           ('{"panda": "../none"}', "no Stroker at")):
        (pair / "strokers.json").write_text(entries)
        with pytest.raises(CheckpointError, match=error):
            policy.stroker_dir(pair, "panda")


@pytest.fixture(scope="module")
def panda_pair(tmp_path_factory):
    """The shipped Commander beside a Panda Stroker of the shipped recipe whose residual is
    zero (the actor's parameters are): the inverse-kinematics step alone."""
    pair = tmp_path_factory.mktemp("panda") / "pair"
    shutil.copytree(policy.resolve_checkpoint("pretrained") / "commander", pair / "commander")
    residual = PRESETS["residual"]
    config = dataclasses.replace(residual, env=dataclasses.replace(residual.env, robot="panda"))
    networks = make_networks((config.env.observation_size,), config.env.action_size, config.sac,
                             action_head=stroker_networks.action_head(config.env))
    actor, _ = init_params(networks, jax.random.PRNGKey(0))
    zero = jax.tree.map(jnp.zeros_like, actor)
    policy.export_policy(policy.Policy(config, networks, zero), pair / "stroker_panda")
    return pair


def test_the_pair_s_stroker_of_the_asked_arm_is_loaded(panda_pair):
    commander, stroker = policy.load_pair(panda_pair, "panda")
    assert stroker.config.env.robot == "panda" and stroker.networks.action_size == 7
    assert commander.config == policy.load_pair("pretrained").commander.config
    with pytest.raises(CheckpointError, match="has no ur5e Stroker"):
        policy.load_pair(panda_pair, "ur5e")


@pytest.fixture(scope="module")
def panda_path(panda_pair):
    commander, stroker = policy.load_pair(panda_pair, "panda")
    targets = data.load("builtin:test", size=commander.config.env.size, limit=1).images
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="mujoco", strokes=STROKES))
    sketches = deployment.sketch(commander, stroker, targets)
    return deployment.stroker_env, trajectory.from_sketches(sketches, 0, deployment.stroker_env)


def test_the_panda_s_trajectory_is_its_seven_joints_checked_against_its_limits(panda_path):
    env, path = panda_path
    assert path.servo_targets.shape == (STROKES, 7) and path.robot.arm.name == "panda"
    replayed = trajectory.replay(path, env)
    np.testing.assert_allclose(replayed.tips, path.trace_m, atol=1e-6)
    header = trajectory.to_csv(path).splitlines()[0].split(",")
    assert header[2:16] == [f"joint{i}_{kind}_rad" for kind in ("target", "reached")
                            for i in range(1, 8)]
    loose = dataclasses.replace(trajectory.LIMITS["panda"], joint_acceleration=(1e9,) * 7,
                                joint_jerk=(1e12,) * 7)
    assert trajectory.violations(path, replayed, loose) == []
    # Franka's jerk limits are checked as its others are: by stroke and joint.
    tight = dataclasses.replace(loose, joint_jerk=(1.0,) * 7)
    jerk = [v for v in trajectory.violations(path, replayed, tight) if v.what == "joint jerk"]
    assert jerk and jerk[0].stroke == 0 and jerk[0].joint.startswith("joint")
    with pytest.raises(ValueError, match="Franka Emika Panda runs no urscript"):
        trajectory.to_urscript(path)


@pytest.mark.slow
def test_the_export_refuses_urscript_for_the_panda_and_checks_its_csv(panda_pair, tmp_path,
                                                                      capsys):
    args = ["--ckpt", str(panda_pair), "--robot", "panda", "--targets", "builtin:test"]
    script, table = tmp_path / "sketch.script", tmp_path / "sketch.csv"
    assert export.main([*args, "--format", "urscript", "--out", str(script)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("export: the Franka Emika Panda runs no urscript") and "\n" not in err
    # The IK step's 0.2 s strokes ask some joints for more than Franka's acceleration limits
    # (15, 7.5, 10, ... rad/s^2): the sketch is refused, stroke and joint named, nothing written.
    assert export.main([*args, "--format", "csv", "--out", str(table)]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines and all(line.startswith("export: unsafe, nothing written: stroke ")
                         and " of joint" in line for line in lines), lines
    assert not script.exists() and not table.exists()


def test_the_studio_sketches_with_a_panda_pair_and_offers_no_urscript(panda_pair, tmp_path,
                                                                      monkeypatch):
    from ddhrl.studio import engine

    pair = tmp_path / "pair"  # the Panda Stroker as the pair's stroker/, as the studio loads it
    shutil.copytree(panda_pair / "commander", pair / "commander")
    shutil.copytree(panda_pair / "stroker_panda", pair / "stroker")
    # Loose enough that the IK step's strokes pass, so the files are written.
    loose = dataclasses.replace(trajectory.LIMITS["panda"], joint_acceleration=(1e9,) * 7,
                                joint_jerk=(1e12,) * 7)
    monkeypatch.setitem(trajectory.LIMITS, "panda", loose)
    studio = engine.Studio({"panda": pair}, strokes=STROKES, log=lambda _: None)
    assert studio.arm("panda") == "Franka Emika Panda"  # what the page names
    target = data.load("builtin:test", size=studio.size, limit=1).images[0]
    sketch = studio.sketch(engine.Request("panda", "sim", True, 0, target))
    assert sketch.refused == (), sketch.refused
    assert sorted(sketch.files) == sorted(set(engine.EXPORTS) - set(engine.PROGRAMS))
    assert len(trajectory.from_sketches(sketch.result.sketches, 0, sketch.deployer.deployment
                                        .stroker_env).servo_targets[0]) == 7
