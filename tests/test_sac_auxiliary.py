"""The hooks the Commander uses: an auxiliary learner that relabels rewards and trains in
SAC's gradient step, env metrics in the training metrics, extra evaluation metrics."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.core.checkpoint import Checkpointer
from ddhrl.sac import Auxiliary, SACConfig, make_train, probes
from ddhrl.sac.pointmass import PointMass

CONFIG = SACConfig(
    num_timesteps=8 * 800, num_envs=8, episode_length=5, replay_size=4000, min_replay_size=256,
    batch_size=64, updates_per_step=1, gamma=0.5, hidden=(32, 32), actor_lr=3e-3,
    critic_lr=3e-3, alpha_lr=3e-3, log_every=8 * 200, eval_every=8 * 400, num_eval_envs=8,
)


def doubled_reward_auxiliary(axis_name: str) -> Auxiliary:
    """Relabels every reward as 2 and counts its own updates."""
    assert axis_name == "data"

    def relabel(count, batch, key):
        return batch.replace(reward=jnp.full_like(batch.reward, 2.0))

    def update(count, batch, key):
        return count + 1, {"aux_updates": count + 1, "aux_mean_reward": jnp.mean(batch.reward)}

    return Auxiliary(init=lambda key: jnp.zeros((), jnp.int32), relabel=relabel, update=update)


def test_auxiliary_relabels_trains_and_is_checkpointed(tmp_path):
    evals = []
    reports = []
    train = make_train(
        probes.ConstantReward(), CONFIG, lambda step, m: reports.append(m),
        checkpointer=Checkpointer(tmp_path, CONFIG),
        auxiliary_fn=doubled_reward_auxiliary,
        on_eval=lambda sac: lambda step, state: evals.append(step) or {"eval/custom": 7.0},
    )
    result = train(jax.random.PRNGKey(0))
    learner = result.state.learner
    assert int(learner.auxiliary) == int(learner.grad_steps) > 0
    assert result.metrics["training/aux_mean_reward"] == 2.0
    assert result.metrics["training/episode_reward"] == 1.0  # the env's own reward
    assert evals == [256 + 2 * 1600, 256 + 4 * 1600] and result.metrics["eval/custom"] == 7.0
    critic = result.sac.networks.critic
    q = critic.apply(learner.critic_params, jnp.zeros((3, 1)), jnp.zeros((3, 1)))
    np.testing.assert_allclose(q, 2.0, atol=0.1)  # learned from the relabelled rewards

    restored = Checkpointer(tmp_path, CONFIG).restore(
        {"state": result.state.replace(buffer=None)}
    )["state"]
    assert int(restored.learner.auxiliary) == int(learner.auxiliary)


@pytest.mark.slow
def test_env_metrics_are_reported_per_finished_episode():
    config = SACConfig(
        num_timesteps=512, num_envs=8, episode_length=10, replay_size=512, min_replay_size=64,
        batch_size=16, updates_per_step=1, hidden=(8, 8), log_every=448, eval_every=448,
        num_eval_envs=4,
    )
    metrics = make_train(PointMass(), config)(jax.random.PRNGKey(0)).metrics
    # the distance at an episode's last step; at most the arena's diagonal
    assert 0 <= metrics["training/distance"] <= 2 * np.sqrt(2)
    assert 0 <= metrics["training/success"] <= 1


def test_clashing_metric_names_are_refused():
    class Clash(PointMass):
        def reset(self, rng):
            state = super().reset(rng)
            return state.replace(metrics={**state.metrics, "alpha": jnp.zeros(())})

    with pytest.raises(ValueError, match=r"env metric names clash with SAC's training metrics"):
        make_train(Clash(), CONFIG)
