"""The Stroker actor's goal-linear head: a joint change linear in the goal's displacement.

Locally, the joint change that moves the pen tip by ``d`` is ``J(q)^+ d``: a product of a
function of the pose and the displacement. A ReLU MLP on ``[q, goal]`` can only approximate
that product piecewise, and a millimetre on a 21 cm canvas asks for it to a part in a few
hundred; its error grows with every pose and displacement it must tile. The head adds the
product as structure: ``loc + G(q, down) [2 dx - 1, 2 dy - 1]``, with the 6 x 2 gain matrix
``G`` an MLP of the pose and the pen flag, learned by SAC with the rest of the actor (its
output layer starts at zero, so the actor starts as the plain MLP). Nothing in it is forward
kinematics: the gains are learned, the input is the paper's observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from ddhrl.sac.networks import MLP
from ddhrl.stroker.config import StrokerConfig

JOINTS = 6
DISPLACEMENT = slice(7, 9)


class GoalLinearHead(nn.Module):
    """Maps pre-tanh ``loc (..., 6)`` for observations ``(..., 9 + F)`` to
    ``loc + G(q, down) d``: ``d`` the goal's displacement in half-squares, ``G`` (6 x 2)."""

    hidden: Sequence[int] = (128, 128)

    @nn.compact
    def __call__(self, obs: jax.Array, loc: jax.Array) -> jax.Array:
        obs = obs.astype(jnp.float32)
        q, down = obs[..., :JOINTS], (obs[..., JOINTS:JOINTS + 1] > 0.5).astype(jnp.float32)
        displacement = 2.0 * obs[..., DISPLACEMENT] - 1.0
        pose = jnp.concatenate([q, down], axis=-1)
        hidden = MLP(tuple(self.hidden), activate_final=True, name="pose")(pose)
        gains = nn.Dense(JOINTS * 2, kernel_init=nn.initializers.zeros, name="gains")(hidden)
        gains = gains.reshape((*gains.shape[:-1], JOINTS, 2))
        return loc + jnp.einsum("...ij,...j->...i", gains, displacement)


def action_head(config: StrokerConfig) -> GoalLinearHead | None:
    """The Stroker actor's head for its config (``StrokerConfig.goal_linear_head``), or None."""
    return GoalLinearHead() if config.goal_linear_head else None
