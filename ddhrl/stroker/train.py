"""The Stroker's training (paper §III-D, §IV-A): SAC on an arm reaching the Commander's strokes.

``run(config, options)`` trains one Stroker (``PRESETS`` or any ``StrokerTrainConfig``);
``python -m ddhrl.cli.train_stroker`` is its command line. Every evaluation runs the deterministic
policy in PHYSICS on a fixed set of validation goals from random reachable states
(``eval_envs`` arms from the 9 initial poses, ``eval_strokes`` consecutive strokes each) and
reports the paper's Fig. 4b-d quantities: ``eval/tip_error_mm`` (mean; also ``_p99``),
``eval/angle_error_deg``, ``eval/euler_error_deg``, plus ``eval/unsafe``; the best of them by
``SELECT`` is kept in ``<run>/best/``.

One stroke is one SAC step; the joint state carries over between the 100 goals of a block, and
``gamma = 0`` makes the critic's target the stroke's own reward, i.e. the paper's one-step
episodes (see ``ddhrl.stroker.env``).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from ddhrl.sac import driver
from ddhrl.sac.networks import deterministic_action
from ddhrl.sac.wrappers import AutoResetWrapper
from ddhrl.stroker import hindsight
from ddhrl.stroker.config import (
    ERROR_KEYS,
    SELECT,
    StrokerConfig,
    StrokerTrainConfig,
    default_sim,
)
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.native import NativeStrokerEnv


def deterministic_policy(actor):
    """``policy(actor_params, obs) -> action`` of a trained actor: the evaluation's policy."""
    return lambda params, obs: deterministic_action(actor.apply(params, obs)[0])


def stroke_metrics(before, after) -> dict[str, jax.Array]:
    """``make_stroke_evaluator``'s default record of a stroke: ``ERROR_KEYS`` and ``unsafe``."""
    return {k: after.metrics[k] for k in (*ERROR_KEYS, "unsafe")}


def make_stroke_evaluator(env: StrokerEnv, policy, num_envs: int, strokes: int,
                          record=stroke_metrics):
    """``evaluate(params, key) -> metrics``: ``num_envs`` arms from random initial poses draw
    ``strokes`` random goals each with ``policy(params, obs) -> action`` (e.g.
    ``deterministic_policy(actor)``); jitted (native MuJoCo strokes, ``env.sim == "mujoco"``,
    are called back from it: ``ddhrl.stroker.native.NativeStrokerEnv``).

    Returns ``record(before, after)`` of every stroke (the arms' states before and after it,
    batched) stroke-major (``strokes * num_envs`` leading); by default ``ERROR_KEYS`` and
    ``unsafe``, of which ``summarise_strokes`` makes the means over safe strokes, the p99 tip
    error and the unsafe fraction (an unsafe stroke restarts its arm from an initial pose).
    """
    if env.sim == "mujoco" and not isinstance(env, NativeStrokerEnv):
        env = NativeStrokerEnv(env.config)
    wrapped = AutoResetWrapper(env, env.config.goals_per_block)

    @jax.jit
    def evaluate(params, key):
        states = jax.vmap(wrapped.reset)(jax.random.split(key, num_envs))

        def stroke(states, _):
            nxt = jax.vmap(wrapped.step)(states, policy(params, states.obs))
            return nxt, record(states, nxt)

        _, out = jax.lax.scan(stroke, states, length=strokes)
        return jax.tree.map(lambda v: v.reshape(-1, *v.shape[2:]), out)

    return evaluate


def summarise_strokes(per_stroke: dict[str, np.ndarray]) -> dict[str, float]:
    """Means over safe strokes, p99 tip error, unsafe fraction (``eval/...`` keys); the
    errors are NaN when every stroke was unsafe (nothing to measure; never the best actor)."""
    safe = np.asarray(per_stroke["unsafe"]) < 0.5

    def over_safe(k, reduce):
        return float(reduce(np.asarray(per_stroke[k])[safe])) if safe.any() else math.nan

    out = {f"eval/{k}": over_safe(k, np.mean) for k in ERROR_KEYS}
    out["eval/tip_error_mm_p99"] = over_safe("tip_error_mm", lambda t: np.percentile(t, 99))
    out["eval/unsafe"] = float(1.0 - safe.mean())
    out["eval/strokes"] = float(safe.size)
    return out


def physics_env(config: StrokerTrainConfig, env: StrokerConfig | None = None) -> StrokerEnv:
    """The Stroker ``env`` (default ``config.env``) in physics, simulated by ``config.sim``:
    native MuJoCo on a CPU is the same strokes as MJX (``tests/test_native.py``), far faster
    there."""
    env = dataclasses.replace(env or config.env, mode="physics")
    if (config.sim or default_sim()) == "mujoco":
        return NativeStrokerEnv(env)
    return StrokerEnv(env, sim="mjx")


def evaluation_env(config: StrokerTrainConfig) -> StrokerEnv:
    """The physics of ``config``'s evaluations (``StrokerTrainConfig.eval_sim``)."""
    return physics_env(dataclasses.replace(config, sim=config.eval_sim or config.sim))


def validation_key(config: StrokerTrainConfig) -> jax.Array:
    """The key of every evaluation's goals: the same goals each time, from a stream of their
    own (``SELECT`` picks the best actor on them)."""
    return jax.random.fold_in(jax.random.PRNGKey(config.seed), 0x7A11DA7E)


def make_on_eval(config: StrokerTrainConfig):
    # Evaluation always simulates physics, whatever mode training used.
    env = evaluation_env(config)

    def for_sac(sac):
        evaluate = make_stroke_evaluator(
            env, deterministic_policy(sac.networks.actor), config.eval_envs,
            config.eval_strokes,
        )
        key = validation_key(config)

        def on_eval(step: int, state) -> dict[str, float]:
            return summarise_strokes(jax.device_get(evaluate(state.learner.actor_params, key)))

        return on_eval

    return for_sac


def episode_eval_env(config: StrokerTrainConfig) -> StrokerEnv:
    """The env of SAC's own episode-return evaluation: forward kinematics, whatever the
    training's mode. Every physics measure comes from ``make_on_eval``'s strokes; in physics
    this one would be ``episode_length`` strokes in a row for its arms, a second compile of
    the physics step and most of an evaluation's seconds, to report ``eval/episode_reward``."""
    return StrokerEnv(dataclasses.replace(config.env, mode="kinematic"))


def run(config: StrokerTrainConfig, options: driver.RunOptions):
    env = physics_env(config) if config.env.mode == "physics" else StrokerEnv(config.env)
    return driver.train_sac(
        "stroker", config, env, options, eval_env=episode_eval_env(config),
        show=("eval/tip_error_mm", "training/tip_error_mm", "training/angle_error_deg"),
        on_eval=make_on_eval(config), select=SELECT,
        auxiliary_fn=lambda axis: (hindsight.auxiliary(config.env, config.hindsight)
                                   if config.hindsight > 0 else None),
    )
