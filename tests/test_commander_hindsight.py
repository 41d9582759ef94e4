"""Hindsight targets for the Commander: a relabelled step asks for a canvas its own episode drew
later, and its reward is the env's own reward for that target."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.commander import hindsight
from ddhrl.commander.config import CANVAS, PRESETS, TARGET, CommanderConfig
from ddhrl.commander.env import CommanderEnv
from ddhrl.data import load
from ddhrl.sac import buffer as buffer_lib
from ddhrl.sac.losses import Transition
from ddhrl.sac.wrappers import AutoResetWrapper

STEPS, ENVS, EPISODES, ROWS = 8, 3, 3, 17  # 24 env steps into 17 rows: the ring wraps


def rollout(reward_blur_weight: float = 0.0):
    """Random-action episodes stored as SAC stores them; each column's episodes, with their
    start pens and actions, for replaying."""
    config = CommanderConfig(episode_length=STEPS, pen_start="ink",
                             reward_blur_weight=reward_blur_weight)
    env = CommanderEnv(load("builtin:train", size=config.size, limit=6).images, config,
                       record_episodes=True)
    wrapped = AutoResetWrapper(env, STEPS)
    state = jax.vmap(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), ENVS))
    example = jax.tree.map(lambda x: x[0], state)
    buffer = buffer_lib.init(Transition(
        obs=example.obs, action=jnp.zeros(3), reward=example.reward, discount=example.reward,
        next_obs=example.obs, extras=example.info["achieved"]), ROWS, ENVS)
    step = jax.jit(jax.vmap(wrapped.step))
    episodes = [[] for _ in range(ENVS)]
    for t in range(STEPS * EPISODES):
        if t % STEPS == 0:
            for col in range(ENVS):
                episodes[col].append({"pen": state.pipeline_state.pen[col], "actions": []})
        action = jax.random.uniform(jax.random.PRNGKey(100 + t), (ENVS, 3), minval=-1, maxval=1)
        action = action.at[:, 0].set(jnp.abs(action[:, 0]))  # pen down: canvases with ink
        nxt = step(state, action)
        buffer = buffer_lib.insert(buffer, Transition(
            obs=state.obs, action=action, reward=nxt.reward, discount=1 - 0 * nxt.reward,
            next_obs=nxt.info["final_obs"], extras=nxt.info["achieved"]))
        for col in range(ENVS):
            episodes[col][-1]["actions"].append(action[col])
        state = nxt
    return env, buffer, episodes


def replayed_reward(env, episode, goal, t):
    """The env's reward at step ``t`` of ``episode`` replayed with target ``goal``."""
    state = env.reset_to(goal, episode["pen"])
    for action in episode["actions"][:t]:
        state = env.step(state, action)
    return float(env.step(state, episode["actions"][t]).reward)


@pytest.mark.parametrize("reward_blur_weight", [0.0, 1.0])
def test_relabelled_steps_ask_for_a_later_canvas_of_their_episode_and_score_it_as_the_env(
        reward_blur_weight):
    env, buffer, episodes = rollout(reward_blur_weight)
    batch = hindsight.sample(buffer, jax.random.PRNGKey(3), (64,), 1.0, env.config)
    stored_actions = np.asarray(buffer.data.action)  # (ROWS, ENVS, 3)
    relabelled = kept = 0
    for i in range(64):
        row, col = np.argwhere(np.all(stored_actions == np.asarray(batch.action[i]), axis=-1))[0]
        t = int(buffer.data.extras["step"][row, col]) - 1  # the step's index in its episode
        episode = next(e for e in episodes[col]
                       if any(np.array_equal(a, batch.action[i]) for a in e["actions"]))
        target = np.asarray(batch.obs[i, ..., TARGET])
        np.testing.assert_array_equal(batch.next_obs[i, ..., TARGET], target)
        np.testing.assert_array_equal(batch.obs[i, ..., CANVAS],
                                      buffer.data.obs[row, col, ..., CANVAS])
        if np.array_equal(target, buffer.data.obs[row, col, ..., TARGET]):
            kept += 1  # no stored later step of its episode, or none large enough
            continue
        relabelled += 1
        original = np.linalg.norm(buffer.data.obs[row, col, ..., TARGET])
        assert np.linalg.norm(target) >= hindsight.MIN_GOAL_NORM * original - 1e-6
        canvases = []  # the episode's canvases after each of its steps, replayed
        state = env.reset_to(target, episode["pen"])
        for action in episode["actions"]:
            state = env.step(state, action)
            canvases.append(np.asarray(state.pipeline_state.canvas))
        assert any(np.array_equal(target, c) for c in canvases[t:]), "not a later canvas"
        np.testing.assert_allclose(batch.reward[i], replayed_reward(env, episode, target, t),
                                   rtol=1e-5, atol=1e-6)
    assert relabelled >= 16 and kept >= 1, (relabelled, kept)


def test_hindsight_is_refused_with_the_discriminator_reward_and_outside_0_1():
    with pytest.raises(ValueError, match="needs reward 'l2'"):
        dataclasses.replace(PRESETS["paper"], hindsight=0.5)
    with pytest.raises(ValueError, match=r"hindsight must be in \[0, 1\]"):
        dataclasses.replace(PRESETS["ego"], hindsight=1.5)


def test_recording_episodes_leaves_the_targets_and_pens_as_they_were():
    config = CommanderConfig(pen_start="ink")
    targets = load("builtin:train", size=config.size, limit=6).images
    keys = jax.random.split(jax.random.PRNGKey(5), 8)
    plain = jax.vmap(CommanderEnv(targets, config).reset)(keys)
    recorded = jax.vmap(CommanderEnv(targets, config, record_episodes=True).reset)(keys)
    np.testing.assert_array_equal(plain.obs, recorded.obs)
    assert "achieved" not in plain.info and len(set(np.asarray(recorded.info["episode"]))) == 8
