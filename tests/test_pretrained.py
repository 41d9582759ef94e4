"""The models shipped in checkpoints/pretrained load and sketch better than a random policy, so
a broken checkpoint can never ship; `make demo` uses them."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from ddhrl import data
from ddhrl.cli import demo
from ddhrl.commander.env import CommanderEnv, make_sketcher
from ddhrl.deploy import policy, rollout
from ddhrl.stroker.config import default_sim
from experiments.baselines.random_policy import random_rel_l2

pytestmark = [
    pytest.mark.xdist_group("pretrained"),
    pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained"),
]
CARD = policy.PRETRAINED / "MODEL_CARD.md"


def test_shipped_pair_loads_and_fits_the_size_budget():
    commander, stroker = policy.load_pair("pretrained")
    assert commander.config.env.size == stroker.config.env.canvas_px
    size = sum(f.stat().st_size for f in policy.PRETRAINED.rglob("*") if f.is_file())
    assert size <= 20e6
    card = CARD.read_text()
    for needed in ("Data", "Steps", "Seed", "Commit", "Device", "Wall-clock", "Metrics"):
        assert needed in card, needed


def test_shipped_commander_beats_a_random_policy_on_builtin_targets():
    commander = policy.load_commander(policy.PRETRAINED / "commander")
    targets = data.load("builtin:test", size=commander.config.env.size, limit=32, seed=0).images
    env = CommanderEnv(targets, commander.config.env)
    _, scores = make_sketcher(env, commander.networks.actor)(commander.actor_params, env.targets)
    ours = float(np.mean(scores["rel_l2"]))
    theirs = random_rel_l2(env, jax.random.key(0))
    assert np.isfinite(ours) and ours < 0.9 * theirs, (ours, theirs)


@pytest.mark.slow
def test_demo_uses_the_shipped_models(tmp_path, capsys):
    out = tmp_path / "demo"
    assert demo.main(["--out", str(out), "--sketches", "2", "--no-video"]) == 0
    assert "using the shipped models" in capsys.readouterr().out
    metrics = json.loads((out / "sketch" / "metrics.json").read_text())
    assert metrics["n_targets"] == 2 and metrics["ckpt"] == str(policy.PRETRAINED)
    # Physics everywhere: MJX on a GPU, native MuJoCo on a CPU, at the Stroker's substeps.
    assert metrics["sim"] == default_sim() and metrics["substeps"] == 100


def test_shipped_pair_finishes_every_stroke_in_physics():
    # The protective stop halts a sketch at its first unsafe stroke; the shipped pair must
    # draw all of its strokes on these targets in native MuJoCo physics.
    commander, stroker = policy.load_pair("pretrained")
    targets = data.load("builtin:test", size=commander.config.env.size, limit=8, seed=0).images
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(sim="mujoco"))
    sketches = jax.device_get(deployment.sketch(commander, stroker, targets))
    assert sketches.executed.shape[1] == commander.config.env.episode_length
    np.testing.assert_array_equal(sketches.executed.sum(axis=1), sketches.executed.shape[1])
    assert float(np.mean(sketches.rel_l2_real)) < 0.9
