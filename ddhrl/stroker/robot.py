"""UR5e holding a spring-loaded pen: kinematics and scene constants, in pure JAX.

Frames and units (used by ``xml/ur5e_pen.xml``, ``ddhrl.stroker.env`` and the tests):
  * metres and radians; the world frame is the robot's base frame (DH frame 0): z up, the
    base mounted on the table, the drawing surface (the paper's top) at z = 0;
  * the drawing area is a 21 x 21 cm square on the table top centred at ``DRAWING_CENTRE``.
    The Commander's canvas maps onto it with image x -> world +x and image y (down) ->
    world -y, so "up" on the canvas is away from the robot, which stands at the page's
    bottom edge like a person sitting at a desk (``canvas_to_world``);
  * the pen axis points from the flange to the tip along the flange's +z; its tip sits
    ``TIP_OFFSET`` m out from the flange when the spring is relaxed, and it slides back
    into its case by up to ``PEN_TRAVEL`` m when pressed.

Kinematics: standard Denavit-Hartenberg parameters as published by Universal Robots for the
UR5e ("DH parameters for calculations of kinematics and dynamics"), with no joint offsets:
link i is ``Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``. The MuJoCo bodies use the same frames
(tests/test_scene.py checks the two agree to 1e-6 m).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.stroker.precision import at_physics_precision

DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])

JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
"""Arm joints in DH order, as named in the scene XML (joints and their servos)."""
JOINT_LIMITS = np.array([2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi])
"""Symmetric joint ranges ``|q_i| <= JOINT_LIMITS[i]`` of the UR5e (elbow +-pi, others +-2pi)."""

TIP_OFFSET = 0.205
"""Flange-to-pen-tip distance along the flange z axis with the pen spring relaxed (m): the
2F-85 with its coupling reaches 0.15 m, the pen case ends at 0.19 m and the pen sticks out of
the case by ``PEN_TRAVEL``."""
PEN_TRAVEL = 0.015
"""How far the pen can slide back into its case (m); beyond it the case itself hits the paper."""

SURFACE_Z = 0.0
"""Height of the drawing surface (the table top with the paper on it)."""
DRAWING_CENTRE = np.array([0.0, 0.5])
"""World (x, y) of the drawing area's centre: 0.5 m in front of the base axis, where the
arm reaches every corner with its elbow up and its wrist well clear of the table."""

PREFERRED_PEN_ANGLES = np.array([np.deg2rad(15.0), 0.0])
"""Preferred pen orientation ``(gamma, psi)`` (see ``pen_angles``): the pen leans 15 degrees
back towards the robot, as a person's pen leans towards the writer, and is not tilted
sideways."""

SAFETY_RADII = np.array([0.075, 0.06, 0.06, 0.05, 0.05, 0.05, 0.012])
"""Clearance above the surface required of the points ``safety_points`` returns: the link
radii around the joint frames 1..6 and the gripper's fingertips."""
FINGERTIP_OFFSET = 0.15
"""Flange-to-fingertip distance of the closed 2F-85 along the flange z axis (m)."""

INITIAL_POSES = np.array(
    [
        [-1.7555, -1.6002, 2.4851, -2.7132, -1.5232, -0.1785],
        [-1.9602, -1.6238, 2.5014, -2.6913, -1.4724, -0.3773],
        [-2.1490, -1.6129, 2.4828, -2.6614, -1.4289, -0.5625],
        [-1.7236, -1.4372, 2.3082, -2.7007, -1.5314, -0.1477],
        [-1.8928, -1.4526, 2.3230, -2.6901, -1.4888, -0.3118],
        [-2.0530, -1.4445, 2.3073, -2.6666, -1.4505, -0.4681],
        [-1.7013, -1.2962, 2.1207, -2.6550, -1.5371, -0.1261],
        [-1.8456, -1.3076, 2.1344, -2.6499, -1.5005, -0.2659],
        [-1.9844, -1.3008, 2.1204, -2.6310, -1.4666, -0.4010],
    ]
)
"""Nine start poses (rad): the pen tip ``LIFT`` above a 3 x 3 grid of points 7 cm apart
around the drawing area's centre (rows from the page's bottom edge, near the robot, to its
top; columns left to right), the pen at ``PREFERRED_PEN_ANGLES``, elbow up, the gripper's
fingers parallel to the page's x axis. Found by damped least-squares inverse kinematics from
an elbow-up seed and rounded to 1e-4 rad (tests check the tip and the pen angles)."""
INITIAL_POSE_GRID = 0.07
"""Spacing of the initial poses' 3 x 3 grid of tip positions (m)."""
LIFT = 0.015
"""Height of a lifted pen tip above the surface (m); the initial poses' tip height."""


def dh_transform(theta: jax.Array, d: float, a: float, alpha: float) -> jax.Array:
    """``Rz(theta) Tz(d) Tx(a) Rx(alpha)`` as a 4x4 homogeneous matrix."""
    # Each entry is cos(theta), sin(theta) or 1 times a constant: three constant matrices keep
    # the traced program to a few operations (forward kinematics is traced inside every
    # Jacobian, IK iteration and stroke).
    ca, sa = np.cos(alpha), np.sin(alpha)
    by_cos = np.array([[1, 0, 0, a], [0, ca, -sa, 0], [0, 0, 0, 0], [0, 0, 0, 0]])
    by_sin = np.array([[0, -ca, sa, 0], [1, 0, 0, a], [0, 0, 0, 0], [0, 0, 0, 0]])
    fixed = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, sa, ca, d], [0, 0, 0, 1]])
    dtype = jnp.result_type(theta, float)
    return (jnp.cos(theta) * by_cos.astype(dtype) + jnp.sin(theta) * by_sin.astype(dtype)
            + fixed.astype(dtype))


@at_physics_precision
def link_frames(q: jax.Array) -> jax.Array:
    """World poses ``(6, 4, 4)`` of DH frames 1..6 for joint angles ``q`` (6,); frame 6 is the
    flange. Its chain of products is traced at ``ddhrl.stroker.precision.PHYSICS``."""
    frames = []
    pose = jnp.eye(4, dtype=q.dtype)
    for i in range(6):
        pose = pose @ dh_transform(q[i], DH_D[i], DH_A[i], DH_ALPHA[i])
        frames.append(pose)
    return jnp.stack(frames)


def flange_pose(q: jax.Array) -> jax.Array:
    """World pose ``(4, 4)`` of the tool flange (DH frame 6)."""
    return link_frames(q)[-1]


def pen_axis(flange: jax.Array) -> jax.Array:
    """Unit vector from the pen tip towards its back end (i.e. minus the flange z axis)."""
    return -flange[:3, 2]


def pen_angles(axis: jax.Array) -> jax.Array:
    """The pen's Euler angles ``(gamma, psi)`` (rad) from its tip-to-back unit ``axis``.

    The pen's frame relative to an upright pen is ``Rx(gamma) Ry(psi) Rz(phi)`` (intrinsic
    x-y'-z''), so its axis is ``(sin psi, -sin gamma cos psi, cos gamma cos psi)``. The spin
    ``phi`` about the pen's own axis is dropped: a pen is round. The pair is singular only for
    a horizontal pen, far from any drawing pose, unlike z-y-z angles at the upright pen.
    """
    return jnp.stack([jnp.arctan2(-axis[1], axis[2]), jnp.arcsin(jnp.clip(axis[0], -1.0, 1.0))])


def nominal_tip(flange: jax.Array) -> jax.Array:
    """World position of the pen tip with the spring relaxed."""
    return flange[:3, 3] + TIP_OFFSET * flange[:3, 2]


def pressed_tip(nominal: jax.Array, axis: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Quasi-static spring pen: ``(tip, retraction)`` when the relaxed tip is at ``nominal``.

    A tip that would be below the surface slides back along the pen ``axis`` until it rests on
    the surface. The returned retraction is not clipped, so that callers can tell a pen pushed
    past ``PEN_TRAVEL`` (its case then hits the paper: unsafe); the tip stops at the travel.
    """
    depth = SURFACE_Z - nominal[2]
    retraction = jnp.maximum(depth / jnp.maximum(axis[2], 1e-6), 0.0)
    return nominal + jnp.minimum(retraction, PEN_TRAVEL) * axis, retraction


def safety_points(frames: jax.Array) -> jax.Array:
    """Points ``(7, 3)`` that must stay ``SAFETY_RADII`` above the surface: the origins of the
    joint frames 1..6 and the gripper's fingertips."""
    fingertip = frames[-1, :3, 3] + FINGERTIP_OFFSET * frames[-1, :3, 2]
    return jnp.concatenate([frames[:, :3, 3], fingertip[None]], axis=0)


def canvas_to_world(xy_px: jax.Array, canvas_px: int, metres_per_px: float) -> jax.Array:
    """World (x, y) of canvas point ``xy_px`` (image coordinates, y down) on the drawing area."""
    centred = (xy_px - 0.5 * canvas_px) * metres_per_px
    return jnp.asarray(DRAWING_CENTRE) + centred * jnp.array([1.0, -1.0])


def world_to_canvas(xy: jax.Array, canvas_px: int, metres_per_px: float) -> jax.Array:
    """Inverse of ``canvas_to_world``."""
    centred = (xy - jnp.asarray(DRAWING_CENTRE)) * jnp.array([1.0, -1.0])
    return centred / metres_per_px + 0.5 * canvas_px
