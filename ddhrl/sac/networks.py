"""SAC networks (Flax Linen): tanh-squashed Gaussian actor and twin Q critic.

Both take an observation of a fixed per-sample shape ``obs_shape`` with any leading batch
axes. The encoder is a config choice: "mlp" flattens the observation; "cnn" runs a small
VALID-padded conv stack on (H, W, C) images and flattens its output; "ego" applies a feature
function the env supplies (``features``: the Commander's pen-centred views). The MLP head
follows. SAC knows no env: ``make_sac`` hands the networks the env's ``features``.
With ``encoder="mlp"`` the networks equal Brax's ``make_sac_networks`` (same widths, ReLU,
lecun-uniform kernels, zero biases, ``softplus(.) + min_std`` scale), so benchmarks compare
like with like.

With ``config.fused_passes`` the two critics are one ``nn.vmap``-ed module: their parameters
are stacked on a leading axis of size 2 and evaluated as batched matmuls, half the kernels
of two separate MLPs; otherwise they are two MLPs, as in Brax (faster on CPU).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from ddhrl.sac.config import SACConfig

_KERNEL_INIT = nn.initializers.lecun_uniform()
NUM_CRITICS = 2


class MLP(nn.Module):
    """Dense layers with ReLU between them (not after the last unless ``activate_final``)."""

    widths: Sequence[int]
    activate_final: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for i, width in enumerate(self.widths):
            x = nn.Dense(width, kernel_init=_KERNEL_INIT, name=f"dense_{i}")(x)
            if i < len(self.widths) - 1 or self.activate_final:
                x = nn.relu(x)
        return x


class Encoder(nn.Module):
    """Maps observations (..., *obs_shape) to flat features (..., F)."""

    obs_shape: tuple[int, ...]
    kind: str
    features: Callable[[jax.Array], jax.Array] | None = None
    """One observation -> flat features (``kind="ego"``), e.g. ``CommanderEnv.features``; or a
    Module on a batch ``(N, *obs_shape) -> (N, F)``, for features with parameters of their own."""
    channels: Sequence[int] = ()
    kernels: Sequence[int] = ()
    strides: Sequence[int] = ()

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        batch_shape = obs.shape[: obs.ndim - len(self.obs_shape)]
        x = obs.astype(jnp.float32)
        if self.kind == "cnn":
            x = x.reshape((-1, *self.obs_shape))
            layers = zip(self.channels, self.kernels, self.strides, strict=True)
            for i, (channels, kernel, stride) in enumerate(layers):
                x = nn.Conv(
                    channels, (kernel, kernel), (stride, stride), padding="VALID", name=f"conv_{i}"
                )(x)
                x = nn.relu(x)
        elif self.kind == "ego":
            x = x.reshape((-1, *self.obs_shape))
            x = self.features(x) if isinstance(self.features, nn.Module) else jax.vmap(
                self.features)(x)
        return x.reshape((*batch_shape, -1))


def encoder_from_config(obs_shape: tuple[int, ...], config: SACConfig,
                        features: Callable[[jax.Array], jax.Array] | None = None) -> Encoder:
    if config.encoder in ("cnn", "ego") and len(obs_shape) != 3:
        raise ValueError(
            f"encoder {config.encoder!r} needs (H, W, C) observations, got shape {obs_shape}"
        )
    if config.encoder == "ego" and features is None:
        raise ValueError("encoder 'ego' needs the env's feature function (its env has none)")
    return Encoder(
        obs_shape=obs_shape,
        kind=config.encoder,
        features=features if config.encoder == "ego" else None,
        channels=config.cnn_channels,
        kernels=config.cnn_kernels,
        strides=config.cnn_strides,
    )


class Actor(nn.Module):
    """Returns (loc, scale) of the pre-tanh Gaussian over actions."""

    encoder: Encoder
    hidden: Sequence[int]
    action_size: int
    min_std: float
    head: nn.Module | None = None
    """``head(obs, loc) -> loc``: the env's head after the MLP (e.g. the Commander's
    ``EndPointHead``), or None."""

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        features = self.encoder(obs)
        out = MLP((*self.hidden, 2 * self.action_size))(features)
        loc, raw_scale = jnp.split(out, 2, axis=-1)
        if self.head is not None:
            loc = self.head(obs, loc)
        return loc, nn.softplus(raw_scale) + self.min_std


class Critic(nn.Module):
    """One soft Q function Q(s, a) -> (...,); with ``encoder`` None, ``obs`` is already the
    flat features (an encoder the twin critics share)."""

    encoder: Encoder | None
    hidden: Sequence[int]
    interaction: nn.Module | None = None
    """``interaction(obs, action) -> (..., K)``: the env's features of observation and action
    together, beside them at the MLP's input (e.g. the Stroker's ``GoalActionInteraction``);
    ``obs`` is what this critic receives (the encoded features with a shared encoder)."""

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        encoded = obs if self.encoder is None else self.encoder(obs)
        inputs = [encoded, action]
        if self.interaction is not None:
            inputs.append(self.interaction(obs, action))
        return MLP((*self.hidden, 1))(jnp.concatenate(inputs, axis=-1))[..., 0]


# Params with a leading axis of NUM_CRITICS, evaluated as batched matmuls.
_StackedCritics = nn.vmap(
    Critic,
    variable_axes={"params": 0},
    split_rngs={"params": True},
    in_axes=None,
    out_axes=-1,
    axis_size=NUM_CRITICS,
)


class TwinCritic(nn.Module):
    """Two critics; output (..., 2). ``stacked``: one batched module (fewer kernels, for
    GPUs) rather than two (plain matmuls, faster on a CPU); ``shared_encoder``: one encoder
    for both (computed once) rather than one each."""

    encoder: Encoder
    hidden: Sequence[int]
    stacked: bool
    shared_encoder: bool = False
    interaction: nn.Module | None = None
    """Each critic's ``Critic.interaction`` (a copy with parameters of its own), or None."""

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        encoder = self.encoder
        if self.shared_encoder:
            obs, encoder = encoder(obs), None

        def interaction():
            return None if self.interaction is None else self.interaction.clone(parent=None)

        if self.stacked:
            return _StackedCritics(_unbound_copy(encoder), self.hidden, interaction(),
                                   name="critics")(obs, action)
        q = [Critic(_unbound_copy(encoder), self.hidden, interaction(), name=f"critic_{i}")(
            obs, action) for i in range(NUM_CRITICS)]
        return jnp.stack(q, axis=-1)


def _unbound_copy(encoder: Encoder | None) -> Encoder | None:
    """A copy of the encoder prototype with parameters of its own: its feature Module (a
    learned surround) copied too, which a plain ``clone`` would leave shared."""
    if encoder is None:
        return None
    features = encoder.features
    if isinstance(features, nn.Module):
        features = features.clone(parent=None)
    return encoder.clone(parent=None, features=features)


class SACNetworks(NamedTuple):
    actor: Actor
    critic: nn.Module
    obs_shape: tuple[int, ...]
    action_size: int


def make_networks(
    obs_shape: tuple[int, ...], action_size: int, config: SACConfig,
    features: Callable[[jax.Array], jax.Array] | None = None,
    action_head: nn.Module | None = None,
    critic_interaction: nn.Module | None = None,
) -> SACNetworks:
    """Actor and twin critic for observations of ``obs_shape``; ``features`` is the env's
    feature function, used by the "ego" encoder, ``action_head`` the env's head after the
    actor's MLP (``Actor.head``), ``critic_interaction`` its critics' features of observation
    and action (``Critic.interaction``)."""
    return SACNetworks(
        actor=Actor(
            encoder=encoder_from_config(obs_shape, config, features),
            hidden=config.hidden,
            action_size=action_size,
            min_std=config.min_std,
            head=action_head,
        ),
        critic=TwinCritic(
            encoder=encoder_from_config(obs_shape, config, features),
            hidden=config.hidden,
            stacked=config.fused_passes,
            shared_encoder=config.share_critic_encoder,
            interaction=critic_interaction,
        ),
        obs_shape=obs_shape,
        action_size=action_size,
    )


def init_params(networks: SACNetworks, key: jax.Array, obs_dtype=jnp.float32):
    """Returns (actor_params, critic_params)."""
    key_actor, key_critic = jax.random.split(key)
    obs = jnp.zeros((1, *networks.obs_shape), obs_dtype)
    action = jnp.zeros((1, networks.action_size))
    return (
        networks.actor.init(key_actor, obs),
        networks.critic.init(key_critic, obs, action),
    )


_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def tanh_log_det_jacobian(pre_tanh: jax.Array) -> jax.Array:
    """log |d tanh(u)/du| = log(1 - tanh(u)^2), in a form that stays finite for large |u|."""
    return 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))


def squash(loc: jax.Array, scale: jax.Array, eps: jax.Array) -> tuple[jax.Array, jax.Array]:
    """a = tanh(loc + scale * eps) for standard-normal ``eps``, and its log-density log pi(a|s).

    The density of the squashed action is the Gaussian density of u = loc + scale * eps minus
    the log-Jacobian of tanh, summed over action dimensions (SAC paper, appendix C).
    """
    pre_tanh = loc + scale * eps
    gaussian_log_prob = -0.5 * jnp.square(eps) - jnp.log(scale) - _HALF_LOG_2PI
    log_prob = jnp.sum(gaussian_log_prob - tanh_log_det_jacobian(pre_tanh), axis=-1)
    return jnp.tanh(pre_tanh), log_prob


def sample_action(loc: jax.Array, scale: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample of the tanh-squashed Gaussian and its log-density."""
    return squash(loc, scale, jax.random.normal(key, loc.shape, loc.dtype))


def deterministic_action(loc: jax.Array) -> jax.Array:
    """Mode of the pre-tanh Gaussian, squashed: the action used for evaluation."""
    return jnp.tanh(loc)


def make_policy(networks: SACNetworks, deterministic: bool = True):
    """Returns ``policy(actor_params, obs, key) -> action`` in [-1, 1]^A for deployment."""

    def policy(actor_params, obs: jax.Array, key: jax.Array) -> jax.Array:
        loc, scale = networks.actor.apply(actor_params, obs)
        if deterministic:
            return deterministic_action(loc)
        return sample_action(loc, scale, key)[0]

    return policy
