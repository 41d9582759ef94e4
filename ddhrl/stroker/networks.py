"""The Stroker's goal-linear networks: joint changes and tip motion linear in what moves them.

Locally, the joint change that moves the pen tip by ``d`` is ``J(q)^+ d``: a product of a
function of the pose and the displacement. A ReLU MLP on ``[q, goal]`` can only approximate
that product piecewise, and a millimetre on a 21 cm canvas asks for it to a part in a few
hundred; its error grows with every pose and displacement it must tile. The head adds the
product as structure: ``loc + G(q, down) [2 dx - 1, 2 dy - 1]``, with the n x 2 gain matrix
``G`` an MLP of the pose and the pen flag, learned by SAC with the rest of the actor (its
output layer starts at zero, so the actor starts as the plain MLP). Nothing in it is forward
kinematics: the gains are learned, the input is the paper's observation.

The critic meets the same product from the other side: Eq. 2 is a cone in the miss
``FK(q + dq) - target``, about ``J(q) dq - M d`` for a small stroke, which its MLP on
``[q, goal, action]`` must otherwise tile as finely. ``GoalActionInteraction`` hands each
critic ``K`` learned features ``A(q, down) a - B(q, down) d + c(q, down)``: where the gains
learn the Jacobian's and the canvas's rows, a feature is a component of the miss, and Q is a
simple function of it. Also learned from the reward alone: no kinematics in the critic.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from ddhrl.sac.networks import MLP
from ddhrl.stroker.config import StrokerConfig


class GoalLinearHead(nn.Module):
    """Maps pre-tanh ``loc (..., n)`` for observations ``(..., n + 3 + F)`` of an arm of
    ``joints`` joints to ``loc + G(q, down) d``: ``d`` the goal's displacement in half-squares,
    ``G`` (n x 2)."""

    joints: int
    hidden: Sequence[int] = (128, 128)

    @nn.compact
    def __call__(self, obs: jax.Array, loc: jax.Array) -> jax.Array:
        pose, displacement = _pose_and_displacement(obs, self.joints)
        hidden = MLP(tuple(self.hidden), activate_final=True, name="pose")(pose)
        gains = nn.Dense(self.joints * 2, kernel_init=nn.initializers.zeros,
                         name="gains")(hidden)
        gains = gains.reshape((*gains.shape[:-1], self.joints, 2))
        return loc + jnp.einsum("...ij,...j->...i", gains, displacement)


class GoalActionInteraction(nn.Module):
    """``features`` critic inputs ``A(q, down) a - B(q, down) d + c(q, down)`` for observations
    ``(..., n + 3 + F)`` and actions ``(..., n)`` of an arm of ``joints`` joints: ``A`` (K x n),
    ``B`` (K x 2), ``c`` (K) MLPs of the pose and pen flag, ``d`` the goal's displacement in
    half-squares."""

    joints: int
    features: int = 16
    hidden: Sequence[int] = (128, 128)

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        pose, displacement = _pose_and_displacement(obs, self.joints)
        hidden = MLP(tuple(self.hidden), activate_final=True, name="pose")(pose)
        k, n = self.features, self.joints
        action_gains = nn.Dense(k * n, name="action_gains")(hidden)
        goal_gains = nn.Dense(k * 2, name="goal_gains")(hidden)
        offset = nn.Dense(k, name="offset")(hidden)
        batch = hidden.shape[:-1]
        moved = jnp.einsum("...ij,...j->...i", action_gains.reshape((*batch, k, n)), action)
        asked = jnp.einsum("...ij,...j->...i", goal_gains.reshape((*batch, k, 2)), displacement)
        return moved - asked + offset


def _pose_and_displacement(obs: jax.Array, joints: int) -> tuple[jax.Array, jax.Array]:
    """``([q, pen flag] (..., n + 1), the goal's displacement in half-squares (..., 2))``."""
    obs = obs.astype(jnp.float32)
    down = (obs[..., joints:joints + 1] > 0.5).astype(jnp.float32)
    displacement = obs[..., joints + 1:joints + 3]
    return jnp.concatenate([obs[..., :joints], down], axis=-1), 2.0 * displacement - 1.0


def critic_interaction(config: StrokerConfig) -> GoalActionInteraction | None:
    """The Stroker critics' interaction for its config (``StrokerConfig.goal_action_critic``)."""
    return GoalActionInteraction(config.joint_count) if config.goal_action_critic else None


def action_head(config: StrokerConfig) -> GoalLinearHead | None:
    """The Stroker actor's head for its config (``StrokerConfig.goal_linear_head``), or None."""
    return GoalLinearHead(config.joint_count) if config.goal_linear_head else None
