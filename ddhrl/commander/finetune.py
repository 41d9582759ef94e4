"""The Commander's policy fine-tuned by gradient descent through the canvas.

The canvas is differentiable in the strokes and the strokes in the actor's parameters, so a
whole deterministic episode of the policy is one differentiable function of them: this descends
the loss ``ddhrl.commander.refine`` refines a plan by (squared rel-L2 of the final canvas plus that
after a Gaussian blur), averaged over batches of training targets, in the policy's own parameters.
The policy keeps drawing closed-loop from its own canvases, so unlike fitting it to refined
plans (``ddhrl.commander.distill``) there is no demonstration it must reproduce.

The pen-down flag is straight-through: the canvas is drawn with the hard flag (``action[0] >
0``, the canvas the policy is evaluated on) and its gradient is that of
``sigmoid(sharpness * action[0])``. The observations are held fixed in the gradient (each
stroke is credited with its own ink, not with how it changes the later observations), which
keeps the 50-step gradient from exploding through the encoder; ``observation_gradient`` lets
it flow through them (``experiments.finetune_variants`` compares both).

``finetune(policy, train, valid, config)`` returns the actor whose policy scored the best
rel-L2 on the validation targets (the policy it started from included), and its measures;
``progress_fn(step, metrics)`` receives ``finetune/loss`` and ``valid/*``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ddhrl.commander.env import CommanderEnv, paper_action
from ddhrl.commander.refine import sketch_loss
from ddhrl.commander.train import BestOnValidation
from ddhrl.core import canvas
from ddhrl.sac.networks import deterministic_action


@dataclasses.dataclass(frozen=True)
class FinetuneConfig:
    steps: int = 600
    """Adam steps, each on one batch of training targets."""
    batch_size: int = 32
    learning_rate: float = 3e-5
    sharpness: float = 10.0
    """Slope of the pen-down flag's surrogate gradient."""
    blur_sigma: float = 1.0
    """Pixels: the loss's blurred term."""
    blur_weight: float = 1.0
    """The blurred term's weight beside the sharp one (0: the sharp rel-L2 alone)."""
    observation_gradient: bool = False
    """Differentiate through each stroke's effect on the later observations too."""
    eval_every: int = 100
    seed: int = 0

    def __post_init__(self):
        for name in ("steps", "batch_size", "eval_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"FinetuneConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not (self.learning_rate > 0 and self.sharpness > 0 and self.blur_sigma > 0):
            raise ValueError("FinetuneConfig.learning_rate, sharpness and blur_sigma must be > 0")
        if not self.blur_weight >= 0:
            raise ValueError(f"FinetuneConfig.blur_weight must be >= 0, got {self.blur_weight}")


def make_episode_loss(env: CommanderEnv, actor, config: FinetuneConfig):
    """``loss(actor_params, target) -> scalar``: the module doc's loss of one deterministic
    episode from ``env.reset_to(target)``."""
    cfg = env.config

    def loss(params, target):
        def stroke(sketch, _):
            obs = env.observe(sketch)
            if not config.observation_gradient:
                obs = jax.lax.stop_gradient(obs)
            loc, _ = actor.apply(params, obs[None])
            action = deterministic_action(loc[0])
            end, hard = canvas.stroke_end(sketch.pen, paper_action(action), cfg.half_size,
                                          cfg.shape)
            soft = jax.nn.sigmoid(config.sharpness * action[0])
            down = hard + soft - jax.lax.stop_gradient(soft)
            drawn = canvas.draw_segment(sketch.canvas, sketch.pen, end, down, cfg.pen_width)
            return sketch.replace(canvas=drawn, pen=end, step=sketch.step + 1), None

        final, _ = jax.lax.scan(stroke, env.reset_to(target).pipeline_state,
                                length=cfg.episode_length)
        return sketch_loss(target, config.blur_sigma, config.blur_weight)(final.canvas)

    return loss


def finetune(policy, train_targets: np.ndarray, valid_targets: np.ndarray,
             config: FinetuneConfig,
             progress_fn: Callable[[int, dict], None] = lambda *_: None):
    """The best-validated actor parameters (see the module doc) for ``policy``
    (``ddhrl.cli.policy.Policy`` of a Commander), and their validation measures; each step's
    batch is drawn from ``train_targets`` by ``config.seed``."""
    env = CommanderEnv(train_targets[:1], policy.config.env)
    actor = policy.networks.actor
    episode_loss = make_episode_loss(env, actor, config)
    optimiser = optax.adam(config.learning_rate)

    @jax.jit
    def step(params, opt_state, batch):
        value, grads = jax.value_and_grad(
            lambda p: jnp.mean(jax.vmap(episode_loss, in_axes=(None, 0))(p, batch)))(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, value

    rng = np.random.default_rng(config.seed)
    params, opt_state = policy.actor_params, optimiser.init(policy.actor_params)
    best = BestOnValidation(env, actor, valid_targets, params)
    progress_fn(0, best.measures)
    for k in range(1, config.steps + 1):
        batch = jnp.asarray(train_targets[rng.integers(0, len(train_targets), config.batch_size)])
        params, opt_state, loss = step(params, opt_state, batch)
        if k % config.eval_every == 0 or k == config.steps:
            progress_fn(k, best.offer(params, "finetune/loss", loss, k))
    return best.params, best.measures
