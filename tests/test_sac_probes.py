"""Probe MDPs: the learned soft Q values match their closed forms (ddhrl.sac.probes).

Tolerance: |Q - analytic| < 0.05 on a grid of actions, for both critics; the soft values
use the learned alpha and a Monte-Carlo entropy of the learned policy (4096 samples).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.sac import SACConfig, make_pure_train, make_sac, probes
from ddhrl.sac.networks import deterministic_action, sample_action

TOLERANCE = 0.05
ACTIONS = np.linspace(-0.9, 0.9, 7)
CONFIG = SACConfig(
    num_timesteps=8 * 1500, num_envs=8, episode_length=5, replay_size=4000, min_replay_size=256,
    batch_size=64, updates_per_step=1, gamma=0.5, hidden=(32, 32), actor_lr=1e-3,
    critic_lr=1e-3, alpha_lr=1e-3, log_every=8 * 1500, eval_every=8 * 1500, num_eval_envs=8,
)


def train_probe(env):
    sac = make_sac(env, CONFIG)
    state, _ = jax.jit(make_pure_train(env, CONFIG))(jax.random.PRNGKey(0))
    learner = state.learner

    def q(obs: float, actions=ACTIONS):
        obs = jnp.full((len(actions), 1), obs, jnp.float32)
        return np.asarray(sac.networks.critic.apply(learner.critic_params, obs, actions[:, None]))

    def entropy(obs: float) -> float:
        loc, scale = sac.networks.actor.apply(learner.actor_params, jnp.full((4096, 1), obs))
        return -float(jnp.mean(sample_action(loc, scale, jax.random.PRNGKey(1))[1]))

    return sac, learner, q, entropy, float(jnp.exp(learner.log_alpha))


def assert_q(q_values: np.ndarray, expected) -> None:
    expected = np.broadcast_to(np.asarray(expected, np.float32)[..., None], q_values.shape)
    np.testing.assert_allclose(q_values, expected, atol=TOLERANCE)


def test_constant_reward_q_is_one():
    _, _, q, _, _ = train_probe(probes.ConstantReward())
    assert_q(q(0.0), 1.0)


@pytest.mark.slow
def test_obs_dependent_reward_q_is_obs():
    _, _, q, _, _ = train_probe(probes.ObsDependentReward())
    assert_q(q(1.0), 1.0)
    assert_q(q(-1.0), -1.0)


@pytest.mark.slow
def test_action_dependent_reward_q_is_reward_and_policy_finds_max():
    sac, learner, q, _, _ = train_probe(probes.ActionDependentReward())
    assert_q(q(0.0), probes.action_reward(jnp.asarray(ACTIONS)[:, None]))
    loc, _ = sac.networks.actor.apply(learner.actor_params, jnp.zeros((1, 1)))
    assert float(deterministic_action(loc)[0, 0]) == pytest.approx(0.5, abs=0.1)


@pytest.mark.slow
def test_two_step_q_is_discounted_soft_value():
    _, _, q, entropy, alpha = train_probe(probes.TwoStep())
    assert_q(q(1.0), 1.0)
    assert_q(q(0.0), CONFIG.gamma * (1.0 + alpha * entropy(1.0)))


@pytest.mark.slow
def test_time_limit_is_bootstrapped_not_terminal():
    _, _, q, entropy, alpha = train_probe(probes.Endless())
    soft_value = (1.0 + CONFIG.gamma * alpha * entropy(0.0)) / (1.0 - CONFIG.gamma)
    # Treating the 5-step time limit as termination would give about 1.8 instead of 2.2.
    assert_q(q(0.0), soft_value)
