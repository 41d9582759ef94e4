"""n-step returns (Sutton 1988; as Rainbow, D4PG and R2D2 use them off-policy): a sampled step's
reward is the discounted sum of its episode's next ``n`` rewards, bootstrapped from the
observation ``n`` steps on, so a stroke's worth reaches the critic in ``1/n`` of the updates.

The later steps come from the replay ring, as ``ddhrl.commander.hindsight``'s later canvases
do: one env step writes one row, and a row ``k`` on in the same column holds step ``t + k`` when
it records the same episode (the env's ``info["achieved"]["episode"]``). A window stops early at
its episode's end (a termination, after which nothing is bootstrapped, or a truncation, whose
last observation is bootstrapped) and at the newest row written. The loss's target
``reward_scale * r + gamma * discount * V(s')`` is then exact for the window when ``r`` is the
discounted sum and ``discount`` carries ``gamma ** (m - 1)`` for a window of ``m`` steps.
Uncorrected for the policy that acted, as those agents do; the entropy bonus of the steps inside
a window is left out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.sac import buffer as buffer_lib
from ddhrl.sac.losses import Transition
from ddhrl.sac.train import Auxiliary, sampler


def sample(buffer: buffer_lib.ReplayBuffer, key: jax.Array, shape: tuple[int, ...], n: int,
           gamma: float) -> Transition:
    """A uniform batch whose transitions each span up to ``n`` steps of their episode."""
    rows, cols = buffer_lib.sample_indices(buffer, key, shape)
    batch = buffer_lib.gather(buffer, rows, cols)
    episode = batch.extras["episode"]
    reward, discount, next_obs = batch.reward, batch.discount, batch.next_obs
    power = jnp.ones_like(reward)  # gamma ** (steps in the window - 1)
    going = discount > 0  # the window may take the next step
    for k in range(1, n):
        later_rows, stored = buffer_lib.later(buffer, rows, jnp.full(shape, k))
        step = buffer_lib.gather(buffer, later_rows, cols)
        going = going & stored & (step.extras["episode"] == episode)
        reward = reward + jnp.where(going, gamma ** k * step.reward, 0.0)
        power = jnp.where(going, gamma ** k, power)
        discount = jnp.where(going, step.discount, discount)
        wide = going.reshape(going.shape + (1,) * (next_obs.ndim - going.ndim))
        next_obs = jnp.where(wide, step.next_obs, next_obs)
        going = going & (step.discount > 0)
    return batch.replace(reward=reward, discount=power * discount, next_obs=next_obs)


def auxiliary(n: int, gamma: float) -> Auxiliary:
    """n-step returns as SAC's sampler."""
    return sampler(lambda buffer, key, shape: sample(buffer, key, shape, n, gamma))
