"""The Commander's policy fitted to its own refined plans (behaviour cloning, DAgger-style).

Test-time refinement (``ddhrl.commander.refine``) takes the policy's plan most of the way to the
best sketch its action space holds, at a few hundred times the policy's cost; distillation fits the
policy to those plans. Each round, the current policy plans a sketch for each of a fresh set of
training targets (one deterministic episode from ``CommanderEnv.reset_to``'s pen, as
evaluation and deployment start), each plan is refined, the refined plan is replayed on the
canvas to record the observation before each of its strokes, and the actor is fitted to the
refined actions at those observations: a logistic loss on its pen-down decision and the
squared error of its deterministic end point (``tanh`` of the Gaussian's mean; the scale head
is left as it is). The demonstrations of every round are kept, so later rounds add the states
that the changed policy reaches.

With ``teacher="stroke"`` the demonstrations are instead the policy's own closed-loop episode
with each pen-down stroke's end point corrected on the spot (``refine.refine_stroke``: a few
gradient steps on that stroke's ink alone), the corrected strokes executed: each demonstrated
action depends only on the observation it is taken from, which a refined plan's does not (its
strokes are placed for the strokes that follow them), so the policy can fit it. Each round the
corrected policy is the current one's, so the teacher improves with its student. An MLP on
the "ego" features does not reach its teacher's precision (a fraction of a pixel, which pixel L2
on thin lines asks for); ``fit="head"`` fits only a convolutional ``EndPointHead`` added after it
(``policy.with_end_point_head``), which can.

``distill(policy, train, valid, config)`` returns the actor whose policy alone scored the best
rel-L2 on the validation targets (the policy it started from included), so distilling never
returns a worse policy on them; ``progress_fn(step, metrics)`` receives ``clone/loss``,
``demos/policy_rel_l2`` and ``demos/refined_rel_l2`` (the round's plans before and after
refinement) and ``valid/*`` (``ddhrl.core.quality``'s measures of the policy alone).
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

TEACHERS = ("plan", "stroke")
TEACHER_REFINE = {"plan": refine.RefineConfig(),
                  "stroke": refine.RefineConfig(steps=20, learning_rate=0.1)}
"""Each teacher's default refinement: a whole plan takes hundreds of small steps, one stroke's
end point a few large ones."""


@dataclasses.dataclass(frozen=True)
class DistillConfig:
    rounds: int = 3
    """Plan, refine, fit: each round on its own training targets."""
    targets_per_round: int = 512
    steps_per_round: int = 2_000
    """Adam steps of the fit after each round's demonstrations."""
    batch_size: int = 256
    """Observations per Adam step, drawn from every round's demonstrations."""
    learning_rate: float = 1e-4
    eval_every: int = 500
    """Adam steps between validations (and after each round's last step)."""
    plan_batch: int = 32
    """Targets planned and refined at a time."""
    refine: refine.RefineConfig = refine.RefineConfig()
    """How a demonstration is refined: the whole plan, or each stroke with ``teacher="stroke"``."""
    teacher: str = "plan"
    """"plan": the policy's plan refined whole; "stroke": its episode corrected stroke by
    stroke (the module doc)."""
    fit: str = "actor"
    """The parameters fitted: the whole "actor", or only its "head" (``Actor.head``, e.g. an
    ``EndPointHead`` added by ``policy.with_end_point_head``), the rest held."""
    seed: int = 0

    def __post_init__(self):
        for name in ("rounds", "targets_per_round", "steps_per_round", "batch_size",
                     "eval_every", "plan_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"DistillConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not self.learning_rate > 0:
            raise ValueError(f"DistillConfig.learning_rate must be > 0, got {self.learning_rate}")
        if self.fit not in ("actor", "head"):
            raise ValueError(f"DistillConfig.fit must be 'actor' or 'head', got {self.fit!r}")
        if self.teacher not in TEACHERS:
            raise ValueError(f"DistillConfig.teacher must be one of {TEACHERS}, got "
                             f"{self.teacher!r}")


def make_demonstrator(env: CommanderEnv, actor, refine_config: refine.RefineConfig):
    """``demonstrate(actor_params, targets (N, H, W)) -> (observations (N, T, ...), actions
    (N, T, 3), policy rel-L2 (N,), refined rel-L2 (N,))``, jitted: the policy's plan for each
    target, refined, and the observations before each refined stroke."""

    def one(params, target):
        start = env.reset_to(target)
        final, plan = play_episode(env, actor, params, target)
        refined = refine.refine_plan(env.config, refine_config, target,
                                     start.pipeline_state.pen, plan)

        def replay(state, action):
            return env.step(state, action), state.obs

        last, observations = jax.lax.scan(replay, start, refined)
        return (observations, refined, final.metrics["rel_l2"], last.metrics["rel_l2"])

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def make_stroke_demonstrator(env: CommanderEnv, actor, refine_config: refine.RefineConfig):
    """``make_demonstrator``'s function for ``teacher="stroke"``: the policy's episode with each
    stroke corrected by ``refine.refine_stroke`` before it is executed, the observation before
    each corrected stroke, and the rel-L2 of the policy's own episode and of the corrected one."""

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


def make_fit_step(actor, optimiser: optax.GradientTransformation):
    """``step(params, opt_state, observations, actions) -> (params, opt_state, loss)``."""

    def loss(params, observations, actions):
        loc, _ = actor.apply(params, observations)
        # The pen is down where the action's first entry is > 0, i.e. where loc[0] > 0:
        # logistic loss on that decision (tanh(x) = 2 sigmoid(2x) - 1, so 2 loc[0] is its
        # logit); squared error on the stroke's end point.
        down = jnp.sign(actions[:, 0])
        pen = jnp.mean(jax.nn.softplus(-2.0 * down * loc[:, 0]))
        end = jnp.mean(jnp.sum((deterministic_action(loc[:, 1:]) - actions[:, 1:]) ** 2, -1))
        return pen + end

    @jax.jit
    def step(params, opt_state, observations, actions):
        value, grads = jax.value_and_grad(loss)(params, observations, actions)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, value

    return step


def fit_optimiser(actor_params, config: DistillConfig) -> optax.GradientTransformation:
    """Adam on the parameters ``config.fit`` names, no change to the others."""
    adam = optax.adam(config.learning_rate)
    if config.fit == "actor":
        return adam
    if "head" not in actor_params["params"]:
        raise ValueError("DistillConfig.fit='head' needs an actor with a head "
                         "(policy.with_end_point_head)")
    labels = {"params": {name: jax.tree.map(lambda _, fit=name == "head": fit, tree)
                         for name, tree in actor_params["params"].items()}}
    return optax.multi_transform({True: adam, False: optax.set_to_zero()}, labels)


def distill(policy, train_targets: np.ndarray, valid_targets: np.ndarray,
            config: DistillConfig, progress_fn: Callable[[int, dict], None] = lambda *_: None):
    """The best-validated actor parameters (see the module doc) for ``policy``
    (``ddhrl.cli.policy.Policy`` of a Commander), and their validation measures.
    Each round takes ``targets_per_round`` of ``train_targets`` that no earlier round took,
    drawn by ``config.seed``."""
    needed = config.rounds * config.targets_per_round
    if len(train_targets) < needed:
        raise ValueError(f"distillation needs {needed} training targets, got {len(train_targets)}")
    env_config, actor = policy.config.env, policy.networks.actor
    env = CommanderEnv(train_targets[:1], env_config)
    demonstrate = {"plan": make_demonstrator, "stroke": make_stroke_demonstrator}[
        config.teacher](env, actor, config.refine)
    optimiser = fit_optimiser(policy.actor_params, config)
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
                           "demos/refined_rel_l2": float(np.concatenate(scores[1]).mean()),
                           "demos/observations": float(len(pool_obs))})
        for k in range(config.steps_per_round):
            pick = rng.integers(0, len(pool_obs), config.batch_size)
            params, opt_state, loss = fit(params, opt_state, pool_obs[pick], pool_actions[pick])
            step += 1
            if (k + 1) % config.eval_every == 0 or k + 1 == config.steps_per_round:
                progress_fn(step, best.offer(params, "clone/loss", loss, step))
    return best.params, best.measures

