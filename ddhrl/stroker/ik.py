"""The Stroker's analytic step: damped Gauss-Newton inverse kinematics of one stroke.

``ik_dq(q, target, config)`` is the joint change (inside the action box) that puts what Eq. 2
scores (the pressed tip's xy, the free tip's height, the pen's Euler angles) on the target's,
in Eq. 2's units (centimetres, the height weighted by ``sqrt(z_weight)``, radians), by forward
kinematics (``ddhrl.stroker.robot``) from the joint angles alone. It is the whole of the IK baseline
(``experiments/baselines/stroker_ik.py``) and the step that ``StrokerConfig.action =
"ik_residual"`` adds the policy's residual to, so the two cannot drift apart.

Each iteration takes a damped Gauss-Newton step over the joints the box has not stopped (a
joint at its bound whose step points further out is held: its share of the motion goes to the
others), then keeps the largest of the full, half and quarter step that lowers the squared
error. Without the active set the clipped step throws away the motion of the saturated joint
and leaves the far goals short by millimetres; without the backtracking the active set
alternates between two sets on an unreachable goal and can drive the pen through the paper.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddhrl.stroker import robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.precision import at_physics_precision

ITERATIONS = 4
DAMPING = 1e-4
BACKTRACK = (1.0, 0.5, 0.25)
"""Fractions of a Gauss-Newton step tried, largest first; the first that lowers the error is
taken (none: the iteration leaves the change as it was)."""


def in_units(xy: jax.Array, z: jax.Array, config: StrokerConfig) -> jax.Array:
    """A tip's xy and height in Eq. 2's distance units, the height times ``sqrt(z_weight)``."""
    return jnp.concatenate([xy, jnp.sqrt(config.z_weight) * z]) / config.distance_unit_m


def scored(q: jax.Array, config: StrokerConfig) -> jax.Array:
    """What Eq. 2 scores at joint angles ``q``, in its units (5,): pressed tip xy and free tip
    height (``in_units``), pen Euler angles (rad)."""
    arm = robot.of(config)
    flange = arm.flange_pose(q)
    axis = robot.pen_axis(flange)
    free = arm.nominal_tip(flange)
    pressed, _ = robot.pressed_tip(free, axis)
    return jnp.concatenate([in_units(pressed[:2], free[2:], config), robot.pen_angles(axis)])


def wanted(target: jax.Array, config: StrokerConfig) -> jax.Array:
    """``scored``'s value (5,) at the target tip (3,) with the preferred pen angles."""
    return jnp.concatenate([in_units(target[:2], target[2:], config),
                            jnp.asarray(config.pen_angles)])


@at_physics_precision
def ik_dq(q: jax.Array, target: jax.Array, config: StrokerConfig,
          iterations: int = ITERATIONS, damping: float = DAMPING) -> jax.Array:
    """The joint change (n,), each within ``+-config.max_joint_delta``, that brings the stroke
    from joint angles ``q`` closest to the target tip ``target`` (3,, metres). Its Jacobian
    products and solves are traced at ``ddhrl.stroker.precision.PHYSICS``."""
    want = wanted(target, config)
    box = config.max_joint_delta
    # One forward-kinematics pass per iteration gives both the Jacobian and the value.
    scored_and_value = jax.jacfwd(lambda x: (scored(x, config),) * 2, has_aux=True)

    def cost(dq):
        return jnp.sum((want - scored(q + dq, config)) ** 2)

    def solve(jac, error):
        return jac.T @ jnp.linalg.solve(jac @ jac.T + damping * jnp.eye(len(want)), error)

    def iteration(_, carry):
        dq, best = carry
        jac, value = scored_and_value(q + dq)
        error = want - value
        step = solve(jac, error)
        held = ((dq >= box) & (step > 0)) | ((dq <= -box) & (step < 0))
        step = solve(jac * ~held[None, :], error)

        def backtrack(carry, fraction):
            dq, best, taken = carry
            candidate = jnp.clip(dq + fraction * step, -box, box)
            c = cost(candidate)
            take = ~taken & (c < best)
            return (jnp.where(take, candidate, dq), jnp.where(take, c, best), taken | take), None

        (dq, best, _), _ = jax.lax.scan(backtrack, (dq, best, jnp.zeros((), bool)),
                                        jnp.asarray(BACKTRACK, q.dtype))
        return dq, best

    # Loops, not unrolled Python: every program holding the step traces one iteration, once.
    dq = jnp.zeros_like(q)
    dq, _ = jax.lax.fori_loop(0, iterations, iteration, (dq, cost(dq)))
    return dq
