"""The Commander's end-point head fitted to its own episodes, each stroke corrected on the spot.

An MLP on the "ego" features does not place a stroke's end point as precisely as pixel L2 on
thin lines asks for (a fraction of a pixel). The shipped Commander has a convolutional
``EndPointHead`` after its MLP (``ddhrl.deploy.policy.with_end_point_head`` adds one); this
fits that head alone, the rest of the actor held.

The demonstrations are the policy's own closed-loop episodes with each pen-down stroke's end
point corrected by a few gradient steps on that stroke's ink (``refine.refine_stroke``), the
corrected strokes executed: each demonstrated action depends only on the observation it is
taken from, so the policy can fit it. Each round the current policy is corrected, so the
teacher improves with its student; the demonstrations of every round are kept, so later rounds
add the states that the changed policy reaches. The head moves end points only (the pen-down
decision is the MLP's), so the fit is the squared error of the deterministic end point.

``fit_head(policy, train, valid, config)`` returns the actor whose policy alone scored the best
rel-L2 on the validation targets (the one it started from included), so fitting never returns
a worse policy on them; ``progress_fn(step, metrics)`` receives ``head/loss``,
``demos/policy_rel_l2`` and ``demos/corrected_rel_l2`` (the round's episodes before and after
correction) and ``valid/*`` (``ddhrl.core.quality``'s measures of the policy alone).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ddhrl.commander import refine
from ddhrl.commander.env import CommanderEnv, play_episode
from ddhrl.commander.train import BestOnValidation
from ddhrl.sac.networks import deterministic_action


@dataclasses.dataclass(frozen=True)
class HeadFitConfig:
    """How the head is fitted; the defaults are the shipped head's settings."""

    rounds: int = 3
    """Demonstrate, then fit: each round on its own training targets."""
    targets_per_round: int = 512
    steps_per_round: int = 1_000
    """Adam steps of the fit after each round's demonstrations."""
    batch_size: int = 256
    """Observations per Adam step, drawn from every round's demonstrations."""
    learning_rate: float = 1e-3
    eval_every: int = 250
    """Adam steps between validations (and after each round's last step)."""
    plan_batch: int = 32
    """Targets demonstrated at a time."""
    refine: refine.RefineConfig = refine.RefineConfig(steps=20, learning_rate=0.1)
    """How each stroke's end point is corrected: a few large steps on its own ink."""
    seed: int = 0
    """Draws the training targets, the batches and (``with_end_point_head``) the head's
    initial parameters."""

    def __post_init__(self):
        for name in ("rounds", "targets_per_round", "steps_per_round", "batch_size",
                     "eval_every", "plan_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"HeadFitConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ValueError(f"HeadFitConfig.learning_rate must be > 0, got {self.learning_rate}")


def make_stroke_demonstrator(env: CommanderEnv, actor, refine_config: refine.RefineConfig):
    """``demonstrate(actor_params, targets (N, H, W)) -> (observations (N, T, ...), actions
    (N, T, 3), policy rel-L2 (N,), corrected rel-L2 (N,))``, jitted: the policy's episode with
    each stroke corrected by ``refine.refine_stroke`` before it is executed, the observation
    before each corrected stroke, and the rel-L2 of the policy's own episode and of the
    corrected one."""

    def one(params, target):
        def corrected(state, _):
            loc, _ = actor.apply(params, state.obs[None])
            sketch = state.pipeline_state
            action = refine.refine_stroke(env.config, refine_config, sketch.canvas, sketch.pen,
                                          sketch.target, deterministic_action(loc)[0])
            return env.step(state, action), (state.obs, action)

        last, (observations, actions) = jax.lax.scan(corrected, env.reset_to(target),
                                                     length=env.config.episode_length)
        final, _ = play_episode(env, actor, params, target)
        return observations, actions, final.metrics["rel_l2"], last.metrics["rel_l2"]

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def head_optimiser(actor_params, learning_rate: float) -> optax.GradientTransformation:
    """Adam on the actor's ``head`` parameters, no change to the others."""
    if "head" not in actor_params["params"]:
        raise ValueError("fitting an end-point head needs an actor with one "
                         "(ddhrl.deploy.policy.with_end_point_head)")
    labels = {"params": {name: jax.tree.map(lambda _, fit=name == "head": fit, tree)
                         for name, tree in actor_params["params"].items()}}
    adam = optax.adam(learning_rate)
    return optax.multi_transform({True: adam, False: optax.set_to_zero()}, labels)


def make_fit_step(actor, optimiser: optax.GradientTransformation):
    """``step(params, opt_state, observations, actions) -> (params, opt_state, loss)``: one
    Adam step on the squared error of the deterministic end point (``tanh`` of the mean)."""

    def loss(params, observations, actions):
        loc, _ = actor.apply(params, observations)
        return jnp.mean(jnp.sum((deterministic_action(loc[:, 1:]) - actions[:, 1:]) ** 2, -1))

    @jax.jit
    def step(params, opt_state, observations, actions):
        value, grads = jax.value_and_grad(loss)(params, observations, actions)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, value

    return step


def fit_head(policy, train_targets: np.ndarray, valid_targets: np.ndarray,
             config: HeadFitConfig, progress_fn: Callable[[int, dict], None] = lambda *_: None):
    """The best-validated actor parameters (the module doc) for ``policy``
    (``ddhrl.deploy.policy.Policy`` of a Commander with an end-point head), and their
    validation measures. Each round takes ``targets_per_round`` of ``train_targets`` that no
    earlier round took, drawn by ``config.seed``."""
    needed = config.rounds * config.targets_per_round
    if len(train_targets) < needed:
        raise ValueError(f"fitting the head needs {needed} training targets, got "
                         f"{len(train_targets)}")
    actor = policy.networks.actor
    env = CommanderEnv(train_targets[:1], policy.config.env)
    demonstrate = make_stroke_demonstrator(env, actor, config.refine)
    optimiser = head_optimiser(policy.actor_params, config.learning_rate)
    fit = make_fit_step(actor, optimiser)
    rng = np.random.default_rng(config.seed)
    order = rng.permutation(len(train_targets))[:needed]
    params, opt_state, step = policy.actor_params, optimiser.init(policy.actor_params), 0
    best = BestOnValidation(env, actor, valid_targets, params)
    progress_fn(step, best.measures)
    observations, actions = [], []
    for r in range(config.rounds):
        targets = train_targets[order[r * config.targets_per_round:
                                      (r + 1) * config.targets_per_round]]
        scores = [[], []]
        for i in range(0, len(targets), config.plan_batch):
            chunk = jnp.asarray(targets[i:i + config.plan_batch])
            obs, acts, before, after = jax.device_get(demonstrate(params, chunk))
            observations.append(obs.reshape(-1, *obs.shape[2:]))
            actions.append(acts.reshape(-1, 3))
            scores[0].append(before)
            scores[1].append(after)
        pool_obs, pool_actions = np.concatenate(observations), np.concatenate(actions)
        progress_fn(step, {"demos/policy_rel_l2": float(np.concatenate(scores[0]).mean()),
                           "demos/corrected_rel_l2": float(np.concatenate(scores[1]).mean()),
                           "demos/observations": float(len(pool_obs))})
        for k in range(config.steps_per_round):
            pick = rng.integers(0, len(pool_obs), config.batch_size)
            params, opt_state, loss = fit(params, opt_state, pool_obs[pick], pool_actions[pick])
            step += 1
            if (k + 1) % config.eval_every == 0 or k + 1 == config.steps_per_round:
                progress_fn(step, best.offer(params, "head/loss", loss, step))
    return best.params, best.measures
