"""Improving the Commander's policy on the canvas: distillation's demonstrations are the policy's
plans refined and its fit moves the policy onto them; fine-tuning's loss is the episode's
sketch loss, with a finite gradient in the actor; both keep the best-validated policy; the
command line writes a pair ``--ckpt`` takes."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ddhrl import data
from ddhrl.commander import distill, finetune, refine
from ddhrl.commander.env import CommanderEnv, make_sketcher
from ddhrl.deploy import policy
from ddhrl.deploy.policy import load_pair, with_end_point_head
from ddhrl.sac.networks import deterministic_action
from experiments import endpoint_precision, finetune_variants, improve_commander

FAST = refine.RefineConfig(steps=30)


@pytest.fixture(scope="module")
def commander():
    return load_pair(policy.EGO).commander


@pytest.fixture(scope="module")
def targets(commander):
    return data.load("builtin:train", commander.config.env.size, limit=6).images


def test_demonstrations_are_the_refined_plans_and_the_fit_follows_them(commander, targets):
    env = CommanderEnv(targets, commander.config.env)
    actor = commander.networks.actor
    demonstrate = distill.make_demonstrator(env, actor, FAST)
    obs, actions, before, after = demonstrate(commander.actor_params, jnp.asarray(targets[:2]))
    steps = commander.config.env.episode_length
    assert obs.shape == (2, steps, *commander.config.env.observation_shape)
    assert actions.shape == (2, steps, 3) and float(jnp.max(jnp.abs(actions))) <= 1.0
    assert np.all(np.asarray(after) <= np.asarray(before) + 1e-6)
    assert float(after.mean()) < float(before.mean())
    # The first observation is the blank canvas the episode starts from.
    np.testing.assert_array_equal(obs[:, 0], jax.vmap(lambda t: env.reset_to(t).obs)(
        jnp.asarray(targets[:2])))

    obs, actions = obs.reshape(-1, *obs.shape[2:]), actions.reshape(-1, 3)
    optimiser = optax.adam(1e-3)
    fit = distill.make_fit_step(actor, optimiser)
    params, state = commander.actor_params, optimiser.init(commander.actor_params)
    losses = []
    for _ in range(60):
        params, state, loss = fit(params, state, obs, actions)
        losses.append(float(loss))
    assert losses[-1] < 0.5 * losses[0], losses


def test_stroke_demonstrations_are_the_policy_corrected_at_its_own_states(commander, targets):
    env = CommanderEnv(targets, commander.config.env)
    actor, params = commander.networks.actor, commander.actor_params
    demonstrate = distill.make_stroke_demonstrator(env, actor, distill.TEACHER_REFINE["stroke"])
    batch = jnp.asarray(targets[:3])
    obs, actions, before, after = demonstrate(params, batch)
    steps = commander.config.env.episode_length
    assert obs.shape == (3, steps, *commander.config.env.observation_shape)
    assert float(jnp.max(jnp.abs(actions))) <= 1.0
    # Each demonstrated stroke is the policy's at that observation with only its end point
    # moved: the same pen-down decision, and pen-up strokes as the policy takes them.
    flat = obs.reshape(-1, *obs.shape[2:])
    policy = jax.vmap(lambda o: deterministic_action(actor.apply(params, o[None])[0])[0])(flat)
    actions = actions.reshape(-1, 3)
    np.testing.assert_allclose(actions[:, 0], policy[:, 0], atol=1e-5)  # batched vs one
    up = np.asarray(policy[:, 0] <= 0)
    np.testing.assert_allclose(actions[up], policy[up], atol=1e-5)
    assert float(jnp.abs(actions[~up] - policy[~up]).max()) > 0.01
    # The corrected episodes are the policy's measured twice: alone, and corrected.
    _, scores = make_sketcher(env, actor)(params, batch)
    np.testing.assert_allclose(before, scores["rel_l2"], rtol=1e-5)
    assert float(after.mean()) < float(before.mean())
    with pytest.raises(ValueError, match="teacher must be one of"):
        distill.DistillConfig(teacher="oracle")


def test_an_added_end_point_head_starts_as_the_policy_and_is_translation_equivariant(
        commander, targets):
    headed = with_end_point_head(commander, jax.random.PRNGKey(0))
    assert headed.config.env.end_point_head and "head" in headed.actor_params["params"]
    env = CommanderEnv(targets, commander.config.env)
    obs = jax.vmap(lambda k: env.reset(k).obs)(jax.random.split(jax.random.PRNGKey(1), 16))

    def act(policy, observations):
        return deterministic_action(policy.networks.actor.apply(policy.actor_params,
                                                                observations)[0])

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
    head = headed.networks.actor.head
    sketch = env.reset_to(jnp.asarray(targets[0])).pipeline_state
    sketch = env.advance(env.advance(sketch, jnp.array([1.0, 0.6, 0.3]))[0],
                         jnp.array([1.0, 0.9, -0.4]))[0]
    shifted = sketch.replace(canvas=jnp.roll(sketch.canvas, (3, -2), (0, 1)),
                             target=jnp.roll(sketch.target, (3, -2), (0, 1)),
                             pen=sketch.pen + jnp.array([-2.0, 3.0]))
    pair = jnp.stack([env.observe(sketch), env.observe(shifted)])
    loc = jnp.array([[0.5, 0.3, -0.2]] * 2)
    a, b = head.apply({"params": params["params"]["head"]}, pair, loc)
    np.testing.assert_allclose(a, b, atol=1e-5)
    start = head.apply({"params": headed.actor_params["params"]["head"]}, pair, loc)[0]
    assert float(jnp.abs(a - start)[1:].max()) > 1e-3 and float(a[0]) == 0.5
    with pytest.raises(ValueError, match="already has an end-point head"):
        with_end_point_head(headed, jax.random.PRNGKey(0))


def test_fitting_the_head_alone_holds_the_rest_of_the_actor(commander, targets):
    headed = with_end_point_head(commander, jax.random.PRNGKey(0))
    config = distill.DistillConfig(fit="head", learning_rate=1e-2)
    optimiser = distill.fit_optimiser(headed.actor_params, config)
    env = CommanderEnv(targets, commander.config.env)
    demonstrate = distill.make_stroke_demonstrator(env, headed.networks.actor,
                                                   distill.TEACHER_REFINE["stroke"])
    obs, actions, _, _ = demonstrate(headed.actor_params, jnp.asarray(targets[:2]))
    fit = distill.make_fit_step(headed.networks.actor, optimiser)
    params, state = headed.actor_params, optimiser.init(headed.actor_params)
    for _ in range(3):
        params, state, _ = fit(params, state, obs.reshape(-1, *obs.shape[2:]),
                               actions.reshape(-1, 3))
    changed = jax.tree.map(lambda a, b: bool(jnp.any(a != b)), params["params"],
                           headed.actor_params["params"])
    assert any(jax.tree.leaves(changed["head"]))
    assert not any(jax.tree.leaves({k: v for k, v in changed.items() if k != "head"}))
    with pytest.raises(ValueError, match="needs an actor with a head"):
        distill.fit_optimiser(commander.actor_params, config)
    with pytest.raises(ValueError, match="fit must be"):
        distill.DistillConfig(fit="critic")


def test_distillation_keeps_the_best_validated_policy(commander, targets):
    config = distill.DistillConfig(rounds=2, targets_per_round=2, steps_per_round=4,
                                   batch_size=16, eval_every=2, plan_batch=2, refine=FAST)
    logged = []
    params, best = distill.distill(commander, targets, targets[4:], config,
                                   lambda step, m: logged.append((step, m)))
    scores = [m["valid/rel_l2"] for _, m in logged if "valid/rel_l2" in m]
    assert len(scores) == 1 + 2 * 2
    assert best["valid/rel_l2"] == min(scores)
    assert [m["demos/observations"] for _, m in logged if "demos/observations" in m] == [
        2 * 50.0, 4 * 50.0]
    with pytest.raises(ValueError, match="needs 40 training targets"):
        distill.distill(commander, targets, targets, dataclasses.replace(
            config, targets_per_round=20))
    with pytest.raises(ValueError, match="rounds must be >= 1"):
        distill.DistillConfig(rounds=0)


def test_fine_tuning_descends_the_sketch_loss_and_keeps_the_best_validated_policy(
        commander, targets):
    env = CommanderEnv(targets, commander.config.env)
    config = finetune.FinetuneConfig(steps=4, batch_size=3, learning_rate=1e-4, eval_every=2)
    loss = jax.jit(jax.vmap(finetune.make_episode_loss(env, commander.networks.actor, config),
                            in_axes=(None, 0)))
    before = loss(commander.actor_params, jnp.asarray(targets))
    # The loss is the sketch's: its first term is the squared rel-L2 of the policy's canvas.
    _, scores = make_sketcher(env, commander.networks.actor)(commander.actor_params,
                                                             jnp.asarray(targets))
    assert np.all(np.asarray(before) > np.asarray(scores["rel_l2"]) ** 2)
    grads = jax.grad(lambda p: jnp.mean(loss(p, jnp.asarray(targets))))(commander.actor_params)
    norms = [float(jnp.abs(g).max()) for g in jax.tree.leaves(grads)]
    assert all(np.isfinite(norms)) and max(norms) > 0.0
    logged = []
    _, best = finetune.finetune(commander, targets, targets[4:], config,
                                lambda step, m: logged.append((step, m)))
    scores = [m["valid/rel_l2"] for _, m in logged]
    assert [s for s, _ in logged] == [0, 2, 4] and best["valid/rel_l2"] == min(scores)
    with pytest.raises(ValueError, match="steps must be >= 1"):
        finetune.FinetuneConfig(steps=0)


def test_fine_tuning_variants_change_the_loss_and_the_gradient_as_named(commander, targets):
    env = CommanderEnv(targets, commander.config.env)
    batch, params = jnp.asarray(targets[:3]), commander.actor_params

    def loss_and_grad(**changes):
        config = finetune.FinetuneConfig(**changes)
        episode = jax.vmap(finetune.make_episode_loss(env, commander.networks.actor, config),
                           in_axes=(None, 0))
        return jax.value_and_grad(lambda p: jnp.mean(episode(p, batch)))(params)

    (base, base_grad), (sharp, _) = loss_and_grad(), loss_and_grad(blur_weight=0.0)
    _, scores = make_sketcher(env, commander.networks.actor)(params, batch)
    # Without its blurred term the loss is the squared rel-L2 of the (same, hard) canvas.
    np.testing.assert_allclose(sharp, np.mean(np.asarray(scores["rel_l2"]) ** 2), rtol=1e-4)
    assert base > sharp
    through, through_grad = loss_and_grad(observation_gradient=True)
    np.testing.assert_allclose(through, base, rtol=1e-6)  # same episode, another gradient
    differences = jax.tree.leaves(jax.tree.map(lambda a, b: jnp.abs(a - b).max(),
                                               base_grad, through_grad))
    assert max(float(d) for d in differences) > 0.0
    with pytest.raises(ValueError, match="blur_weight must be >= 0"):
        finetune.FinetuneConfig(blur_weight=-1.0)


def test_widening_the_actor_keeps_its_policy_and_trains_the_new_units(commander, targets):
    shipped = commander
    wide = finetune_variants.starting_policy("wide", shipped, seed=0)
    assert wide.config.sac.hidden == (finetune_variants.WIDE,) * len(shipped.config.sac.hidden)
    obs = CommanderEnv(targets, shipped.config.env).reset(jax.random.PRNGKey(0)).obs[None]
    np.testing.assert_allclose(wide.networks.actor.apply(wide.actor_params, obs)[0],
                               shipped.networks.actor.apply(shipped.actor_params, obs)[0],
                               atol=1e-5)
    grads = jax.grad(lambda p: jnp.sum(wide.networks.actor.apply(p, obs)[0]))(wide.actor_params)
    mlp = grads["params"]["MLP_0"]
    narrow = shipped.config.sac.hidden[0]
    # The zero weights out of the new units get a gradient, so fine-tuning can use them.
    assert float(jnp.abs(mlp["dense_2"]["kernel"][narrow:]).max()) > 0.0
    with pytest.raises(ValueError, match="narrower"):
        finetune_variants.widen_mlp(shipped.actor_params["params"]["MLP_0"], 64,
                                    jax.random.PRNGKey(0))


@pytest.mark.parametrize("method", ["clone", "stroke", "stroke --head", "canvas"])
def test_the_command_writes_a_pair_and_refuses_a_missing_checkpoint(method, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["--method", *method.split(), "--train", "builtin:train", "--valid", "builtin:test",
            "--valid-limit", "4", "--rounds", "1", "--targets-per-round", "2", "--train-pool",
            "4", "--steps", "2", "--eval-every", "1", "--batch-size", "2", "--refine", "5",
            "--out", str(out)]
    assert improve_commander.main(args) == 0
    pair = load_pair(out)
    shipped = load_pair(policy.EGO).commander.config.env
    assert pair.commander.config.env == dataclasses.replace(
        shipped, end_point_head="--head" in method)
    results = json.loads((out / "results.json").read_text())
    assert results["method"] == method.split()[0]
    assert results["valid/rel_l2"] <= results["rows"][0]["valid/rel_l2"]
    assert "| 2 |" in (out / "results.md").read_text()
    assert improve_commander.main(args[:-1] + [str(tmp_path / "again"), "--ckpt",
                                               str(tmp_path / "nowhere")]) == 2
    assert "error:" in capsys.readouterr().err


def test_endpoint_precision_measures_distances_and_jitter(tmp_path, capsys):
    out = tmp_path / "precision.json"
    assert endpoint_precision.main(["--targets", "builtin:test", "--limit", "2",
                                    "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["distance/rms_px"] >= row["distance/median_px"] >= 0.0
    assert row["distance/p90_px"] > 0.0  # the shipped policy's end points are not exact
    jitter = [row[f"jitter/policy/{s:g}px"] for s in endpoint_precision.SIGMAS]
    assert all(0.0 < j < 2.0 for j in jitter) and jitter[-1] > jitter[0]
    assert "| pretrained |" in out.with_suffix(".md").read_text()
    assert endpoint_precision.main(["--ckpt", str(tmp_path / "nowhere"), "--targets",
                                    "builtin:test", "--limit", "2", "--out", str(out)]) == 2
    assert "error:" in capsys.readouterr().err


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
