"""The Stroker: an arm moves its spring-loaded pen tip to the Commander's stroke end (paper §III-D).

One env step is one stroke. The policy sees the arm's ``n`` joint angles (six for the UR5e, the
default ``StrokerConfig.robot``) and the Commander's action ``(down, dx, dy)``, outputs joint
deltas, and the arm executes them for ``n_substeps`` of physics (``mode="physics"``: vmappable
MJX, the arm's scene, e.g. ``xml/ur5e_pen.xml``) or jumps there by forward kinematics
(``mode="kinematic"``: cheap training and tests). Everything of the arm comes from its scene and
its spec (``ddhrl.stroker.arms``, ``ddhrl.stroker.robot``).

Observation (n + 3,): ``[q_1 .. q_n (rad), down, dx, dy]``; the goal part is the Commander
action in [0, 1]^3 exactly as the Commander emits it.
Action (n,): in [-1, 1]^n, scaled to joint deltas ``dq = max_joint_delta * action`` (rad);
with ``action="ik_residual"`` a bounded correction to an inverse-kinematics step instead
(``joint_change``).

Goal -> target tip (metres, world frame of ``ddhrl.stroker.robot``): ``(dx, dy)`` picks the stroke
end inside the Commander's square of half-size ``half_size_px`` around the pen, through
``ddhrl.core.canvas.stroke_end`` itself on the 42 x 42 px canvas laid over the 21 x 21 cm drawing
area (0.5 cm per pixel; canvas x -> world +x, canvas y (down) -> world -y, so ``dy = 1`` moves
the pen away from the robot), clipped to the area like the Commander's. ``down > 0.5`` puts the
target ``press_depth`` below the surface (the spring takes it up), else ``lift_height`` above.

The reached tip that Eq. 2 and the errors compare with the target is the pen tip's xy and the
height the tip would have were the surface not there: its *free* height, the tip's minus the
spring's compression along the pen (forward kinematics of the relaxed pen). The paper reads
the tip by forward kinematics; a surface-clamped height would make every press depth look
exact and let the arm sink deeper stroke after stroke until the case hits the paper, while
the free height asks for a steady ``press_depth`` of compression.

Reward, paper Eq. 2 term for term (scales in ``RewardScales``)::

    r = -10 sqrt(ex^2 + ey^2 + 5 ez^2) + 5 cos(goal dxy, reached dxy) - sqrt(dgamma^2 + dpsi^2)

with ``e`` the goal-minus-reached tip in centimetres (``distance_unit_m = 0.01``), the cosine
between the goal's and the reached xy displacement from the stroke's start, and the pen's Euler
angles ``(gamma, psi)`` (``ddhrl.stroker.robot.pen_angles``) in radians. Why centimetres: the paper
keeps the orientation term "low relative to others" and scales distance "for scale
adjustment", and the 1 mm accuracy we want must be worth more than a degree of pen tilt. In
cm, 1 mm of error costs 1.0 and the cosine spans +-5; in metres 1 mm would cost 0.01, less
than 1 degree of tilt, and SAC would trade precision for tilt.

Eq. 2's orientation weight 1 (per radian) lets the wrist trade tilt for position stroke
after stroke, until a link nears the table (the protective stops of deployment). A weight of 5
was tried and not kept: it trained a Stroker with smaller tip and pen-angle errors that was
stopped less often, yet deployed with the shipped Commander it drew worse sketches, its
executed strokes missing by more (see docs/design.md).

Episodes and resets: an episode is a block of ``goals_per_block`` (100) goals. The joint state
carries over from stroke to stroke inside a block; after the 100th goal ``done = 1`` with
``info["truncation"] = 1``, and any unsafe stroke (joint past its limit, pen pushed past its
travel or a link/fingertip below its clearance over the table, non-finite state) ends the block
with ``done = 1, truncation = 0``. The auto-reset wrapper of the trainer then calls ``reset``,
which starts the next block from a random one of the 9 initial poses (Brax's
``AutoResetWrapper`` instead replays each env slot's first reset: a fixed pose per slot, still
all 9 over a batch). The paper's "1 step per episode" means no bootstrapping between strokes:
train with discount 0, which makes the target ``Q = r`` exactly as a one-step episode does,
while the joint state still carries over as in the paper. The env keeps the whole stroke state
in ``pipeline_state`` (the joint vector in kinematic mode, ``mjx.Data`` in physics mode) and
the goal in ``obs``, because those are what auto-reset wrappers replace; ``info`` holds only the
RNG, the block counter (reset by ``step`` itself) and the stroke's record.

``info["stroke_start"]`` (3,) and ``info["tip_trace"]`` (n_substeps, 3) record the pen tip over
the stroke (``tip_trace[k]`` after substep k + 1, the last one the reached tip), and
``info["tip_contact"]`` (n_substeps,) flags where it touches the surface, from which the real
canvas is drawn. ``info["joint_trace"]`` (n_substeps, n) holds the arm's joint angles after
each substep: what a robot's encoders report, from which deployment's sync estimates the tip
(``Robot.kinematic_tip``) without seeing the paper. ``info["achieved"]`` (8,) is the stroke's start
tip, reached tip and pen angles, from which ``ddhrl.stroker.hindsight`` rescores the stroke for
the goal it reached.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from ddhrl.core import canvas
from ddhrl.core.geometry import DRAWING_HALF_SIZE
from ddhrl.core.protocol import Env, State
from ddhrl.stroker import arms, ik, mjx_fixed, networks, precision, robot
from ddhrl.stroker.config import (
    _INTEGRATORS,
    _SOLVERS,
    SIMS,
    RewardScales,
    StrokerConfig,
    default_config,
)

ACHIEVED_SIZE = 8
"""Length of ``info["achieved"]``: start tip (3), reached tip (3), pen angles (2)."""


def load_mj_model(config: StrokerConfig) -> mujoco.MjModel:
    """The scene with ``config.physics``'s overrides applied."""
    m = mujoco.MjModel.from_xml_path(str(config.scene_path))
    opt = config.physics
    if opt.solver is not None:
        m.opt.solver = _SOLVERS[opt.solver]
    if opt.iterations is not None:
        m.opt.iterations = opt.iterations
    if opt.ls_iterations is not None:
        m.opt.ls_iterations = opt.ls_iterations
    if opt.integrator is not None:
        m.opt.integrator = _INTEGRATORS[opt.integrator]
    if opt.timestep is not None:
        m.opt.timestep = opt.timestep
    if not opt.contact:
        m.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    if not opt.joint_limits:
        m.jnt_limited[:] = 0
    if opt.tip_condim is not None:
        m.geom_condim[m.geom("pen_tip").id] = opt.tip_condim
    return m


# ----------------------------------------------------------------------------- pure pieces


class StrokeCommand(NamedTuple):
    """What a stroke asks for (``StrokerEnv.command``)."""

    start_tip: jax.Array  # (3,) the pen tip before the stroke (m)
    goal_tip: jax.Array  # (3,) where the goal puts it (m)
    q_target: jax.Array  # (n,) the servos' joint targets (rad)


class StrokeResult(NamedTuple):
    """How a stroke ended (``StrokerEnv.execute`` or ``ddhrl.stroker.native``)."""

    pipeline_state: Any  # the simulator's state after the stroke
    joints: jax.Array  # (n_substeps, n) joint angles after each substep
    tips: jax.Array  # (n_substeps, 3) the pen tip after each substep (m)
    free_tip: jax.Array  # (3,) the reached tip were the surface not there
    retraction: jax.Array  # () the deepest spring compression over the stroke (m)
    angles: jax.Array  # (2,) the pen's Euler angles at the end (rad)


class NativeState(NamedTuple):
    """The arm's state between strokes simulated by native MuJoCo (``ddhrl.stroker.native``): all
    that the scene's dynamics carry from one stroke to the next (no activations, no mocap)."""

    qpos: jax.Array  # (n + 1,) the arm's joints and the pen's slide
    qvel: jax.Array  # (n + 1,)
    ctrl: jax.Array  # (n,) the servos' targets


def goal_position(start_tip: jax.Array, goal: jax.Array, config: StrokerConfig) -> jax.Array:
    """Target pen tip (3,) in metres for the Commander action ``goal`` from ``start_tip``."""
    shape = (config.canvas_px, config.canvas_px)
    arm = robot.of(config)
    start_px = arm.world_to_canvas(start_tip[:2], config.canvas_px, config.metres_per_px)
    end_px, down = canvas.stroke_end(start_px, goal, config.half_size_px, shape)
    xy = arm.canvas_to_world(end_px, config.canvas_px, config.metres_per_px)
    z = arms.SURFACE_Z + (1.0 - down) * config.lift_height - down * config.press_depth
    return jnp.concatenate([xy, z[None]])


@precision.at_physics_precision  # the xy cosine feeds an arccos: rounding near 1 is degrees
def reward_terms(
    goal_tip: jax.Array,
    start_tip: jax.Array,
    reached_tip: jax.Array,
    reached_angles: jax.Array,
    config: StrokerConfig,
) -> dict[str, jax.Array]:
    """Eq. 2's raw terms: weighted distance (``distance_unit_m``), xy cosine, Euler distance;
    and the Euler distance beyond the tilt band (``RewardScales.tilt_excess``, off by default)."""
    err = (goal_tip - reached_tip) / config.distance_unit_m
    distance = jnp.sqrt(err[0] ** 2 + err[1] ** 2 + config.z_weight * err[2] ** 2)
    goal_xy, reached_xy = goal_tip[:2] - start_tip[:2], reached_tip[:2] - start_tip[:2]
    norms = jnp.linalg.norm(goal_xy) * jnp.linalg.norm(reached_xy)
    # No xy motion asked or made: the direction is undefined and scores 0 (orthogonal).
    direction = jnp.dot(goal_xy, reached_xy) / jnp.maximum(norms, 1e-12)
    angle_err = jnp.asarray(config.pen_angles) - reached_angles
    orientation = jnp.sqrt(jnp.sum(angle_err**2))
    tilt_excess = jnp.maximum(orientation - jnp.radians(config.tilt_tolerance_deg), 0.0)
    return {"distance": distance, "direction": direction, "orientation": orientation,
            "tilt_excess": tilt_excess}


def combine_reward(terms: dict[str, jax.Array], scales: RewardScales) -> jax.Array:
    return sum(getattr(scales, name) * value for name, value in terms.items())


def stroke_errors(
    goal_tip: jax.Array, reached_tip: jax.Array, terms: dict[str, jax.Array]
) -> dict[str, jax.Array]:
    """Paper Fig. 4b-d metrics: tip error (mm), displacement angle error and pen Euler error
    (degrees)."""
    return {
        "tip_error_mm": 1000.0 * jnp.linalg.norm(goal_tip - reached_tip),
        "angle_error_deg": jnp.degrees(jnp.arccos(jnp.clip(terms["direction"], -1.0, 1.0))),
        "euler_error_deg": jnp.degrees(terms["orientation"]),
    }


def joint_change(q: jax.Array, goal_tip: jax.Array, action: jax.Array,
                 config: StrokerConfig) -> jax.Array:
    """The stroke's joint change (n,, rad) for the policy's ``action`` from joint angles ``q``
    towards ``goal_tip`` (``StrokerConfig.action``)."""
    box = config.max_joint_delta
    action = jnp.clip(action, -1.0, 1.0)
    if config.action == "joint_delta":
        return box * action
    step = ik.ik_dq(q, goal_tip, config, config.ik_iterations)
    return jnp.clip(step + config.residual_scale * box * action, -box, box)


def _ramp_fractions(config: StrokerConfig) -> jax.Array:
    """Fraction of the way to the new targets at each substep (1 from ``target_ramp * n``)."""
    n_ramp = max(1, round(config.target_ramp * config.n_substeps))
    s = jnp.minimum(jnp.arange(1, config.n_substeps + 1) / n_ramp, 1.0)
    return s * s * (3.0 - 2.0 * s) if config.target_profile == "smooth" else s


# ----------------------------------------------------------------------------- the env


class StrokerEnv(Env):
    """Functional Stroker env (Brax ``Env``); ``jax.vmap`` its ``reset``/``step`` for batches."""

    def __init__(self, config: StrokerConfig | None = None, sim: str | None = None):
        """``sim``: who executes physics-mode strokes, "mjx" (default) or "mujoco" (then
        ``step`` is not jittable: ``ddhrl.stroker.native.NativeStrokes`` executes on the host and
        ``conclude`` finishes); a kinematic-mode env's sim is "kinematic"."""
        self.config = config or default_config()
        physics = self.config.mode == "physics"
        if sim is not None and sim not in SIMS:
            raise ValueError(f"sim must be one of {SIMS}, got {sim!r}")
        if sim is not None and (sim == "kinematic") == physics:
            raise ValueError(f"a {self.config.mode}-mode Stroker cannot be simulated by {sim!r}")
        self.sim = sim or ("mjx" if physics else "kinematic")
        self.robot = robot.of(self.config)
        self._initial_poses = jnp.asarray(self.robot.initial_poses, jnp.float32)
        self._fractions = _ramp_fractions(self.config)
        if physics:
            self.mj_model = load_mj_model(self.config)
            self._tip_site = self.mj_model.site(self.robot.arm.tip_site).id
            self._pen_qpos = self.mj_model.joint(self.robot.arm.pen_joint).qposadr[0]
        if self.sim == "mjx":
            impl = self.config.physics.impl
            self.mjx_model = mjx.put_model(self.mj_model, impl=impl)
            self._data0 = mjx.make_data(self.mj_model, impl=impl)

    def with_scene(self, fields: Mapping[str, jax.Array]) -> StrokerEnv:
        """This env (physics mode) simulating its scene with the MJX model's ``fields``
        replaced, e.g. a drawing condition's (``ddhrl.stroker.conditions.scene_fields``); the arrays
        may be traced, so one compiled function serves many scenes."""
        model = self.mjx_model
        env = copy.copy(self)
        env.mjx_model = model.replace(
            **{k: jnp.asarray(v, getattr(model, k).dtype) for k, v in fields.items()}
        )
        return env

    @property
    def observation_size(self) -> int:
        return self.config.observation_size

    @property
    def action_head(self):
        """The actor's head after its MLP (``ddhrl.stroker.networks``), or None."""
        return networks.action_head(self.config)

    @property
    def critic_interaction(self):
        """The critics' features of observation and action (``ddhrl.stroker.networks``), or
        None."""
        return networks.critic_interaction(self.config)

    @property
    def action_size(self) -> int:
        return self.config.action_size

    @property
    def backend(self) -> str:
        return self.sim

    # -- the ways of executing a stroke ------------------------------------------------------

    def joint_angles(self, pipeline_state) -> jax.Array:
        if self.sim == "kinematic":
            return pipeline_state
        return pipeline_state.qpos[: self.robot.joint_count]

    def pen_tip(self, pipeline_state) -> jax.Array:
        """Current pen tip (3,): the MuJoCo site, or the spring-pen model at the joints."""
        if self.sim == "mjx":
            return pipeline_state.site_xpos[self._tip_site]
        if self.sim == "mujoco":
            return self.robot.scene_tip(pipeline_state.qpos)
        return self.robot.kinematic_tip(pipeline_state)[0]

    def observe(self, pipeline_state, goal: jax.Array) -> jax.Array:
        """``[q, goal]``, and with ``config.kinematic_features`` (15 more): the pen tip relative
        to the drawing area's centre (in half-sides of the area), the goal's target tip minus
        the pen tip (in half-sides of the stroke square) and the flange's rotation matrix.

        The features add nothing that the joint angles and the goal do not determine, but the
        stroke's end depends on them, and an MLP fed raw angles must first learn the arm's
        forward kinematics and the goal's geometry. Fitting the actor's MLP by gradient through
        the kinematic stroke (no RL) with and without them compares the two
        (``experiments/results/stroker_features.json``; docs/design.md).
        """
        q = self.joint_angles(pipeline_state)
        obs = jnp.concatenate([q, goal])
        if not self.config.kinematic_features:
            return obs
        cfg = self.config
        tip = self.pen_tip(pipeline_state)
        flange = self.robot.flange_pose(q)
        # The tip as the reward scores it: its xy, and the free tip's height. The pressed tip's
        # height is the surface's however deep the pen is pushed, so a pressed pen would look
        # like a touching one and the policy could not learn how far not to push it.
        scored = jnp.concatenate([tip[:2], self.robot.nominal_tip(flange)[2:]])
        target = goal_position(tip, goal, cfg)
        centre = jnp.array([*self.robot.drawing_centre, arms.SURFACE_Z])
        square = cfg.half_size_px * cfg.metres_per_px
        rotation = flange[:3, :3].reshape(-1)
        position = (scored - centre) / DRAWING_HALF_SIZE
        return jnp.concatenate([obs, position, (target - scored) / square, rotation])

    def init_pipeline(self, q: jax.Array):
        """The simulation state at rest in joint configuration ``q`` (joints only, kinematic)."""
        if self.sim == "kinematic":
            return q
        if self.sim == "mujoco":
            rest = jnp.zeros(len(q) + 1, q.dtype)
            return NativeState(qpos=jnp.concatenate([q, rest[:1]]), qvel=rest, ctrl=q)
        data = self._data0.replace(qpos=jnp.concatenate([q, jnp.zeros(1, q.dtype)]), ctrl=q)
        with precision.physics_precision():
            return mjx.kinematics(self.mjx_model, data)

    def _kinematic_stroke(self, q0: jax.Array, q1: jax.Array):
        qs = q0 + self._fractions[:, None] * (q1 - q0)
        tips, retractions, _ = jax.vmap(self.robot.kinematic_tip)(qs)
        flange = self.robot.flange_pose(q1)
        free_tip = self.robot.nominal_tip(flange)
        angles = robot.pen_angles(robot.pen_axis(flange))
        return StrokeResult(q1, qs, tips, free_tip, jnp.max(retractions), angles)

    @precision.at_physics_precision
    def _physics_stroke(self, data, q1: jax.Array):
        ctrl0 = data.ctrl
        step = mjx_fixed.step if self.config.physics.solver_loop == "fixed" else mjx.step

        def substep(d, fraction):
            d = step(self.mjx_model, d.replace(ctrl=ctrl0 + fraction * (q1 - ctrl0)))
            # mjx.step leaves the positions it computed before integrating: one substep behind.
            return d, (d.site_xpos[self._tip_site], d.qpos[self._pen_qpos],
                       d.qpos[: self.robot.joint_count])

        data, (lagged_tips, retractions, joints) = jax.lax.scan(
            substep, data, self._fractions, unroll=self.config.physics.substep_unroll)
        data = mjx.kinematics(self.mjx_model, data)
        tip = data.site_xpos[self._tip_site]
        tips = jnp.concatenate([lagged_tips[1:], tip[None]])
        compression = data.qpos[self._pen_qpos]
        retraction = jnp.maximum(jnp.max(retractions), compression)
        axis = -data.site_xmat[self._tip_site][:, 2]
        # The compressed tip sits ``compression`` up the pen axis from where it would be free.
        free_tip = tip - compression * axis
        return StrokeResult(data, joints, tips, free_tip, retraction, robot.pen_angles(axis))

    # -- protocol ----------------------------------------------------------------------------

    def reset(self, rng: jax.Array) -> State:
        rng, pose_key, goal_key = jax.random.split(rng, 3)
        q = self._initial_poses[jax.random.randint(pose_key, (), 0, arms.INITIAL_POSE_COUNT)]
        pipeline_state = self.init_pipeline(q)
        goal = jax.random.uniform(goal_key, (3,))
        tip = self.pen_tip(pipeline_state)
        n = self.config.n_substeps
        info = {
            "rng": rng,
            "goal_index": jnp.zeros((), jnp.int32),
            "stroke_start": tip,
            "tip_trace": jnp.broadcast_to(tip, (n, 3)),
            "tip_contact": jnp.zeros(n),
            "joint_trace": jnp.broadcast_to(q, (n, len(q))),
            "achieved": jnp.zeros(ACHIEVED_SIZE),
            "truncation": jnp.zeros(()),
        }
        zero = jnp.zeros(())
        metrics = {k: zero for k in _METRIC_KEYS}
        return State(pipeline_state, self.observe(pipeline_state, goal), zero, zero, metrics, info)

    def command(self, state: State, action: jax.Array) -> StrokeCommand:
        """Where the stroke starts and aims, and the servos' joint targets for ``action``."""
        cfg = self.config
        q0 = self.joint_angles(state.pipeline_state)
        start_tip = self.pen_tip(state.pipeline_state)
        goal_tip = goal_position(start_tip, state.obs[cfg.goal_slice], cfg)
        return StrokeCommand(start_tip, goal_tip, q0 + joint_change(q0, goal_tip, action, cfg))

    def execute(self, pipeline_state, q_target: jax.Array) -> StrokeResult:
        """The arm moving to ``q_target``: forward kinematics or MJX (native MuJoCo strokes run
        on the host, ``ddhrl.stroker.native``)."""
        if self.sim == "kinematic":
            return self._kinematic_stroke(pipeline_state, q_target)
        if self.sim == "mjx":
            return self._physics_stroke(pipeline_state, q_target)
        raise ValueError(
            f"a {self.sim!r} stroke runs on the host: ddhrl.stroker.native.NativeStrokes.execute"
        )

    def step(self, state: State, action: jax.Array) -> State:
        command = self.command(state, action)
        return self.conclude(state, command, self.execute(state.pipeline_state, command.q_target))

    def conclude(self, state: State, command: StrokeCommand, result: StrokeResult) -> State:
        """The state after the stroke ``command`` from ``state`` that ended in ``result``:
        Eq. 2, the safety checks, the next goal and the stroke's record."""
        cfg = self.config
        start_tip, goal_tip = command.start_tip, command.goal_tip
        pipeline_state, joints, tips = result.pipeline_state, result.joints, result.tips
        q1 = self.joint_angles(pipeline_state)
        reached = jnp.concatenate([tips[-1, :2], result.free_tip[2:]])

        terms = reward_terms(goal_tip, start_tip, reached, result.angles, cfg)
        reward = combine_reward(terms, cfg.reward_scales)
        finite = jnp.all(jnp.isfinite(q1)) & jnp.all(jnp.isfinite(reached)) & jnp.isfinite(reward)
        reward = jnp.where(finite, reward, cfg.nonfinite_reward)

        heights = self.robot.safety_points(self.robot.link_frames(q1))[:, 2] - arms.SURFACE_Z
        unsafe_limit = self.robot.outside_limits(q1)
        unsafe_pen = result.retraction > arms.PEN_TRAVEL
        unsafe_clearance = jnp.any(heights < self.robot.safety_radii)
        unsafe_table = unsafe_pen | unsafe_clearance
        unsafe = unsafe_limit | unsafe_table | ~finite
        block_end = state.info["goal_index"] + 1 >= cfg.goals_per_block
        done = unsafe | block_end

        rng, goal_key = jax.random.split(state.info["rng"])
        next_goal = jax.random.uniform(goal_key, (3,))
        obs = jnp.where(finite, self.observe(pipeline_state, next_goal), 0.0)

        as_float = lambda x: x.astype(jnp.float32)  # noqa: E731
        scores = {
            **{f"reward/{k}": v for k, v in terms.items()},
            **stroke_errors(goal_tip, reached, terms),
        }
        metrics = {
            **{k: jnp.where(finite, v, 0.0) for k, v in scores.items()},
            "unsafe": as_float(unsafe),
            "unsafe/joint_limit": as_float(unsafe_limit),
            "unsafe/table": as_float(unsafe_table),
            "unsafe/pen_travel": as_float(unsafe_pen),
            "unsafe/clearance": as_float(unsafe_clearance),
            "unsafe/nonfinite": as_float(~finite),
        }
        info = {
            **state.info,
            "rng": rng,
            "goal_index": jnp.where(done, 0, state.info["goal_index"] + 1),
            "stroke_start": start_tip,
            "tip_trace": tips,
            "tip_contact": as_float(tips[:, 2] - arms.SURFACE_Z < cfg.contact_tolerance),
            "joint_trace": joints,
            "achieved": jnp.concatenate([start_tip, reached, result.angles]),
            "truncation": as_float(block_end & ~unsafe),
        }
        return state.replace(
            pipeline_state=pipeline_state,
            obs=obs,
            reward=reward,
            done=as_float(done),
            metrics=metrics,
            info=info,
        )


_METRIC_KEYS = (
    "reward/distance",
    "reward/direction",
    "reward/orientation",
    "reward/tilt_excess",
    "tip_error_mm",
    "angle_error_deg",
    "euler_error_deg",
    "unsafe",
    "unsafe/joint_limit",
    "unsafe/table",
    "unsafe/pen_travel",
    "unsafe/clearance",
    "unsafe/nonfinite",
)


# ----------------------------------------------------------------------------- model mismatch


def stroke_both_modes(
    physics: StrokerEnv, kinematic: StrokerEnv, state: State, action: jax.Array
) -> tuple[State, State]:
    """One batched stroke in physics mode from ``state`` and in kinematic mode from the same
    joint angles (the physics state's residual motion included)."""
    as_kinematic = state.replace(
        pipeline_state=state.pipeline_state.qpos[..., : physics.robot.joint_count])
    return jax.vmap(physics.step)(state, action), jax.vmap(kinematic.step)(as_kinematic, action)


def mode_disagreement(physics_next: State, kinematic_next: State) -> dict[str, jax.Array]:
    """Per-env differences after ``stroke_both_modes``: reached tip (m), largest joint (rad),
    reward, and whether both strokes were safe (elsewhere the modes differ by design: the
    kinematic pen stops at its travel, the simulated one has no stop)."""
    reached = physics_next.info["tip_trace"][:, -1], kinematic_next.info["tip_trace"][:, -1]
    n = physics_next.info["joint_trace"].shape[-1]
    joints = physics_next.obs[:, :n], kinematic_next.obs[:, :n]
    unsafe = jnp.maximum(physics_next.metrics["unsafe"], kinematic_next.metrics["unsafe"])
    return {
        "tip": jnp.linalg.norm(reached[0] - reached[1], axis=-1),
        "joint": jnp.max(jnp.abs(joints[0] - joints[1]), axis=-1),
        "reward": jnp.abs(physics_next.reward - kinematic_next.reward),
        "safe": 1.0 - unsafe,
    }


def kinematic_physics_disagreement(
    rng: jax.Array,
    config: StrokerConfig,
    num_envs: int = 8,
    num_strokes: int = 3,
    action_fraction: float = 0.5,
) -> dict[str, float]:
    """How far the kinematic mode's stroke ends from the physics mode's.

    Runs ``num_strokes`` strokes of uniform random actions in ``[-action_fraction,
    action_fraction]`` in physics mode from random initial poses, and at each stroke also
    executes the same action kinematically from the same physics state. Strokes from the first
    unsafe one on (in either mode) are left out. Returns the mean and max reached-tip distance
    (mm), largest joint difference (mrad) and reward difference over the compared strokes, and
    the fraction of strokes compared.
    """
    physics = StrokerEnv(dataclasses.replace(config, mode="physics"))
    kinematic = StrokerEnv(dataclasses.replace(config, mode="kinematic"))
    reset_key, action_key = jax.random.split(rng)
    actions = action_fraction * jax.random.uniform(
        action_key, (num_strokes, num_envs, config.action_size), minval=-1.0, maxval=1.0
    )

    @jax.jit
    def run(reset_keys, actions):
        def stroke(carry, action):
            state, safe_so_far = carry
            phys, kin = stroke_both_modes(physics, kinematic, state, action)
            diffs = mode_disagreement(phys, kin)
            safe = safe_so_far * diffs.pop("safe")
            return (phys, safe), (safe, diffs)

        start = (jax.vmap(physics.reset)(reset_keys), jnp.ones(num_envs))
        return jax.lax.scan(stroke, start, actions)[1]

    safe, diffs = run(jax.random.split(reset_key, num_envs), actions)
    safe = np.asarray(safe) > 0
    if not safe.any():
        raise ValueError("every stroke was unsafe: lower action_fraction")
    tip, joint, reward = (np.asarray(diffs[k])[safe] for k in ("tip", "joint", "reward"))
    return {
        "tip_mm_mean": float(1000 * tip.mean()),
        "tip_mm_max": float(1000 * tip.max()),
        "joint_mrad_mean": float(1000 * joint.mean()),
        "joint_mrad_max": float(1000 * joint.max()),
        "reward_abs_diff_mean": float(reward.mean()),
        "strokes_compared": float(safe.mean()),
    }
