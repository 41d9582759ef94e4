"""Data parallelism over 2 (forced host) devices: same code, envs/buffer sharded, params
replicated. Runs in a subprocess because the device count is fixed when jax starts."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = r"""
import jax, numpy as np
from ddhrl.sac.pointmass import PointMass
from ddhrl.sac import SACConfig, make_train

assert jax.device_count() == 2, jax.devices()
config = SACConfig(
    num_timesteps=1024, num_envs=8, episode_length=20, replay_size=1024, min_replay_size=128,
    batch_size=32, updates_per_step=2, hidden=(16, 16), log_every=256, eval_every=512,
    num_eval_envs=8,
)
result = make_train(PointMass(), config)(jax.random.PRNGKey(0))
state = result.state

def shards(x):
    return [np.asarray(s.data) for s in x.addressable_shards]

for leaf in jax.tree.leaves(state.learner):
    parts = shards(leaf)
    assert len(parts) == 2 and parts[0].shape == np.shape(leaf), "params must be replicated"
    np.testing.assert_array_equal(parts[0], parts[1])
for leaf in jax.tree.leaves(state.env_state):
    assert [p.shape[0] for p in shards(leaf)] == [4, 4], "envs must be split 4 + 4"
obs_shards = shards(state.buffer.data.obs)
assert [p.shape for p in obs_shards] == [(128, 4, 4)] * 2, "buffer split on its env axis"
assert not np.array_equal(obs_shards[0], obs_shards[1]), "devices collect different data"
assert int(state.env_steps) == 128 + 4 * 256, int(state.env_steps)  # whole chunks, >= 1024
assert np.isfinite(result.metrics["training/critic_loss"])
assert np.isfinite(result.metrics["eval/episode_reward"])

one = make_train(PointMass(), config, devices=jax.devices()[:1])(jax.random.PRNGKey(0))
assert len(jax.tree.leaves(one.state.learner)[0].addressable_shards) == 1
# different device layouts draw different random streams; the learning is comparable
assert abs(one.metrics["eval/episode_reward"] - result.metrics["eval/episode_reward"]) < 15
print("OK")
"""


@pytest.mark.slow
def test_two_devices_shard_envs_and_buffer_and_replicate_params():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
           "JAX_PLATFORMS": "cpu"}
    repo = Path(__file__).resolve().parents[1]
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=repo, env=env, capture_output=True, text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.strip().endswith("OK")
