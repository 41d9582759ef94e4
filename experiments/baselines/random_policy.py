"""Random-policy baseline: every action uniform in the policy's ``[-1, 1]^3``.

Uniform in ``[-1, 1]^3`` is uniform in the paper's ``[0, 1]^3``, so half the strokes are
pen-down; random ink lands mostly off the target, so its rel-L2 ends above the blank canvas's 1.
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from ddhrl.commander.env import CommanderEnv
from ddhrl.core.protocol import State
from experiments.baselines import sketch_targets


def random_sketch(env: CommanderEnv, target: jax.Array, key: jax.Array) -> State:
    """Final state of one episode of uniform random actions on ``target``."""

    def stroke(state, k):
        action = jax.random.uniform(k, (env.action_size,), minval=-1.0, maxval=1.0)
        return env.step(state, action), None

    keys = jax.random.split(key, env.config.episode_length)
    final, _ = jax.lax.scan(stroke, env.reset_to(target), keys)
    return final


def random_rel_l2(env: CommanderEnv, key: jax.Array) -> float:
    """Mean rel-L2 of one random episode on each of ``env.targets``: the bar a trained
    Commander must clear."""
    sketch = jax.jit(functools.partial(sketch_targets, functools.partial(random_sketch, env)))
    return float(np.mean(sketch(env.targets, key).metrics["rel_l2"]))
