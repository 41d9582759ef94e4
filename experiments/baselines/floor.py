"""The floor: the best sketch found in the Commander's action space for each target.

Several starting plans of ``T`` strokes (greedy search with ``num_candidates`` candidates
from ``greedy_starts`` seeds and, given one, the trained Commander's own plan) are each
refined through the differentiable canvas (``ddhrl.commander.refine.refine_plan``: end points kept
inside the stroke square, pen-down relaxed and then read hard), and the best by the env's
rel-L2 is replayed through ``CommanderEnv.step``. It sees the target's pixels, which no
policy does: it is the reference scale of every Commander number, not a rival policy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.commander import refine
from ddhrl.commander.env import CommanderEnv, play_episode
from ddhrl.core.protocol import State
from experiments.baselines.greedy import greedy_episode

FLOOR_REFINE = refine.RefineConfig(steps=600)
"""Twice the default refinement's steps: the floor may spend what deployment cannot."""


def play_actions(env: CommanderEnv, target: jax.Array, actions: jax.Array) -> State:
    """The final state of ``env`` on ``target`` after ``actions`` (``(T, 3)``)."""
    final, _ = jax.lax.scan(lambda s, a: (env.step(s, a), None), env.reset_to(target), actions)
    return final


def floor_sketch(
    env: CommanderEnv, target: jax.Array, key: jax.Array, num_candidates: int = 256,
    greedy_starts: int = 1, commander=None, config: refine.RefineConfig = FLOOR_REFINE,
) -> State:
    """Final state of the best refined start on ``target`` (see the module doc); ``commander``
    is a ``ddhrl.deploy.policy.Policy`` or None."""
    # The first greedy start is the greedy baseline's sketch under the same key.
    keys = [key, *jax.random.split(key, greedy_starts - 1)]
    starts = [greedy_episode(env, target, k, num_candidates)[1] for k in keys]
    if commander is not None:
        starts.append(play_episode(env, commander.networks.actor, commander.actor_params,
                                   target)[1])
    pen = env.reset_to(target).pipeline_state.pen
    refined = jax.vmap(lambda a: refine.refine_plan(env.config, config, target, pen, a))(
        jnp.stack(starts))
    finals = jax.vmap(lambda a: play_actions(env, target, a))(refined)
    best = jnp.argmin(finals.metrics["rel_l2"])
    return jax.tree.map(lambda x: x[best], finals)
