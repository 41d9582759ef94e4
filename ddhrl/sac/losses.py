"""SAC losses (Haarnoja et al. 2018, arXiv:1812.05905) as closures over networks and config.

The critic and actor losses are the standard ones, evaluated at the same (pre-update)
parameters as in Brax, and differentiated together: ``actor_critic_loss`` returns their
sum, and its gradient w.r.t. (critic, actor) parameters gives each network exactly its
own loss's gradient, because the critic target is under ``stop_gradient`` (no actor
gradient from the critic loss) and the actor loss sees the critic through
``stop_gradient(critic params)`` (no critic gradient from the actor loss). The temperature
loss reuses the actor loss's log-probabilities instead of running the policy again.

``config.fused_passes`` picks how the networks are evaluated (values and gradients agree):
  * fused: ONE actor pass on ``concat(obs, next_obs)`` and ONE critic pass vmapped over the
    stacked parameters (online, target, stop_gradient(online)) applied to (data actions,
    next actions, policy actions). Brax instead runs the actor 3 times and the critic MLPs
    6 times per step; on a GPU, where such small matmuls are launch-bound, fewer and larger
    kernels are the point. The price is backward arithmetic on rows and stacked
    parameters that get no gradient;
  * separate: three critic passes and two actor passes, no wasted backward work.

Truncated transitions are bootstrapped from their true final observation
(``discount = 1 - termination``) instead of being masked out as in Brax.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from ddhrl.sac.config import SACConfig
from ddhrl.sac.networks import SACNetworks, squash


@flax.struct.dataclass
class Transition:
    """One replay entry; leaves carry leading batch axes. ``.replace(reward=...)`` relabels."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    discount: jax.Array  # 0 on termination, 1 otherwise (truncation included)
    next_obs: jax.Array  # the observation the action led to, before any auto-reset
    extras: Any = None  # the env's ``info["achieved"]`` record of the step, for hindsight


class LossAux(NamedTuple):
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array  # mean online Q of the data actions
    log_prob: jax.Array  # (B,) log pi of the actor loss's actions, for the alpha loss


def target_entropy(config: SACConfig, action_size: int) -> float:
    if config.target_entropy is None:
        return -float(action_size)
    return float(config.target_entropy)


def make_losses(networks: SACNetworks, config: SACConfig):
    """Returns (actor_critic_loss, alpha_loss); see the module docstring."""
    entropy_target = target_entropy(config, networks.action_size)
    actor, critic = networks.actor, networks.critic

    def policy_actions(actor_params, batch: Transition, eps: jax.Array):
        """(actions, log-probs) at obs and at next_obs; ``eps`` is (2B, A) noise."""
        if config.fused_passes:
            loc, scale = actor.apply(actor_params, jnp.concatenate([batch.obs, batch.next_obs]))
            actions, log_probs = squash(loc, scale, eps)
            return jnp.split(actions, 2), jnp.split(log_probs, 2)
        eps_now, eps_next = jnp.split(eps, 2)
        now = squash(*actor.apply(actor_params, batch.obs), eps_now)
        following = squash(*actor.apply(actor_params, batch.next_obs), eps_next)
        return (now[0], following[0]), (now[1], following[1])

    def critic_values(critic_params, target_params, batch: Transition, policy_action, next_action):
        """Q(s, a_data), Q'(s', a'), frozen Q(s, a_pi); each (B, 2)."""
        frozen = jax.lax.stop_gradient(critic_params)
        if config.fused_passes:
            stacked = jax.tree.map(lambda *p: jnp.stack(p), critic_params, target_params, frozen)
            return jax.vmap(critic.apply)(
                stacked,
                jnp.stack([batch.obs, batch.next_obs, batch.obs]),
                jnp.stack([batch.action, next_action, policy_action]),
            )
        return (
            critic.apply(critic_params, batch.obs, batch.action),
            critic.apply(target_params, batch.next_obs, next_action),
            critic.apply(frozen, batch.obs, policy_action),
        )

    def actor_critic_loss(critic_params, actor_params, target_critic_params, alpha, batch, key):
        """critic_loss + actor_loss, with ``LossAux``.

        critic_loss: 0.5 * mean over batch and both critics of (Q(s, a) - y)^2 with
          y = r * reward_scale + gamma * discount * (min_i Q'_i(s', a') - alpha log pi(a'|s')),
          a' ~ pi(.|s'), Q' the target critics.
        actor_loss: mean of alpha log pi(a|s) - min_i Q_i(s, a), a ~ pi(.|s) reparameterised.
        """
        batch_size, action_size = batch.action.shape
        eps = jax.random.normal(key, (2 * batch_size, action_size), batch.action.dtype)
        (policy_action, next_action), (log_prob, next_log_prob) = policy_actions(
            actor_params, batch, eps
        )
        q_data, q_next, q_policy = critic_values(
            critic_params, target_critic_params, batch, policy_action, next_action
        )
        next_v = jnp.min(q_next, axis=-1) - alpha * next_log_prob
        target = batch.reward * config.reward_scale + config.gamma * batch.discount * next_v
        residual = q_data - jax.lax.stop_gradient(target)[..., None]
        critic_loss = 0.5 * jnp.mean(jnp.square(residual))
        actor_loss = jnp.mean(alpha * log_prob - jnp.min(q_policy, axis=-1))
        aux = LossAux(critic_loss, actor_loss, jnp.mean(q_data), log_prob)
        return critic_loss + actor_loss, aux

    def alpha_loss(log_alpha, log_prob):
        """Eq. 18: mean of -alpha (log pi + target entropy), gradient only through alpha."""
        alpha = jnp.exp(log_alpha)
        return jnp.mean(alpha * jax.lax.stop_gradient(-log_prob - entropy_target))

    return actor_critic_loss, alpha_loss
