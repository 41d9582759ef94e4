"""An arm holding the spring-loaded pen: its kinematics from its MuJoCo model, in pure JAX.

``get(name)`` (``of(config)``: a config's) is an arm of ``ddhrl.stroker.arms`` as its scene
builds it: a ``Robot`` whose forward kinematics is MuJoCo's of the model, read from the
compiled model's own arrays (each body's fixed offset from its parent, each hinge's axis)
rather than typed in, and whose nine initial poses are solved by inverse kinematics from the
arm's spec when it is first asked for. Frames and units are the arms module's: metres and
radians, the world frame the arm's base frame, z up, the table top at ``arms.SURFACE_Z``.

Why not ``mjx.kinematics`` itself: forward kinematics is traced inside every Jacobian, IK
iteration, observation and safety check of the Stroker's step, and MJX's computes every body,
site and geom of the scene by quaternion products. The chain here computes the arm's links
only, each link one 4 x 4 product of constant matrices (as a DH chain would), and is checked
equal to ``mujoco.mj_kinematics`` and ``mjx.kinematics`` for every arm (tests/test_scene.py);
``experiments/bench/kinematics.py`` measures what it saves.

The pen: its axis points from the flange to the tip along the flange's +z; the tip sits
``Arm.tip_offset`` out from the flange when the spring is relaxed and slides back into its case
by up to ``arms.PEN_TRAVEL`` when pressed.
"""

from __future__ import annotations

import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ddhrl.stroker import arms
from ddhrl.stroker.arms import Arm
from ddhrl.stroker.config import StrokerConfig, scene_file
from ddhrl.stroker.precision import at_physics_precision


def pen_axis(flange: jax.Array) -> jax.Array:
    """Unit vector from the pen tip towards its back end (i.e. minus the flange z axis)."""
    return -flange[:3, 2]


def pen_angles(axis: jax.Array) -> jax.Array:
    """The pen's Euler angles ``(gamma, psi)`` (rad) from its tip-to-back unit ``axis``.

    The pen's frame relative to an upright pen is ``Rx(gamma) Ry(psi) Rz(phi)`` (intrinsic
    x-y'-z''), so its axis is ``(sin psi, -sin gamma cos psi, cos gamma cos psi)``
    (``angles_axis``). The spin ``phi`` about the pen's own axis is dropped: a pen is round.
    The pair is singular only for a horizontal pen, far from any drawing pose, unlike z-y-z
    angles at the upright pen.
    """
    return jnp.stack([jnp.arctan2(-axis[1], axis[2]), jnp.arcsin(jnp.clip(axis[0], -1.0, 1.0))])


def angles_axis(angles) -> np.ndarray:
    """The pen's tip-to-back unit axis at Euler angles ``(gamma, psi)``: ``pen_angles``'s
    inverse (NumPy, float64)."""
    gamma, psi = angles
    return np.array([np.sin(psi), -np.sin(gamma) * np.cos(psi), np.cos(gamma) * np.cos(psi)])


def pressed_tip(nominal: jax.Array, axis: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Quasi-static spring pen: ``(tip, retraction)`` when the relaxed tip is at ``nominal``.

    A tip that would be below the surface slides back along the pen ``axis`` until it rests on
    the surface. The returned retraction is not clipped, so that callers can tell a pen pushed
    past ``PEN_TRAVEL`` (its case then hits the paper: unsafe); the tip stops at the travel.
    """
    depth = arms.SURFACE_Z - nominal[2]
    retraction = jnp.maximum(depth / jnp.maximum(axis[2], 1e-6), 0.0)
    return nominal + jnp.minimum(retraction, arms.PEN_TRAVEL) * axis, retraction


STEP = 0.2
"""The largest joint change (rad) of an iteration of ``Robot.solve_pose``."""


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """4 x 4 homogeneous matrix of a MuJoCo position and unit quaternion."""
    pose = np.eye(4)
    rotation = np.zeros(9)
    mujoco.mju_quat2Mat(rotation, np.asarray(quat, np.float64))
    pose[:3, :3], pose[:3, 3] = rotation.reshape(3, 3), pos
    return pose


def _hinge_link(fixed: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """``(3, 4, 4)`` constants ``(A, B, C)`` with ``fixed @ R(axis, q) = cos q A + sin q B + C``.

    Rodrigues: ``R = I + sin q K + (1 - cos q) K^2`` with ``K`` the axis's cross-product
    matrix, so each link is one weighted sum of three constant matrices: the traced program
    stays a few operations a link (forward kinematics is traced inside every Jacobian, IK
    iteration and stroke)."""
    k = np.zeros((4, 4))
    k[:3, :3] = [[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]]
    return np.stack([-fixed @ k @ k, fixed @ k, fixed + fixed @ k @ k])


class Robot:
    """An arm's kinematics, built from its scene ``model`` (``get`` caches one per arm)."""

    def __init__(self, arm: Arm, model: mujoco.MjModel, scene: str):
        self.arm = arm
        self.joint_count = n = arm.joint_count
        self.lower = np.asarray(arm.joint_lower)
        self.upper = np.asarray(arm.joint_upper)
        self.safety_radii = np.array([radius for _, radius in arm.safety])
        self.drawing_centre = np.asarray(arm.drawing_centre)
        where = f"scene {scene!r} is not the {arm.name}'s:"
        try:
            joints = [model.joint(name) for name in arm.joint_names]
            flange, tip = model.site(arm.flange_site), model.site(arm.tip_site)
            pen = model.joint(arm.pen_joint)
        except KeyError as error:
            raise ValueError(f"{where} {error.args[0]}") from None
        if [int(j.qposadr[0]) for j in joints] != list(range(n)) or pen.qposadr[0] != n \
                or model.nq != n + 1 or model.nu != n:
            raise ValueError(f"{where} its qpos must be the {n} arm joints then the pen's "
                             f"slide, with a servo a joint")
        self._tip_site, self._flange_site = int(tip.id), int(flange.id)
        self._links, self._anchors = self._chain(model, [int(j.id) for j in joints], where)
        self.flange_link, self.flange_local = self._anchors[("site", arm.flange_site)]
        points = [self._point(name, where) for name, _ in arm.safety]
        self._safety_links = np.array([link for link, _ in points])
        self._safety_local = np.stack([local[:, 3] for _, local in points])
        self._check_tip(model, where)
        self.model = model

    def _chain(self, model, joints, where):
        """The links from the world to the flange's body (``_hinge_link`` constants, one a
        joint, fixed bodies folded in) and where each body and site on the way sits: the link
        it moves with (0: the world) and its fixed pose in that link's frame."""
        path, body = [], int(model.site_bodyid[model.site(self.arm.flange_site).id])
        while body != 0:
            path.append(body)
            body = int(model.body_parentid[body])
        links, anchors, fixed = [], {}, np.eye(4)
        for body in reversed(path):
            fixed = fixed @ _pose(model.body_pos[body], model.body_quat[body])
            count, first = int(model.body_jntnum[body]), int(model.body_jntadr[body])
            if count:
                if count > 1 or len(links) == len(joints) or first != joints[len(links)]:
                    raise ValueError(f"{where} body {model.body(body).name!r} has a joint "
                                     "that is not the arm's next")
                if model.jnt_type[first] != mujoco.mjtJoint.mjJNT_HINGE or np.any(
                        model.jnt_pos[first] != 0):
                    raise ValueError(f"{where} joint {model.joint(first).name!r} is not a "
                                     "hinge through its body's origin")
                links.append(_hinge_link(fixed, model.jnt_axis[first]))
                fixed = np.eye(4)
            anchors[("body", model.body(body).name)] = (len(links), fixed)
        if len(links) != len(joints):
            raise ValueError(f"{where} its flange does not move with all {len(joints)} joints")
        for site in range(model.nsite):
            anchor = anchors.get(("body", model.body(int(model.site_bodyid[site])).name))
            if anchor is not None:
                local = anchor[1] @ _pose(model.site_pos[site], model.site_quat[site])
                anchors[("site", model.site(site).name)] = (anchor[0], local)
        return np.stack(links), anchors

    def _point(self, name: str, where: str) -> tuple[int, np.ndarray]:
        """The anchor of a site, else of a body, named ``name`` on the chain."""
        for kind in ("site", "body"):
            if (kind, name) in self._anchors:
                return self._anchors[(kind, name)]
        raise ValueError(f"{where} no site or body {name!r} moves with its joints")

    def _check_tip(self, model, where: str) -> None:
        """The scene's pen tip is ``Arm.tip_offset`` along the flange's z axis, relaxed."""
        data = mujoco.MjData(model)
        data.qpos[: self.joint_count] = self.arm.seed_pose
        mujoco.mj_kinematics(model, data)
        flange = data.site(self._flange_site)
        expected = flange.xpos + self.arm.tip_offset * flange.xmat.reshape(3, 3)[:, 2]
        if np.linalg.norm(data.site(self._tip_site).xpos - expected) > 1e-9:
            raise ValueError(f"{where} its pen tip is not tip_offset {self.arm.tip_offset} m "
                             "along the flange's z axis")

    # -- forward kinematics (JAX) ------------------------------------------------------------

    @at_physics_precision
    def link_frames(self, q: jax.Array) -> jax.Array:
        """World poses ``(n + 1, 4, 4)``: the world's (identity), then each joint's link after
        it turns, for joint angles ``q`` (n,). The chain of products is traced at
        ``ddhrl.stroker.precision.PHYSICS``."""
        dtype = jnp.result_type(q, float)
        pose = jnp.eye(4, dtype=dtype)
        frames = [pose]
        for i, (a, b, c) in enumerate(self._links.astype(dtype)):
            pose = pose @ (jnp.cos(q[i]) * a + jnp.sin(q[i]) * b + c)
            frames.append(pose)
        return jnp.stack(frames)

    @at_physics_precision
    def flange_pose(self, q: jax.Array) -> jax.Array:
        """World pose ``(4, 4)`` of the tool flange (the scene's flange site)."""
        frames = self.link_frames(q)
        return frames[self.flange_link] @ self.flange_local.astype(frames.dtype)

    def safety_points(self, frames: jax.Array) -> jax.Array:
        """Points ``(P, 3)`` that must stay ``safety_radii`` above the surface
        (``Arm.safety``), from ``link_frames``."""
        local = self._safety_local.astype(frames.dtype)
        return jnp.einsum("pij,pj->pi", frames[self._safety_links, :3], local)

    def nominal_tip(self, flange: jax.Array) -> jax.Array:
        """World position of the pen tip with the spring relaxed."""
        return flange[:3, 3] + self.arm.tip_offset * flange[:3, 2]

    def scene_tip(self, qpos: jax.Array) -> jax.Array:
        """The scene's pen-tip site at ``qpos`` (arm joints and the pen's slide into its case):
        ``tip_offset`` minus the slide out along the flange's z axis."""
        flange = self.flange_pose(qpos[: self.joint_count])
        return flange[:3, 3] + (self.arm.tip_offset - qpos[self.joint_count]) * flange[:3, 2]

    def kinematic_tip(self, q: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(tip, retraction, pen axis)`` of the quasi-static spring pen at joint angles ``q``
        on the nominal surface: the kinematic mode's pen, and the robot's own estimate of its
        tip (the sync's)."""
        flange = self.flange_pose(q)
        axis = pen_axis(flange)
        tip, retraction = pressed_tip(self.nominal_tip(flange), axis)
        return tip, retraction, axis

    def outside_limits(self, q: jax.Array) -> jax.Array:
        """Whether any joint of ``q`` is past its position limit."""
        return jnp.any((q < self.lower) | (q > self.upper))

    # -- the drawing area --------------------------------------------------------------------

    def canvas_to_world(self, xy_px: jax.Array, canvas_px: float,
                        metres_per_px: float) -> jax.Array:
        """World (x, y) of canvas point ``xy_px`` (image coordinates, y down) on the drawing
        area."""
        centred = (xy_px - 0.5 * canvas_px) * metres_per_px
        return jnp.asarray(self.drawing_centre) + centred * jnp.array([1.0, -1.0])

    def world_to_canvas(self, xy: jax.Array, canvas_px: float,
                        metres_per_px: float) -> jax.Array:
        """Inverse of ``canvas_to_world``."""
        centred = (xy - jnp.asarray(self.drawing_centre)) * jnp.array([1.0, -1.0])
        return centred / metres_per_px + 0.5 * canvas_px

    # -- the initial poses -------------------------------------------------------------------

    @functools.cached_property
    def initial_poses(self) -> np.ndarray:
        """Nine start poses ``(9, n)`` (rad): the pen tip ``LIFT`` above a 3 x 3 grid of points
        ``INITIAL_POSE_GRID`` apart around the drawing area's centre (rows from the page's
        bottom edge, near the robot, to its top; columns left to right), the pen at the
        preferred angles, the flange's x axis along the page's x axis (a gripper's fingers
        parallel to it), in the branch of ``Arm.seed_pose`` and, for a redundant arm, as near
        it as the pen allows (``solve_pose``)."""
        grid = arms.INITIAL_POSE_GRID * np.array([[col - 1, row - 1] for row in range(3)
                                                  for col in range(3)])
        poses = np.stack([self.solve_pose(self.drawing_centre + offset) for offset in grid])
        if np.any(poses < self.lower) or np.any(poses > self.upper):
            raise ValueError(f"arm {self.arm.name}: an initial pose is past a joint limit")
        return poses

    def solve_pose(self, tip_xy: np.ndarray, iterations: int = 200) -> np.ndarray:
        """Joint angles (float64) that put the relaxed pen tip ``LIFT`` above ``tip_xy``, the
        pen at ``Arm.preferred_pen_angles`` and the flange's x axis level with the page's x:
        Gauss-Newton in native MuJoCo (``mj_kinematics``, ``mj_jacSite``) from the seed pose,
        each step's share of the joints' null space (a redundant arm's) spent on staying near
        the seed. Raises ``ValueError`` where it does not converge."""
        model, n = self.model, self.joint_count
        data = mujoco.MjData(model)
        seed = np.asarray(self.arm.seed_pose, np.float64)
        target = np.array([*tip_xy, arms.SURFACE_Z + arms.LIFT])
        axis_wanted = angles_axis(self.arm.preferred_pen_angles)
        jac_tip, jac_turn = np.zeros((3, model.nv)), np.zeros((3, model.nv))
        q = seed.copy()
        for _ in range(iterations):
            data.qpos[:n] = q
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            rotation = data.site_xmat[self._flange_site].reshape(3, 3)
            axis, x_axis = -rotation[:, 2], rotation[:, 0]
            residual = np.concatenate([data.site_xpos[self._tip_site] - target,
                                       axis - axis_wanted, x_axis[1:2]])
            if np.max(np.abs(residual)) < 1e-12:
                return q
            mujoco.mj_jacSite(model, data, jac_tip, None, self._tip_site)
            mujoco.mj_jacSite(model, data, None, jac_turn, self._flange_site)
            turn = jac_turn[:, :n].T
            # A joint's turn w moves a unit vector v by w x v.
            jac = np.concatenate([jac_tip[:, :n], np.cross(turn, axis).T,
                                  np.cross(turn, x_axis).T[1:2]])
            pinv = np.linalg.pinv(jac, rcond=1e-9)
            step = -pinv @ residual + (np.eye(n) - pinv @ jac) @ (seed - q)
            # At most STEP rad a joint an iteration: a full step from a far seed can overshoot.
            q = q + step * min(1.0, STEP / np.max(np.abs(step)))
        raise ValueError(f"arm {self.arm.name}: no pose puts the pen over {tip_xy.tolist()} "
                         "as the initial poses need")


def get(name: str = arms.DEFAULT) -> Robot:
    """The ``Robot`` of arm ``name`` in its own scene."""
    return _build(name, scene_file(arms.get(name).scene))


def of(config: StrokerConfig) -> Robot:
    """The robot a ``StrokerConfig`` drives, in the scene it simulates."""
    return _build(config.robot, config.scene_path)


@functools.cache
def _build(name: str, scene: Path) -> Robot:
    return Robot(arms.get(name), mujoco.MjModel.from_xml_path(str(scene)), scene.name)
