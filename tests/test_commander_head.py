"""The Commander's end-point head: its demonstrations are the policy's own episodes with each
stroke corrected where it stands, an added head starts as the policy and sees the same picture
the same way wherever it is, its fit moves the head alone and keeps the best-validated actor,
and the shipped Commander's head beats the MLP it was fitted after."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.commander import head
from ddhrl.commander.env import CommanderEnv, make_sketcher
from ddhrl.deploy import policy
from ddhrl.deploy.policy import load_pair, with_end_point_head
from ddhrl.sac.networks import deterministic_action

STROKE = head.HeadFitConfig().refine


@pytest.fixture(scope="module")
def commander():
    return load_pair(policy.EGO).commander


@pytest.fixture(scope="module")
def targets(commander):
    return data.load("builtin:train", commander.config.env.size, limit=6).images


def test_stroke_demonstrations_are_the_policy_corrected_at_its_own_states(commander, targets):
    env = CommanderEnv(targets, commander.config.env)
    actor, params = commander.networks.actor, commander.actor_params
    demonstrate = head.make_stroke_demonstrator(env, actor, STROKE)
    batch = jnp.asarray(targets[:3])
    obs, actions, before, after = demonstrate(params, batch)
    steps = commander.config.env.episode_length
    assert obs.shape == (3, steps, *commander.config.env.observation_shape)
    assert float(jnp.max(jnp.abs(actions))) <= 1.0
    # Each demonstrated stroke is the policy's at that observation with only its end point
    # moved: the same pen-down decision, and pen-up strokes as the policy takes them.
    flat = obs.reshape(-1, *obs.shape[2:])
    own = jax.vmap(lambda o: deterministic_action(actor.apply(params, o[None])[0])[0])(flat)
    actions = actions.reshape(-1, 3)
    np.testing.assert_allclose(actions[:, 0], own[:, 0], atol=1e-5)  # batched vs one
    up = np.asarray(own[:, 0] <= 0)
    np.testing.assert_allclose(actions[up], own[up], atol=1e-5)
    assert float(jnp.abs(actions[~up] - own[~up]).max()) > 0.01
    # The corrected episodes are the policy's measured twice: alone, and corrected.
    _, scores = make_sketcher(env, actor)(params, batch)
    np.testing.assert_allclose(before, scores["rel_l2"], rtol=1e-5)
    assert float(after.mean()) < float(before.mean())


def test_an_added_end_point_head_starts_as_the_policy_and_is_translation_equivariant(
        commander, targets):
    headed = with_end_point_head(commander, jax.random.PRNGKey(0))
    assert headed.config.env.end_point_head and "head" in headed.actor_params["params"]
    env = CommanderEnv(targets, commander.config.env)
    obs = jax.vmap(lambda k: env.reset(k).obs)(jax.random.split(jax.random.PRNGKey(1), 16))

    def act(p, observations):
        return deterministic_action(p.networks.actor.apply(p.actor_params, observations)[0])

    before, after = act(commander, obs), act(headed, obs)
    np.testing.assert_allclose(after[:, 0], before[:, 0], atol=1e-6)
    # End points move by at most a few hundredths of a pixel (the soft-argmax of the bump
    # alone, truncated at the fovea's edge).
    half = commander.config.env.half_size
    assert float(jnp.abs(after - before).max()) * half < 0.05
    # With a non-zero score layer the head moves end points, and the same way wherever the
    # same picture is: a canvas, pen and target shifted by whole pixels give the same action.
    params = jax.tree_util.tree_map_with_path(
        lambda path, x: x + 0.5 * jax.random.normal(jax.random.PRNGKey(2), x.shape)
        if "score" in jax.tree_util.keystr(path) else x, headed.actor_params)
    end_point_head = headed.networks.actor.head
    sketch = env.reset_to(jnp.asarray(targets[0])).pipeline_state
    sketch = env.advance(env.advance(sketch, jnp.array([1.0, 0.6, 0.3]))[0],
                         jnp.array([1.0, 0.9, -0.4]))[0]
    shifted = sketch.replace(canvas=jnp.roll(sketch.canvas, (3, -2), (0, 1)),
                             target=jnp.roll(sketch.target, (3, -2), (0, 1)),
                             pen=sketch.pen + jnp.array([-2.0, 3.0]))
    pair = jnp.stack([env.observe(sketch), env.observe(shifted)])
    loc = jnp.array([[0.5, 0.3, -0.2]] * 2)
    a, b = end_point_head.apply({"params": params["params"]["head"]}, pair, loc)
    np.testing.assert_allclose(a, b, atol=1e-5)
    start = end_point_head.apply({"params": headed.actor_params["params"]["head"]}, pair, loc)[0]
    assert float(jnp.abs(a - start)[1:].max()) > 1e-3 and float(a[0]) == 0.5
    with pytest.raises(ValueError, match="already has an end-point head"):
        with_end_point_head(headed, jax.random.PRNGKey(0))


def test_fitting_moves_the_head_alone_and_follows_the_demonstrations(commander, targets):
    headed = with_end_point_head(commander, jax.random.PRNGKey(0))
    optimiser = head.head_optimiser(headed.actor_params, 1e-2)
    env = CommanderEnv(targets, commander.config.env)
    demonstrate = head.make_stroke_demonstrator(env, headed.networks.actor, STROKE)
    obs, actions, _, _ = demonstrate(headed.actor_params, jnp.asarray(targets[:2]))
    obs, actions = obs.reshape(-1, *obs.shape[2:]), actions.reshape(-1, 3)
    fit = head.make_fit_step(headed.networks.actor, optimiser)
    params, state = headed.actor_params, optimiser.init(headed.actor_params)
    losses = []
    for _ in range(20):
        params, state, loss = fit(params, state, obs, actions)
        losses.append(float(loss))
    assert losses[-1] < losses[0], losses
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), params["params"],
                           headed.actor_params["params"])
    assert any(jax.tree.leaves(changed["head"]))
    assert not any(jax.tree.leaves({k: v for k, v in changed.items() if k != "head"}))
    with pytest.raises(ValueError, match="needs an actor with one"):
        head.head_optimiser(commander.actor_params, 1e-2)


def test_fitting_keeps_the_best_validated_policy(commander, targets):
    headed = with_end_point_head(commander, jax.random.PRNGKey(0))
    config = head.HeadFitConfig(rounds=2, targets_per_round=2, steps_per_round=4,
                                batch_size=16, eval_every=2, plan_batch=2)
    logged = []
    params, best = head.fit_head(headed, targets, targets[4:], config,
                                 lambda step, m: logged.append((step, m)))
    scores = [m["valid/rel_l2"] for _, m in logged if "valid/rel_l2" in m]
    assert len(scores) == 1 + 2 * 2
    assert best["valid/rel_l2"] == min(scores)
    assert [m["demos/observations"] for _, m in logged if "demos/observations" in m] == [
        2 * 50.0, 4 * 50.0]
    assert jax.tree.structure(params) == jax.tree.structure(headed.actor_params)
    with pytest.raises(ValueError, match="needs 40 training targets"):
        head.fit_head(headed, targets, targets, dataclasses.replace(config, targets_per_round=20))
    with pytest.raises(ValueError, match="rounds must be >= 1"):
        head.HeadFitConfig(rounds=0)


def test_the_shipped_commander_has_its_end_point_head_and_beats_the_one_it_came_from(
        commander):
    candidate = load_pair("pretrained")
    assert candidate.commander.config.env.end_point_head
    assert "head" in candidate.commander.actor_params["params"]
    targets = data.load("builtin:test", commander.config.env.size, limit=16).images
    env = CommanderEnv(targets, commander.config.env)
    scores = [float(np.mean(make_sketcher(env, p.networks.actor)(p.actor_params,
                                                                 env.targets)[1]["rel_l2"]))
              for p in (commander, candidate.commander)]
    assert scores[1] < 0.9 * scores[0], scores
