"""The from-scratch Stroker's pieces: hindsight relabelling and the goal-linear networks."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.sac import SACConfig, driver
from ddhrl.sac.losses import Transition
from ddhrl.sac.networks import init_params, make_networks
from ddhrl.stroker import hindsight
from ddhrl.stroker import train as stroker_train
from ddhrl.stroker.config import PRESETS, StrokerConfig, StrokerTrainConfig
from ddhrl.stroker.env import StrokerEnv, goal_position
from ddhrl.stroker.networks import GoalActionInteraction, GoalLinearHead

CONFIG = StrokerConfig(mode="kinematic")


@pytest.fixture(scope="module")
def strokes():
    """A batch of kinematic strokes: (state before, action, state after)."""
    env = StrokerEnv(CONFIG)
    keys = jax.random.split(jax.random.PRNGKey(0), 256)
    state = jax.vmap(env.reset)(keys)
    action = 0.3 * jax.random.uniform(jax.random.PRNGKey(1), (256, 6), minval=-1.0, maxval=1.0)
    return env, state, action, jax.jit(jax.vmap(env.step))(state, action)


def test_a_hindsight_goal_asks_for_the_tip_its_stroke_reached(strokes):
    _, _, _, after = strokes
    record = after.info["achieved"]
    start, reached = record[:, :3], record[:, 3:6]
    goal, valid = jax.vmap(hindsight.hindsight_goal, in_axes=(0, 0, 0, None))(
        start, reached, jnp.full(len(start), 0.3), CONFIG)
    assert np.mean(valid) > 0.9  # small joint changes stay inside the stroke square
    target = jax.vmap(goal_position, in_axes=(0, 0, None))(start, goal, CONFIG)
    xy_error = np.linalg.norm(np.asarray(target - reached)[:, :2], axis=-1)
    assert np.max(xy_error[np.asarray(valid)]) < 1e-5  # metres
    # The pen flag is the nearer height, placed inside its half of [0, 1] by down_draw.
    down = np.asarray(goal[:, 0]) > 0.5
    other_flag = goal.at[:, 0].set(np.where(down, 0.0, 1.0))
    other = jax.vmap(goal_position, in_axes=(0, 0, None))(start, other_flag, CONFIG)
    height = np.asarray(reached[:, 2])
    assert np.all(np.abs(height - np.asarray(target[:, 2]))
                  <= np.abs(height - np.asarray(other[:, 2])))


def test_relabelled_rewards_are_the_env_s_rewards_for_the_relabelled_goals(strokes):
    env, before, action, after = strokes
    batch = Transition(obs=before.obs, action=action, reward=after.reward,
                       discount=jnp.zeros_like(after.reward), next_obs=after.obs,
                       extras=after.info["achieved"])
    relabelled = hindsight.relabel(batch, jax.random.PRNGKey(2), CONFIG, fraction=0.5)
    changed = np.any(np.asarray(relabelled.obs != batch.obs), axis=-1)
    assert 0.3 < changed.mean() < 0.7
    assert np.all(np.asarray(relabelled.obs[:, :6]) == np.asarray(batch.obs[:, :6]))
    # Replaying the stroke with the relabelled goal in the env scores it the same.
    replayed = jax.vmap(env.step)(before.replace(obs=relabelled.obs), action)
    np.testing.assert_allclose(np.asarray(replayed.reward), np.asarray(relabelled.reward),
                               atol=1e-4)
    assert np.mean(np.asarray(relabelled.reward)[changed]) > np.mean(
        np.asarray(batch.reward)[changed])  # a hit scores more than the miss it was


def test_hindsight_is_a_fraction_and_refuses_features_it_cannot_relabel():
    with pytest.raises(ValueError, match="hindsight must be in"):
        StrokerTrainConfig(hindsight=1.5)
    with pytest.raises(ValueError, match="kinematic_features"):
        StrokerTrainConfig(hindsight=0.5, env=StrokerConfig(kinematic_features=True))


def test_the_goal_linear_head_starts_as_the_identity_and_is_linear_in_the_displacement():
    head = GoalLinearHead(joints=6, hidden=(16,))
    obs = jax.random.uniform(jax.random.PRNGKey(0), (5, 9))
    loc = jax.random.normal(jax.random.PRNGKey(1), (5, 6))
    params = head.init(jax.random.PRNGKey(2), obs, loc)
    np.testing.assert_array_equal(np.asarray(head.apply(params, obs, loc)), np.asarray(loc))
    params = jax.tree.map(lambda p: p + 0.1 * jax.random.normal(jax.random.PRNGKey(3), p.shape),
                          params)
    centred = obs.at[:, 7:9].set(0.5)  # zero displacement: loc passes through

    def out(o):
        return np.asarray(head.apply(params, o, loc))

    np.testing.assert_allclose(out(centred), np.asarray(loc), atol=1e-6)
    twice = centred.at[:, 7:9].set(0.5 + 2.0 * (obs[:, 7:9] - 0.5))
    np.testing.assert_allclose(out(twice) - np.asarray(loc), 2.0 * (out(obs) - np.asarray(loc)),
                               rtol=1e-4, atol=1e-6)
    assert np.abs(out(obs) - np.asarray(loc)).max() > 1e-3


def test_the_stroker_env_hands_the_trainer_its_head_only_when_asked():
    assert StrokerEnv(CONFIG).action_head is None
    env = StrokerEnv(dataclasses.replace(CONFIG, goal_linear_head=True))
    assert isinstance(env.action_head, GoalLinearHead)


def test_the_critic_interaction_is_affine_in_action_and_displacement_with_own_gains():
    interaction = GoalActionInteraction(joints=6, features=4, hidden=(16,))
    obs = jax.random.uniform(jax.random.PRNGKey(0), (5, 9))
    action = jax.random.uniform(jax.random.PRNGKey(1), (5, 6), minval=-1.0, maxval=1.0)
    params = interaction.init(jax.random.PRNGKey(2), obs, action)

    def out(o, a):
        return np.asarray(interaction.apply(params, o, a))

    centred = obs.at[:, 7:9].set(0.5)
    offset = out(centred, jnp.zeros_like(action))
    moved = out(centred, action) - offset
    asked = offset - out(obs, jnp.zeros_like(action))
    np.testing.assert_allclose(out(obs, action), offset + moved - asked, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(out(centred, 2.0 * action) - offset, 2.0 * moved, rtol=1e-4,
                               atol=1e-5)
    assert np.abs(moved).max() > 1e-3 and np.abs(asked).max() > 1e-3
    # The twin critics each own a copy.
    env = StrokerEnv(dataclasses.replace(CONFIG, goal_action_critic=True))
    networks = make_networks((9,), 6, SACConfig(hidden=(8,), fused_passes=False),
                             critic_interaction=env.critic_interaction)
    _, critic_params = init_params(networks, jax.random.PRNGKey(3))
    twins = critic_params["params"]
    gains = [twins[f"critic_{i}"]["interaction"]["action_gains"]["kernel"]
             for i in range(2)]
    assert gains[0].shape == (128, 16 * 6) and not np.allclose(gains[0], gains[1])


@pytest.mark.slow
def test_the_goal_linear_networks_improve_a_tiny_run_from_the_paper_s_observation(tmp_path):
    tiny = PRESETS["tiny"]
    paper_observation = dataclasses.replace(tiny.env, kinematic_features=False)
    errors = {}
    for linear in (False, True):
        config = dataclasses.replace(tiny, env=dataclasses.replace(
            paper_observation, goal_linear_head=linear, goal_action_critic=linear))
        result = stroker_train.run(config, driver.RunOptions(out=tmp_path / str(linear),
                                                             progress=False))
        errors[linear] = result.metrics["eval/tip_error_mm"]
    # Every seed screened at this size shows the gap; 0.75 leaves room for the spread.
    assert errors[True] < 0.75 * errors[False], errors
