"""`--ckpt paper` is the paper's agent as written: a Commander trained with the discriminator
reward (Eq. 1) and the paper's CNN encoder to 3M steps, and a Stroker that sees only its joint
angles and the goal, trained to 5M strokes; the pair loads and sketches in physics."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from ddhrl import data
from ddhrl.commander import config as commander_config
from ddhrl.commander import train as commander
from ddhrl.core.metrics import read_metrics
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import config as stroker_config
from ddhrl.stroker import robot
from experiments.baselines.random_policy import random_rel_l2

UR5E = robot.get("ur5e")


PAPER = policy.PAPER
pytestmark = [
    pytest.mark.xdist_group("pretrained"),
    pytest.mark.skipif(not PAPER.is_dir(), reason="no checkpoints/paper"),
]


def test_paper_pair_is_the_paper_presets_trained_to_the_paper_s_step_counts():
    sketcher, arm = policy.load_pair("paper")
    assert policy.resolve_checkpoint("paper") == PAPER
    # Bookkeeping (how many checkpoints a run keeps, where the scene file was, which held-out
    # split its training-time evaluation read: test then, valid since, who simulated the
    # Stroker's evaluations), and the Stroker's CPU layout of its SAC passes aside, each config
    # is its trainer's paper preset.
    preset = commander_config.PRESETS["paper"]
    assert dataclasses.replace(sketcher.config, keep=preset.keep,
                               eval_data=preset.eval_data) == preset
    paper_stroker = stroker_config.PRESETS["paper"]
    assert dataclasses.replace(
        arm.config, eval_sim=paper_stroker.eval_sim,
        env=dataclasses.replace(arm.config.env, xml_path=paper_stroker.env.xml_path),
        sac=dataclasses.replace(arm.config.sac, fused_passes=paper_stroker.sac.fused_passes),
    ) == paper_stroker
    assert sketcher.config.reward == "discriminator"
    assert sketcher.config.discriminator.loss == "hinge"
    assert sketcher.config.sac.encoder == "cnn"
    assert sketcher.config.env.pen_start == "centre"
    assert not arm.config.env.kinematic_features
    assert arm.config.env.action == "joint_delta"
    assert arm.config.env.observation_size == len(UR5E.arm.joint_names) + 3  # joints, goal
    assert read_metrics(PAPER / "commander")[-1]["step"] >= 3_000_000
    card = (PAPER / "MODEL_CARD.md").read_text()
    for needed in ("Data", "Steps", "Seed", "Commit", "Device", "Wall-clock", "Metrics"):
        assert needed in card, needed


def test_paper_pair_sketches_the_builtin_targets_in_physics():
    sketcher, arm = policy.load_pair("paper")
    targets = data.load("builtin:test", size=sketcher.config.env.size, limit=8, seed=0).images
    deployment = rollout.make_rollout(sketcher, arm, rollout.RolloutConfig(sim="mujoco"))
    sketches = jax.device_get(deployment.sketch(sketcher, arm, targets))
    ours = float(np.mean(sketches.rel_l2_real))
    theirs = random_rel_l2(commander.CommanderEnv(targets, sketcher.config.env),
                           jax.random.key(0))
    assert np.isfinite(ours) and ours < 0.9 * theirs, (ours, theirs)
