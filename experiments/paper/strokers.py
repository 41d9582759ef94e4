"""Strokers evaluated alike, for the scripts that compare them: which Stroker a RUN names, its
scene in a chosen simulator, and its errors on consecutive random goals by window of strokes.

The goals are the trainer's evaluation (``ddhrl.stroker.train.make_stroke_evaluator``): arms
from random initial poses reach consecutive random goals, an unsafe stroke restarting its arm.
Per window: mean and p99 tip error, the share of strokes off by more than half a pixel, angle
and pen Euler error over safe strokes, and the unsafe share. A Stroker whose joint state drifts
into poses it handles worse shows its tail growing with the stroke index.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from ddhrl.deploy import policy
from ddhrl.stroker.config import PRESETS, StrokerConfig
from ddhrl.stroker.env import StrokerEnv, goal_position
from ddhrl.stroker.train import (
    deterministic_policy,
    make_stroke_evaluator,
    summarise_strokes,
)

HALF_PIXEL_MM = 2.5
IK = "ik"
"""The inverse-kinematics step alone (``ddhrl.stroker.ik``) as a Stroker."""
TEST_GOAL_SEED = 7
"""The seed of the test goals; checkpoints are chosen on other goals (``stroker_validate``)."""


def load_stroker(run: str) -> policy.Policy:
    """RUN's Stroker: a Stroker run directory (``runs/X/stroker`` or its ``best/``), a pair
    (``runs/X``, ``pretrained``) whose ``stroker/`` is used, or ``IK``: the shipped Stroker's
    config with the "ik_residual" action, no residual and the residual recipe's servo ramp."""
    if run == IK:
        # A residual scale of 0 multiplies the shipped actor's output away.
        shipped = policy.load_stroker(policy.PRETRAINED / policy.STROKER)
        recipe = PRESETS["residual"].env
        env = dataclasses.replace(shipped.config.env, action="ik_residual", residual_scale=0.0,
                                  target_ramp=recipe.target_ramp,
                                  target_profile=recipe.target_profile)
        return shipped._replace(config=dataclasses.replace(shipped.config, env=env))
    path = policy.resolve_checkpoint(run)
    return policy.load_stroker(path / policy.STROKER if (path / policy.STROKER).is_dir()
                               else path)


def evaluation_env(trained: StrokerConfig, sim: str) -> StrokerEnv:
    """The Stroker's scene as trained, simulated by ``sim``: a Stroker trained in forward
    kinematics is evaluated in physics all the same, and the other way round."""
    if sim != "kinematic":
        return StrokerEnv(dataclasses.replace(trained, mode="physics"), sim=sim)
    # The reward needs the reached state only, not the trace.
    return StrokerEnv(dataclasses.replace(trained, mode="kinematic", n_substeps=2))


def stroke_record(env: StrokerEnv, before, after) -> dict[str, jax.Array]:
    """A batch of strokes as ``make_stroke_evaluator``'s ``record`` sees them (the arms' states
    ``before`` and ``after``): where each started and ended (``start``, ``reached``, pen tips in
    metres), what it was asked (``asked``, the paper's goal) and where that puts the tip
    (``goal``), the joint angles it started from (``q``) and whether it was safe (``safe``)."""
    start, reached = after.info["achieved"][:, :3], after.info["achieved"][:, 3:6]
    asked = before.obs[:, env.config.goal_slice]
    goal = jax.vmap(lambda s, g: goal_position(s, g, env.config))(start, asked)
    return {"start": start, "reached": reached, "asked": asked, "goal": goal,
            "q": jax.vmap(env.joint_angles)(before.pipeline_state),
            "safe": after.metrics["unsafe"] < 0.5}


def window_rows(per_stroke: dict[str, np.ndarray], window: int) -> list[dict]:
    """``per_stroke[k]`` is (strokes, arms); one row per ``window`` strokes: the trainer's
    evaluation summary (``summarise_strokes``) of that window, plus the half-pixel share."""
    rows = []
    for start in range(0, per_stroke["tip_error_mm"].shape[0], window):
        part = {k: v[start:start + window].reshape(-1) for k, v in per_stroke.items()}
        summary = summarise_strokes(part)
        tips = part["tip_error_mm"][part["unsafe"] < 0.5]
        rows.append({
            "strokes": f"{start}-{start + window - 1}",
            **{k.removeprefix("eval/"): v for k, v in summary.items() if k != "eval/strokes"},
            "over_half_pixel": float((tips > HALF_PIXEL_MM).mean()),
        })
    return rows


def goal_windows(stroker: policy.Policy, sim: str, arms: int, strokes: int, window: int = 10,
                 seed: int = TEST_GOAL_SEED) -> tuple[list[dict], dict]:
    """``stroker`` on ``arms`` x ``strokes`` consecutive random goals of ``seed``, simulated by
    ``sim``: a row per ``window`` strokes, and the same over every goal."""
    env = evaluation_env(stroker.config.env, sim)
    evaluate = make_stroke_evaluator(env, deterministic_policy(stroker.networks.actor), arms,
                                     strokes)
    flat = jax.device_get(evaluate(stroker.actor_params, jax.random.PRNGKey(seed)))
    per_stroke = {k: np.asarray(v).reshape(strokes, arms) for k, v in flat.items()}
    (overall,) = window_rows(per_stroke, strokes)
    return window_rows(per_stroke, window), overall
