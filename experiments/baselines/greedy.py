"""Greedy-search baseline: at each step try ``K`` random actions, keep the one with least L2.

It scores candidates with the true L2 to the target, which the Commander never sees, and plans
one stroke ahead: pen-up moves never lower L2, so it travels only by chance (ties go to the
first minimal candidate) and strands ink it cannot reach in one stroke. Candidates are fresh
uniform draws in ``[-1, 1]^3`` each step, so about half are pen-up.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.commander.env import CommanderEnv
from ddhrl.core.protocol import State
from ddhrl.core.quality import l2_distance


def greedy_episode(
    env: CommanderEnv, target: jax.Array, key: jax.Array, num_candidates: int
) -> tuple[State, jax.Array]:
    """``(final state, actions (T, 3))`` of one greedy episode on ``target`` with
    ``num_candidates`` actions a step."""
    if num_candidates < 1:
        raise ValueError(f"num_candidates must be >= 1, got {num_candidates}")
    advance_all = jax.vmap(env.advance, in_axes=(None, 0))

    def stroke(state, k):
        actions = jax.random.uniform(
            k, (num_candidates, env.action_size), minval=-1.0, maxval=1.0
        )
        # Score candidates on their canvases alone; only the chosen one pays for a full step.
        candidates, _ = advance_all(state.pipeline_state, actions)
        best = jnp.argmin(l2_distance(candidates.canvas, target))
        return env.step(state, actions[best]), actions[best]

    keys = jax.random.split(key, env.config.episode_length)
    return jax.lax.scan(stroke, env.reset_to(target), keys)


def greedy_sketch(
    env: CommanderEnv, target: jax.Array, key: jax.Array, num_candidates: int
) -> State:
    """Final state of one greedy episode on ``target`` with ``num_candidates`` actions a step."""
    return greedy_episode(env, target, key, num_candidates)[0]
