"""2-D point mass reaching a random goal: a fast continuous-control task for testing RL.

The mass lives in the square [-1, 1]^2; an action a in [-1, 1]^2 moves it by
``max_speed * a`` (clipped to the square). Each step is rewarded ``-distance`` to the goal
(scale ``distance``) plus ``success`` on arrival; reaching within ``goal_radius`` terminates
the episode, so the return is higher the sooner the goal is reached. Observation:
(position, goal - position). Physics state (position, goal) is the ``pipeline_state``, so
the env also works under Brax's auto-reset (which restores ``pipeline_state`` and ``obs``).

With straight-line motion at full speed from distance d the return is about
-d^2 / (2 max_speed); averaged over uniform start and goal (E d^2 = 4/3) that is about -7
for the default config, against about -50 for a policy that does not move in 50 steps.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ddhrl.core.protocol import Env, State


@dataclasses.dataclass(frozen=True)
class RewardScales:
    distance: float = 1.0  # multiplies -||goal - position||
    success: float = 0.0  # multiplies 1[arrived]


@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    max_speed: float = 0.1  # displacement per step per unit action
    goal_radius: float = 0.05  # arrival (termination) radius
    reward_scales: RewardScales = RewardScales()


def default_config() -> PointMassConfig:
    return PointMassConfig()


class PointMass(Env):
    def __init__(self, config: PointMassConfig | None = None):
        self.config = default_config() if config is None else config

    def _observe(self, position: jax.Array, goal: jax.Array) -> jax.Array:
        return jnp.concatenate([position, goal - position])

    def reset(self, rng: jax.Array) -> State:
        key_pos, key_goal = jax.random.split(rng)
        position = jax.random.uniform(key_pos, (2,), minval=-1.0, maxval=1.0)
        goal = jax.random.uniform(key_goal, (2,), minval=-1.0, maxval=1.0)
        zero = jnp.zeros(())
        metrics = {"distance": jnp.linalg.norm(goal - position), "success": zero}
        return State(
            pipeline_state=jnp.concatenate([position, goal]),
            obs=self._observe(position, goal),
            reward=zero,
            done=zero,
            metrics=metrics,
        )

    def step(self, state: State, action: jax.Array) -> State:
        position, goal = state.pipeline_state[:2], state.pipeline_state[2:]
        move = self.config.max_speed * jnp.clip(action, -1.0, 1.0)
        position = jnp.clip(position + move, -1.0, 1.0)
        distance = jnp.linalg.norm(goal - position)
        arrived = (distance < self.config.goal_radius).astype(jnp.float32)
        scales = self.config.reward_scales
        reward = -scales.distance * distance + scales.success * arrived
        obs = self._observe(position, goal)
        non_finite = ~(jnp.all(jnp.isfinite(obs)) & jnp.isfinite(reward))
        done = jnp.maximum(arrived, non_finite.astype(jnp.float32))
        return state.replace(
            pipeline_state=jnp.concatenate([position, goal]),
            obs=obs,
            reward=reward,
            done=done,
            # Update, not replace: wrappers (e.g. Brax's EvalWrapper) keep their own keys here.
            metrics={**state.metrics, "distance": distance, "success": arrived},
        )

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"
