"""Hindsight targets for the Commander (HER's "future" strategy, Andrychowicz et al. 2017): an
episode that drew the canvas ``G`` is an episode that was asked to draw ``G``.

A stored step ``(V_t, pen, I) -> V_{t+1}`` is also a valid step towards any canvas its episode
drew later, ``G = V_{t+k+1}`` (``k >= 0``): the canvas transition does not depend on the target,
so only the target plane and the reward change, and the env's L2 reward is recomputed for ``G``
exactly (``env.stroke_reward``: ``rel_l2(V_t, G) - rel_l2(V_{t+1}, G)``, and its blurred
term). The later canvases come from the replay ring: one env step writes one row, so the same
column ``k`` rows on holds step ``t + k`` when it still records the same episode
(``CommanderEnv(record_episodes=True)``'s ``info["achieved"]``).

No demonstration enters: every relabelled target is a canvas the policy itself drew, and what it
adds is data where the target is within reach of the strokes, so that the critic sees what exact
placement is worth. Only canvases holding at least ``MIN_GOAL_NORM`` of the original target's
L2 norm are taken: the reward is relative to the target's norm, so a canvas of a stroke or two
would pay up to the whole episode's return for one stroke. Taking every later canvas drove the
critic's values to tens of times their usual size and the policy to lift its pen for good.
Relabelling needs the L2 reward: the discriminator's reward is a network of (canvas, target)
pairs trained on real targets, which a drawn canvas is not.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.commander.config import CANVAS, TARGET, CommanderConfig
from ddhrl.commander.env import stroke_reward
from ddhrl.sac import Auxiliary
from ddhrl.sac import buffer as buffer_lib
from ddhrl.sac.losses import Transition
from ddhrl.sac.train import sampler

MIN_GOAL_NORM = 0.5
"""A relabelled target's L2 norm, at least, as a share of the original target's: rewards then
stay within twice their original scale."""


def _norm(images: jax.Array) -> jax.Array:
    return jnp.sqrt(jnp.sum(jnp.square(images), axis=(-2, -1)))


def relabel(batch: Transition, goals: jax.Array, pick: jax.Array,
            config: CommanderConfig) -> Transition:
    """``batch`` with the target planes of the transitions where ``pick`` set to ``goals``
    (``(..., H, W)``) and their L2 reward recomputed for them (``env.stroke_reward``)."""
    flat = goals.reshape(-1, *goals.shape[-2:])
    before = batch.obs[..., CANVAS].reshape(flat.shape)
    after = batch.next_obs[..., CANVAS].reshape(flat.shape)
    reward = jax.vmap(lambda b, a, goal: stroke_reward(b, a, goal, config))(before, after, flat)
    reward = reward.reshape(pick.shape)

    def with_goal(obs: jax.Array) -> jax.Array:
        relabelled = obs.at[..., TARGET].set(goals.astype(obs.dtype))
        return jnp.where(pick[..., None, None, None], relabelled, obs)

    return batch.replace(obs=with_goal(batch.obs), next_obs=with_goal(batch.next_obs),
                         reward=jnp.where(pick, reward, batch.reward))


def sample(buffer: buffer_lib.ReplayBuffer, key: jax.Array, shape: tuple[int, ...],
           fraction: float, config: CommanderConfig) -> Transition:
    """A uniform batch with up to ``fraction`` of it relabelled with a canvas drawn later in
    its own episode (uniform over the steps left, the step's own result included) and large
    enough (``MIN_GOAL_NORM``)."""
    key_index, key_later, key_pick = jax.random.split(key, 3)
    rows, cols = buffer_lib.sample_indices(buffer, key_index, shape)
    batch = buffer_lib.gather(buffer, rows, cols)
    episode, drawn = batch.extras["episode"], batch.extras["step"]
    left = jnp.maximum(config.episode_length - drawn, 0)  # later steps of the episode
    offsets = jnp.floor(jax.random.uniform(key_later, shape) * (left + 1)).astype(jnp.int32)
    later_rows, stored = buffer_lib.later(buffer, rows, jnp.minimum(offsets, left))
    goals = buffer.data.next_obs[later_rows, cols][..., CANVAS]
    same = stored & (buffer.data.extras["episode"][later_rows, cols] == episode)
    large = _norm(goals) >= MIN_GOAL_NORM * _norm(batch.obs[..., TARGET])
    pick = (jax.random.uniform(key_pick, shape) < fraction) & same & large
    return relabel(batch, goals, pick, config)


def auxiliary(fraction: float, config: CommanderConfig) -> Auxiliary:
    """Hindsight targets as SAC's sampler, for the env of ``config``."""
    return sampler(lambda buffer, key, shape: sample(buffer, key, shape, fraction, config))
