"""Brax interop: Brax's SAC trains our env, our SAC trains a Brax env."""

import functools

import jax
import numpy as np
import pytest
from brax import envs as brax_envs
from brax.training.agents.sac import networks as brax_networks
from brax.training.agents.sac import train as brax_sac

from ddhrl.sac import SACConfig, make_train
from ddhrl.sac.pointmass import PointMass
from experiments.bench.sac import brax_compat

pytestmark = pytest.mark.slow  # compatibility, not SAC itself (test_sac_pointmass)


def test_brax_sac_trains_our_point_mass():
    env = PointMass()
    assert isinstance(env, brax_envs.Env)
    reports = []
    with brax_compat():
        make_policy, params, metrics = brax_sac.train(
            env, num_timesteps=1024, episode_length=20, num_envs=16, batch_size=32,
            num_evals=2, min_replay_size=256, max_replay_size=1024, num_eval_envs=16,
            network_factory=functools.partial(
                brax_networks.make_sac_networks, hidden_layer_sizes=(16, 16)
            ),
            progress_fn=lambda step, m: reports.append(step),
        )
    assert reports[-1] >= 1024
    assert np.isfinite(metrics["eval/episode_reward"])
    assert np.isfinite(metrics["eval/episode_distance"])  # our metrics reach Brax's evaluator
    action, _ = make_policy(params)(env.reset(jax.random.PRNGKey(0)).obs, jax.random.PRNGKey(1))
    assert action.shape == (2,)


def test_our_sac_trains_brax_fast_env():
    fast = brax_envs.get_environment("fast")
    config = SACConfig(
        num_timesteps=1024, num_envs=16, episode_length=32, replay_size=1024,
        min_replay_size=256, batch_size=32, updates_per_step=1, hidden=(16, 16),
        log_every=256, eval_every=512, num_eval_envs=16,
    )
    result = make_train(fast, config)(jax.random.PRNGKey(0))
    assert int(result.state.env_steps) == 1024
    assert np.isfinite(result.metrics["training/critic_loss"])
    assert np.isfinite(result.metrics["eval/episode_reward"])
    assert fast.step_count == 3  # Brax's own trace counter: prefill, chunk, evaluation
