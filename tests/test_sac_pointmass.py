"""SAC solves the point mass; chunked training compiles once; same seed, same numbers."""

import dataclasses

import jax
import numpy as np
import optax
import pytest

from ddhrl.sac import SACConfig, make_pure_train, make_train
from ddhrl.sac.pointmass import PointMass

# Standing still scores about -52 (50 steps at the mean start distance 1.04); moving
# straight to the goal at full speed scores about -7.
SOLVED_RETURN = -13.0
SOLVE_CONFIG = SACConfig(
    num_timesteps=16_384, num_envs=16, episode_length=50, replay_size=16_384,
    min_replay_size=1024, batch_size=128, updates_per_step=4, hidden=(64, 64),
    log_every=2048, eval_every=8192, num_eval_envs=256,
)
TINY = SACConfig(
    num_timesteps=1024, num_envs=8, episode_length=10, replay_size=1024, min_replay_size=64,
    batch_size=16, updates_per_step=1, hidden=(8, 8), log_every=128, eval_every=512,
    num_eval_envs=4,
)


@pytest.mark.slow
def test_point_mass_is_solved():
    history = []
    result = make_train(PointMass(), SOLVE_CONFIG, lambda step, m: history.append((step, m)))(
        jax.random.PRNGKey(0)
    )
    assert result.metrics["eval/episode_reward"] > SOLVED_RETURN
    # and it learned: the first evaluation (8k steps in) is worse than the last
    evals = [m["eval/episode_reward"] for _, m in history if "eval/episode_reward" in m]
    assert evals[0] < evals[-1]


class CountingPointMass(PointMass):
    """Counts Python executions of step, i.e. traces (as Brax's 'fast' env does)."""

    def __init__(self):
        super().__init__()
        self.step_traces = 0

    def step(self, state, action):
        self.step_traces += 1
        return super().step(state, action)


def test_chunks_do_not_retrace():
    env = CountingPointMass()
    history = []
    config = dataclasses.replace(TINY, num_timesteps=64 + 6 * 128, eval_every=128)
    make_train(env, config, lambda step, m: history.append(step))(jax.random.PRNGKey(0))
    assert history == [64 + 128 * i for i in range(1, 7)]
    # one trace each for prefill, the chunk and the evaluation, not one per chunk
    assert env.step_traces == 3


@pytest.mark.slow
def test_same_seed_same_numbers_and_seeds_vmap():
    train = jax.jit(make_pure_train(PointMass(), TINY))
    first, metrics = train(jax.random.PRNGKey(3))
    again, metrics_again = train(jax.random.PRNGKey(3))
    for a, b in zip(jax.tree.leaves(first.learner), jax.tree.leaves(again.learner), strict=True):
        np.testing.assert_array_equal(a, b)
    assert metrics["critic_loss"] == metrics_again["critic_loss"]

    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    seeds, seed_metrics = jax.jit(jax.vmap(make_pure_train(PointMass(), TINY)))(keys)
    assert seed_metrics["critic_loss"].shape == (2,)
    assert seed_metrics["critic_loss"][0] != seed_metrics["critic_loss"][1]
    solo, _ = train(keys[1])
    np.testing.assert_allclose(
        jax.tree.leaves(seeds.learner.actor_params)[0][1],
        jax.tree.leaves(solo.learner.actor_params)[0],
        rtol=1e-4, atol=1e-5,
    )


@pytest.mark.slow
def test_learning_rates_decay_to_their_final_fraction_at_the_last_update():
    config = dataclasses.replace(TINY, final_lr_fraction=0.25)
    state, _ = jax.jit(make_pure_train(PointMass(), config))(jax.random.key(0))
    schedules = [s for s in jax.tree.leaves(
        state.learner.actor_opt_state, is_leaf=lambda x: isinstance(x, optax.ScaleByScheduleState)
    ) if isinstance(s, optax.ScaleByScheduleState)]
    assert len(schedules) == 1
    steps = int(schedules[0].count)
    iterations = -(-config.num_timesteps // config.num_envs)
    prefill = -(-config.min_replay_size // config.num_envs)
    expected = (iterations - prefill) * config.updates_per_step
    assert steps == int(state.learner.grad_steps) == expected > 0
    # Constant rates keep the optimiser state without a schedule (checkpoints stay loadable).
    plain, _ = jax.eval_shape(make_pure_train(PointMass(), TINY), jax.random.key(0))
    assert not any(isinstance(s, optax.ScaleByScheduleState) for s in jax.tree.leaves(
        plain.learner.actor_opt_state, is_leaf=lambda x: isinstance(x, optax.ScaleByScheduleState)))
