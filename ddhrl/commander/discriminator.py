"""The Commander's learned reward: a target-conditioned SN-GAN discriminator (paper Eq. 1).

``d(V, I)`` scores how much the canvas ``V`` looks like the target ``I``; the Commander's reward
is ``r_t = d(V_t, I) - d(V_{t-1}, I)``, so an episode's return telescopes to
``d(V_T, I) - d(V_0, I)``. ``d`` is trained at the same time as the Commander on real pairs
``(I, I)`` and fake pairs ``(V, I)``, ``V`` a canvas from the Commander's rollouts.

Choices (each a ``DiscriminatorConfig`` field):

* **Network**: strided 4x4 convs (42 -> 21 -> 11 -> 6 -> 3) with leaky-ReLU(0.1) and a linear
  head, every kernel spectrally normalised (Miyato et al. 2018) with Flax Linen's
  ``nn.SpectralNorm`` (one power iteration per training call, ``u`` kept in the ``spectral``
  collection; a conv kernel is normalised as its ``(kh*kw*cin, cout)`` matrix, as in SN-GAN).
  Input: the canvas and target planes, mapped to [-1, 1] (blurred first by ``input_blur``).
* **Loss**: ``"hinge"`` (SN-GAN's) by default; ``"wgan"`` is the critic loss of Learning to
  Paint with spectral normalisation in place of its gradient penalty; ``"wgan-gp"`` adds the
  penalty back (``gp_weight * (|grad d| - 1)^2`` at pairs on the straight line between each
  fake pair and its real one, Gulrajani et al. 2017). A unit gradient along that line makes
  ``d(I, I) - d(V, I)`` approach the distance from ``V`` to ``I``, so ``d`` grades closeness
  rather than only telling ``V != I``. The points on the line are evenly spaced over the
  batch (no random key, so the update's signature stays that of the other losses).
* **Reward network**: ``reward_params="polyak"`` (default) scores with a Polyak average of the
  weights (``tau = 0.001``, Learning to Paint's ``target_netD``), so the Commander's reward
  drifts slowly while ``d`` trains; ``"online"`` scores with the current weights, to show the
  difference. The average's power-iteration vectors are refreshed on every update, so it is
  spectrally normalised as well as the online network.
* Adam with ``b1 = 0.5`` (GAN practice; Learning to Paint's ``(0.5, 0.999)``, lr 3e-4).

Everything here is a pure function of a ``DiscriminatorState`` pytree, so ``update`` and
``reward`` run inside a jitted (SAC) training step. A learner works on replay batches of
Commander observations with the two ``*_from_obs`` entry points: each gradient step
relabels the sampled transitions with the current reward network (rewards never go stale in
the replay, as in Learning to Paint) and trains ``d`` on the sampled next canvases. This needs
``next_obs`` to be the observation the action led to, not the next episode's first one.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from ddhrl.commander.config import DiscriminatorConfig
from ddhrl.commander.encoders import canvas_and_target
from ddhrl.core.quality import gaussian_blur

SPECTRAL = "spectral"
"""Flax collection that holds the spectral-norm power-iteration state (``u``, ``sigma``)."""

INIT_POWER_ITERATIONS = 100
"""Power iterations run by ``init`` so that spectral normalisation holds from the first update."""


class Discriminator(nn.Module):
    """``d(V, I)``: one score per (canvas, target) pair of ``(B, H, W)`` images."""

    channels: Sequence[int]
    power_iterations: int = 1
    input_blur: float = 0.0

    @nn.compact
    def __call__(self, canvas: jax.Array, target: jax.Array, update_stats: bool) -> jax.Array:
        def sn(layer):
            return nn.SpectralNorm(
                layer, n_steps=self.power_iterations, collection_name=SPECTRAL
            )

        if self.input_blur > 0:
            canvas, target = (gaussian_blur(x, self.input_blur) for x in (canvas, target))
        x = 2.0 * jnp.stack([canvas, target], axis=-1) - 1.0
        for c in self.channels:
            x = sn(nn.Conv(c, (4, 4), strides=(2, 2), padding="SAME"))(x, update_stats=update_stats)
            x = nn.leaky_relu(x, 0.1)
        x = x.reshape(x.shape[0], -1)
        return sn(nn.Dense(1))(x, update_stats=update_stats)[:, 0]


@struct.dataclass
class DiscriminatorState:
    params: dict
    spectral: dict
    """Power-iteration state of ``params``."""
    avg_params: dict
    """Polyak average of ``params`` (the reward network under ``reward_params="polyak"``)."""
    avg_spectral: dict
    """Power-iteration state of ``avg_params``."""
    opt_state: optax.OptState
    steps: jax.Array


def _network(config: DiscriminatorConfig) -> Discriminator:
    return Discriminator(config.channels, config.power_iterations, config.input_blur)


def _optimizer(config: DiscriminatorConfig) -> optax.GradientTransformation:
    return optax.adam(config.learning_rate, b1=config.b1, b2=config.b2)


def _refresh_spectral(net: Discriminator, params, spectral, image: jax.Array):
    """``spectral`` after one training call's power iterations on ``params``.

    Power iteration depends on the weights only, so one ``(1, H, W)`` image suffices.
    """
    _, new_vars = net.apply(
        {"params": params, SPECTRAL: spectral}, image, image, update_stats=True,
        mutable=[SPECTRAL],
    )
    return new_vars[SPECTRAL]


def init(config: DiscriminatorConfig, key: jax.Array, shape: tuple[int, int]) -> DiscriminatorState:
    """Fresh state for ``(H, W)`` = ``shape`` images; the average starts equal to the online net.

    The power iteration is run to convergence here (``INIT_POWER_ITERATIONS``): from a random
    ``u`` one iteration per update underestimates the largest singular value for the first
    updates, i.e. ``d`` would start out not 1-Lipschitz per layer.
    """
    net = _network(config)
    blank = jnp.zeros((1, *shape), jnp.float32)
    variables = net.init(key, blank, blank, update_stats=False)
    params = variables["params"]
    spectral = jax.lax.fori_loop(
        0, INIT_POWER_ITERATIONS,
        lambda _, sp: _refresh_spectral(net, params, sp, blank), variables[SPECTRAL],
    )
    return DiscriminatorState(
        params=params,
        spectral=spectral,
        avg_params=params,
        avg_spectral=spectral,
        opt_state=_optimizer(config).init(params),
        steps=jnp.zeros((), jnp.int32),
    )


def _loss(config: DiscriminatorConfig, real: jax.Array, fake: jax.Array) -> jax.Array:
    if config.loss == "hinge":
        return jnp.mean(jax.nn.relu(1.0 - real)) + jnp.mean(jax.nn.relu(1.0 + fake))
    return jnp.mean(fake) - jnp.mean(real)


def _gradient_penalty(net: Discriminator, variables, canvases: jax.Array,
                      targets: jax.Array) -> jax.Array:
    """Mean ``(|grad d| - 1)^2`` over both input planes at pairs between ``(V, I)`` and
    ``(I, I)``, the ``k``-th of ``B`` a fraction ``(k + 1/2) / B`` of the way to the real."""
    batch = targets.shape[0]
    frac = ((jnp.arange(batch) + 0.5) / batch)[:, None, None]
    between = frac * targets + (1.0 - frac) * canvases

    def total(canvas, target):
        return jnp.sum(net.apply(variables, canvas, target, update_stats=False))

    grad_canvas, grad_target = jax.grad(total, argnums=(0, 1))(between, targets)
    norms = jnp.sqrt(jnp.sum(grad_canvas**2 + grad_target**2, axis=(1, 2)) + 1e-12)
    return jnp.mean((norms - 1.0) ** 2)


def update(
    config: DiscriminatorConfig,
    state: DiscriminatorState,
    canvases: jax.Array,
    targets: jax.Array,
    axis_name: str | None = None,
) -> tuple[DiscriminatorState, dict[str, jax.Array]]:
    """One gradient step on real pairs ``(I, I)`` and fake pairs ``(V, I)``; both ``(B, H, W)``.

    Under data parallelism (``shard_map`` / ``pmap`` / ``vmap`` over ``axis_name``, each device
    holding an equal share of the batch) gradients and metrics are averaged over
    ``axis_name``, so replicated states stay equal. Returns the new state and
    ``discriminator/...`` metrics (loss, mean real and fake scores).
    """
    net = _network(config)
    batch = targets.shape[0]

    def loss_fn(params):
        # Reals and fakes in one call: one power iteration per update, shared by both halves.
        scores, new_vars = net.apply(
            {"params": params, SPECTRAL: state.spectral},
            jnp.concatenate([targets, canvases]),
            jnp.concatenate([targets, targets]),
            update_stats=True,
            mutable=[SPECTRAL],
        )
        real, fake = scores[:batch], scores[batch:]
        loss = _loss(config, real, fake)
        if config.loss == "wgan-gp":
            loss = loss + config.gp_weight * _gradient_penalty(
                net, {"params": params, SPECTRAL: new_vars[SPECTRAL]}, canvases, targets)
        return loss, (new_vars[SPECTRAL], real, fake)

    (loss, (spectral, real, fake)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state.params
    )
    metrics = {
        "discriminator/loss": loss,
        "discriminator/real_score": jnp.mean(real),
        "discriminator/fake_score": jnp.mean(fake),
    }
    if axis_name is not None:
        grads, metrics = jax.lax.pmean((grads, metrics), axis_name)
    updates, opt_state = _optimizer(config).update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    avg_params = optax.incremental_update(params, state.avg_params, config.tau)
    new_state = state.replace(
        params=params,
        spectral=spectral,
        avg_params=avg_params,
        avg_spectral=_refresh_spectral(net, avg_params, state.avg_spectral, targets[:1]),
        opt_state=opt_state,
        steps=state.steps + 1,
    )
    return new_state, metrics


def score(
    config: DiscriminatorConfig, state: DiscriminatorState, canvases: jax.Array, targets: jax.Array
) -> jax.Array:
    """``d(V, I)`` per pair with the reward network chosen by ``config.reward_params``."""
    if config.reward_params == "polyak":
        variables = {"params": state.avg_params, SPECTRAL: state.avg_spectral}
    else:
        variables = {"params": state.params, SPECTRAL: state.spectral}
    return _network(config).apply(variables, canvases, targets, update_stats=False)


def reward(
    config: DiscriminatorConfig,
    state: DiscriminatorState,
    prev_canvases: jax.Array,
    canvases: jax.Array,
    targets: jax.Array,
) -> jax.Array:
    """Paper Eq. 1 per transition: ``d(V_t, I) - d(V_{t-1}, I)``; inputs ``(B, H, W)``."""
    batch = targets.shape[0]
    scores = score(
        config,
        state,
        jnp.concatenate([canvases, prev_canvases]),
        jnp.concatenate([targets, targets]),
    )
    # A reward is data for the learner, never a path for its gradients.
    return jax.lax.stop_gradient(scores[:batch] - scores[batch:])


def reward_from_obs(
    config: DiscriminatorConfig, state: DiscriminatorState, obs: jax.Array, next_obs: jax.Array
) -> jax.Array:
    """``reward`` of a batch of Commander transitions ``(B, H, W, C)`` -> ``(B,)``."""
    prev_canvases, targets = canvas_and_target(obs)
    canvases, _ = canvas_and_target(next_obs)
    return reward(config, state, prev_canvases, canvases, targets)


def update_from_obs(
    config: DiscriminatorConfig,
    state: DiscriminatorState,
    next_obs: jax.Array,
    axis_name: str | None = None,
) -> tuple[DiscriminatorState, dict[str, jax.Array]]:
    """``update`` on the canvases and targets of Commander observations ``(B, H, W, C)``."""
    canvases, targets = canvas_and_target(next_obs)
    return update(config, state, canvases, targets, axis_name)
