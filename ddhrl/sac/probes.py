"""Probe environments: tiny MDPs whose soft Q values are known in closed form.

Each isolates one part of an actor-critic (after A. Jones, "Debugging RL, Without the
Agonizing Pain"). All have 1-D observations and 1-D actions in [-1, 1]. With soft Q
functions, bootstrapped values include the entropy bonus alpha * H(pi(.|s')), where
H = -E[log pi(a|s')] of the tanh-squashed policy; ``soft_q_value`` docstrings say where.

  * ConstantReward: reward 1, terminal after one step.         Q(s, a) = 1
  * ObsDependentReward: obs +-1 at random, reward = obs, terminal after one step.
                                                                 Q(s, a) = s
  * ActionDependentReward: reward 1 - (a - 0.5)^2, terminal after one step.
                                                                 Q(s, a) = 1 - (a - 0.5)^2
  * TwoStep: obs = t in {0, 1}, reward = t, terminal after the second step.
                                                                 Q(1, a) = 1,
                                                                 Q(0, a) = gamma (1 + alpha H1)
  * Endless: obs 0, reward 1, never terminates; only a time limit truncates it, so a learner
    that bootstraps through truncation gets Q = (1 + gamma alpha H) / (1 - gamma), and one
    that treats truncation as termination gets less.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.core.protocol import Env, State


def _initial(obs: jax.Array) -> State:
    zero = jnp.zeros((), jnp.float32)
    return State(pipeline_state=None, obs=jnp.reshape(obs, (1,)).astype(jnp.float32),
                 reward=zero, done=zero)


def _next(state: State, obs: jax.Array, reward, done) -> State:
    """Keeps ``info`` and ``metrics``, which wrappers may use."""
    return state.replace(
        obs=jnp.reshape(obs, (1,)).astype(jnp.float32),
        reward=jnp.asarray(reward, jnp.float32),
        done=jnp.asarray(done, jnp.float32),
    )


class _Probe(Env):
    """1-D observation, 1-D action, no physics."""

    def reset(self, rng: jax.Array) -> State:
        return _initial(jnp.zeros(()))

    @property
    def observation_size(self) -> int:
        return 1

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "jax"


class ConstantReward(_Probe):
    def step(self, state: State, action: jax.Array) -> State:
        return _next(state, state.obs, reward=1.0, done=1.0)


class ObsDependentReward(_Probe):
    def reset(self, rng: jax.Array) -> State:
        return _initial(jnp.where(jax.random.bernoulli(rng), 1.0, -1.0))

    def step(self, state: State, action: jax.Array) -> State:
        return _next(state, state.obs, reward=state.obs[0], done=1.0)


def action_reward(action: jax.Array) -> jax.Array:
    """Reward of ActionDependentReward; maximal (1) at a = 0.5."""
    return 1.0 - jnp.square(action[..., 0] - 0.5)


class ActionDependentReward(_Probe):
    def step(self, state: State, action: jax.Array) -> State:
        return _next(state, state.obs, reward=action_reward(jnp.clip(action, -1, 1)), done=1.0)


class TwoStep(_Probe):
    def step(self, state: State, action: jax.Array) -> State:
        t = state.obs[0]
        return _next(state, jnp.minimum(t + 1.0, 1.0), reward=t, done=t >= 1.0)


class Endless(_Probe):
    def step(self, state: State, action: jax.Array) -> State:
        return _next(state, state.obs, reward=1.0, done=0.0)
