"""The deployed sketching agent (paper §III-E): Commander -> Stroker -> physics -> canvases.

One jitted function, vmapped over a batch of targets, scans the Commander's strokes (with
native MuJoCo, ``RolloutConfig.sim="mujoco"``, the same pieces run jitted around a host loop
whose physics is ``ddhrl.stroker.native``). Each stroke:

1. the Commander acts (deterministically) on its imaginary canvas, pen position and target
   (with ``RolloutConfig.refine``, in the refined of two candidate sketches: it has planned the
   whole sketch, the plan was refined through the canvas, and its goal is the offset from the
   pen to the plan's next end point);
2. its action in paper units ``(down, dx, dy)`` is the Stroker's goal: the Stroker's
   observation is ``[q, goal]`` (``StrokerEnv.observe``, with its features if the Stroker was
   trained with them) with ``q`` the arm's joint state, carried over from the previous stroke
   (the arm starts at its initial pose ``start_pose``, ``ddhrl.stroker.robot.Robot``'s, by
   default the pose above the canvas centre, where the Commander's pen starts);
3. the Stroker acts (deterministically) and the arm executes the joint deltas: physics (MJX,
   or native MuJoCo on the host's cores, with the drawing condition's scene) or forward
   kinematics;
4. the Stroker env records the pen tip over the stroke (the MuJoCo site: the real pen) and the
   arm's joint angles after every substep (what the encoders report);
5. **sync** (the paper's synchronisation, "tracking the pentip position [...] using forward
   kinematics"): the robot estimates its tip over the stroke from the joint trace alone
   (``ddhrl.stroker.robot.Robot.kinematic_tip``: the quasi-static spring pen on the nominal
   surface, its forward kinematics MuJoCo's of the arm's model, no
   camera, no knowledge of the surface or the pen's spring), and the Commander's imaginary
   canvas gets the ink of that estimated trace wherever it touches the surface, drawn with the
   tool the robot holds (the condition's line width and ink, which the operator knows: the
   imaginary canvas is meant to be the paper as the robot sees it), and its pen moves to the
   estimated end (clipped to the canvas). So it plans the next stroke on what is on the paper as
   far as the robot can tell: including a pen-down stroke that starts lifted, whose pen lands
   only part of the way along, and a pen-up stroke that leaves the paper only part of the way
   along (joint-space interpolation lowers and lifts the pen on a slant), where a canvas updated
   with the end point alone would draw the whole segment or nothing. The Stroker's goal is
   relative to its real tip, so the two agree from stroke to stroke. **no sync** (the ablation):
   the Commander draws its commanded segment (with the same tool) and its pen moves to the
   commanded end point, as in training; the Stroker still aims from its real tip, so its errors
   accumulate unseen.

The real canvas is what the pen leaves on the paper: the recorded tip trace (the stroke's start
and every substep's tip) is a polyline, and each of its pieces whose two ends touch the real
surface (within the Stroker's ``contact_tolerance`` of ``conditions.surface_z``) is ink of the
condition's line width. A stroke's pieces are united (the ink of a pixel is that of its nearest
piece, so a dense trace is one line, not a hundred overlapping ones) and the stroke is
composited onto the canvas like the Commander's strokes are.

With refinement the rollout draws two candidate sketches of every target, the policy's own
closed-loop one (exactly the unrefined rollout's) and the refined plan's, and keeps the one
``choose_sketch`` picks: the refined plan is open loop, and where the Commander's closed-loop
corrections on its synced canvas beat it, refinement must not undo them.

``Deployment.track`` has the Stroker draw a plan given from outside (end points and pen-down
flags, ``tracking_plan`` of polylines), tracked as the refined candidate tracks its plan: the
Commander does not act.

The drawing condition (its MJX scene fields, surface height, line width and ink) and sync are
arrays given to the compiled rollout (a ``Setting``), not constants compiled into it: one
compile serves every condition, with and without sync.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.commander import refine
from ddhrl.commander.env import CommanderEnv, check_targets, paper_action, play_episode
from ddhrl.core import canvas
from ddhrl.core.quality import relative_l2
from ddhrl.deploy.policy import Policy
from ddhrl.sac.networks import deterministic_action
from ddhrl.stroker import arms, conditions, robot
from ddhrl.stroker.config import SIMS, PhysicsOptions, StrokerConfig, default_sim
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.native import NativeStrokes

START_NOISE_PX = 1e-3
"""How far (px; 5 um on the sheet) the start pose's tip may lie from the Commander's start pen
and still count as there: the poses are solved to ~1e-5 px."""
ERROR_KEYS = ("tip_error_mm", "angle_error_deg", "euler_error_deg", "unsafe",
              "unsafe/joint_limit", "unsafe/pen_travel", "unsafe/clearance", "unsafe/nonfinite")
"""Per-stroke Stroker metrics kept from its env (paper Fig. 4b-d, and unsafe strokes by
cause)."""


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """How to compose a Commander/Stroker pair: what is compiled into the rollout. The drawing
    condition and sync are a ``Setting``, an argument of the compiled rollout."""

    strokes: int | None = None
    """Commander steps per sketch; None: the Commander's episode length (paper: 50)."""
    n_substeps: int | None = None
    """Physics steps per stroke; None: the Stroker's. With ``physics["timestep"]`` it sets a
    stroke's duration."""
    physics: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Overrides of the Stroker's ``ddhrl.stroker.config.PhysicsOptions``, by field name (e.g.
    ``{"timestep": 0.004, "integrator": "implicitfast"}``: the servos' damping integrated
    implicitly, so a longer timestep stays stable); the fields not named keep the Stroker's, and
    a ``None`` is the scene XML's value, as in ``PhysicsOptions``."""
    sim: str | None = None
    """Who simulates the arm (``ddhrl.stroker.config.SIMS``): "mjx" (the whole rollout one
    jitted function), "mujoco" (native MuJoCo on the host's cores, a host loop over strokes:
    ``ddhrl.stroker.native``) or "kinematic" (forward kinematics: no dynamics). None becomes
    ``default_sim()`` when the config is made: the one place a rollout's simulator is chosen,
    so ``sim`` always says who simulates."""
    start_pose: int = arms.CENTRE_POSE
    """Which of the arm's initial poses it starts from (``Robot.initial_poses``); the
    default's tip is over the canvas centre."""
    refine: refine.RefineConfig | None = None
    """Test-time refinement (``ddhrl.commander.refine``): besides the unrefined sketch, the
    Commander plans its whole sketch on its imaginary canvas, the plan is refined through the
    canvas, and the Stroker tracks the refined plan's end points from wherever the (synced) pen is;
    per target the rollout keeps the refined sketch only where it is closer to the target, so
    refinement never makes a sketch worse than None does (``choose_sketch``).
    None: the Commander acts stroke by stroke on the canvas as it is."""
    stop_on_unsafe: bool = True
    """A protective stop: after the first unsafe stroke (joint limit, pen pushed past its
    travel, a link at the table, non-finite state) the arm and the Commander halt, and the
    sketch is what was drawn until then. False keeps simulating whatever the arm does."""

    def __post_init__(self):
        if self.strokes is not None and self.strokes < 1:
            raise ValueError(f"RolloutConfig.strokes must be >= 1, got {self.strokes}")
        if self.n_substeps is not None and self.n_substeps < 1:
            raise ValueError(f"RolloutConfig.n_substeps must be >= 1, got {self.n_substeps}")
        self.physics_options(PhysicsOptions())  # checks the overrides
        if self.sim is not None and self.sim not in SIMS:
            raise ValueError(f"RolloutConfig.sim must be one of {SIMS}, got {self.sim!r}")
        object.__setattr__(self, "sim", self.sim or default_sim())
        if not 0 <= self.start_pose < arms.INITIAL_POSE_COUNT:
            raise ValueError(
                f"RolloutConfig.start_pose must be in [0, {arms.INITIAL_POSE_COUNT}), got "
                f"{self.start_pose}"
            )

    def physics_options(self, trained: PhysicsOptions) -> PhysicsOptions:
        """``trained`` (the Stroker's) with ``physics``'s overrides."""
        unknown = set(self.physics) - {f.name for f in dataclasses.fields(PhysicsOptions)}
        if unknown:
            raise ValueError(f"RolloutConfig.physics: no PhysicsOptions field "
                             f"{', '.join(sorted(unknown))}")
        try:
            return dataclasses.replace(trained, **self.physics)
        except ValueError as error:
            raise ValueError(f"RolloutConfig.physics: {error}") from error

    def stroker_config(self, trained: StrokerConfig) -> StrokerConfig:
        """The Stroker env as deployed: ``trained`` (its training's) simulated by ``sim``,
        with ``n_substeps`` and ``physics``'s overrides."""
        return dataclasses.replace(
            trained, mode="kinematic" if self.sim == "kinematic" else "physics",
            n_substeps=self.n_substeps or trained.n_substeps,
            physics=self.physics_options(trained.physics))


class Setting(NamedTuple):
    """A drawing condition and sync as arrays (``Deployment.setting`` makes one)."""

    sync: jax.Array  # () bool: update the imaginary canvas and pen with the reached tip
    scene: dict[str, jax.Array]  # the condition's MuJoCo model fields (physics; else empty)
    surface_z: jax.Array  # () m: where the real surface is, for the ink
    line_width: jax.Array  # () px
    ink: jax.Array  # () opacity


class Sketches(NamedTuple):
    """A batch of ``N`` deployed sketches of ``T`` strokes with ``S`` physics substeps each."""

    imaginary: jax.Array  # (N, H, W) the Commander's canvas at the end
    real: jax.Array  # (N, H, W) the ink the pen left
    rel_l2_imaginary: jax.Array  # (N,) |V - I| / |I|
    rel_l2_real: jax.Array  # (N,)
    joints: jax.Array  # (N, T + 1, n) arm joint angles at the start and after each stroke
    servo_targets: jax.Array  # (N, T, n) each stroke's joint targets (the Stroker's command)
    pen: jax.Array  # (N, T + 1, 2) the Commander's pen (px) at the start and after each stroke
    commanded: jax.Array  # (N, T, 2) each stroke's end point as commanded (px)
    reached: jax.Array  # (N, T, 2) the tip each stroke reached (px)
    pen_down: jax.Array  # (N, T) the Commander's pen-down flag
    executed: jax.Array  # (N, T) 1 for strokes executed, 0 after a protective stop
    tip_trace: jax.Array  # (N, T, S, 3) the tip after each substep (m, world frame)
    tip_contact: jax.Array  # (N, T, S) 1 where that tip touches the real surface
    errors: dict[str, jax.Array]  # ERROR_KEYS + "drift_mm": (N, T); valid where executed;
    # with refinement also "refined": (N, T) 1 for every stroke of a sketch whose refined
    # candidate was kept (``choose_sketch``)


class Deployment(NamedTuple):
    """A pair of policies composed for deployment; ``run`` is the jitted rollout."""

    config: RolloutConfig
    commander_env: CommanderEnv
    stroker_env: StrokerEnv
    run: Callable[..., Sketches]
    """``run(commander_params, stroker_params, targets (N, H, W), setting) -> Sketches``:
    jitted, except for native MuJoCo (``config.sim == "mujoco"``), whose host loop also takes
    ``strokes_`` (a shorter sketch, e.g. 1 to compile its pieces)."""
    track: Callable[..., Sketches]
    """``track(commander_params, stroker_params, targets (N, H, W), ends (N, P, 2), downs
    (N, P), setting) -> Sketches``: the Stroker draws a given plan of ``P`` strokes (end points
    in canvas px, pen-down flags; the pen up before the first), each goal the offset from the
    Commander's pen, synced or not as ``setting`` says, to the plan's next end
    (``refine.tracking_goal``), as the refined candidate tracks its plan; the Commander does
    not act, and its imaginary canvas holds the plan's ink as the robot sees it. No
    candidate is chosen (the plan is drawn as given) and the protective stop is ``run``'s."""

    def setting(
        self, condition: conditions.DrawingCondition = conditions.CONDITIONS["sim"],
        sync: bool = True,
    ) -> Setting:
        """``condition`` and ``sync`` as ``run``'s argument; a condition that changes the
        physics needs physics mode."""
        physics = self.config.sim != "kinematic"
        if condition.changes_physics and not physics:
            raise ValueError(
                "this drawing condition changes the physics; run the Stroker in physics mode"
            )
        scene = conditions.scene_fields(self.stroker_env.mj_model, condition) if physics else {}
        width = condition.line_width or self.commander_env.config.pen_width
        return Setting(
            sync=jnp.asarray(sync),
            scene={k: jnp.asarray(v) for k, v in scene.items()},
            surface_z=jnp.asarray(conditions.surface_z(condition), jnp.float32),
            line_width=jnp.asarray(width, jnp.float32),
            ink=jnp.asarray(condition.ink, jnp.float32),
        )

    def sketch(
        self, commander: Policy, stroker: Policy, targets,
        condition: conditions.DrawingCondition = conditions.CONDITIONS["sim"],
        sync: bool = True,
    ) -> Sketches:
        """Deploy on ``targets`` (``(N, H, W)`` ink in [0, 1]) with the two policies' params
        under ``condition``, with or without sync."""
        size = self.commander_env.config.size
        batch = jnp.asarray(check_targets(targets, size))
        return self.run(commander.actor_params, stroker.actor_params, batch,
                        self.setting(condition, sync))


def _select(flag: jax.Array, on_true, on_false):
    return jax.tree.map(lambda a, b: jnp.where(flag, a, b), on_true, on_false)


def unsafe_strokes(sketch: Sketches) -> jax.Array:
    """How many of one sketch's executed strokes were unsafe (with a protective stop, 0 or 1:
    the stroke it stopped at)."""
    return jnp.sum(sketch.errors["unsafe"] * sketch.executed)


def choose_sketch(closed: Sketches, refined: Sketches) -> Sketches:
    """Of one target's two candidate sketches, the refined plan's where its real canvas is
    closer to the target, its imaginary one no further (the rel-L2s the evaluation reports:
    neither gets worse) and it has no more unsafe strokes, else the policy's closed-loop one
    (ties and non-finite scores too), whole: canvases, joints, traces and flags of one
    candidate. ``errors["refined"]`` records which.

    The choice is made in the simulated rollout, before anything is drawn on paper: the chosen
    sketch is the one deploy reports and whose servo targets a real arm would replay, so the
    paper is drawn once. It is as good as the simulation's ink under the drawing condition, not
    a look at the paper."""
    better = ((refined.rel_l2_real < closed.rel_l2_real)
              & (refined.rel_l2_imaginary <= closed.rel_l2_imaginary)
              & (unsafe_strokes(refined) <= unsafe_strokes(closed)))
    chosen = _select(better, refined, closed)
    flag = jnp.broadcast_to(better.astype(jnp.float32), closed.executed.shape)
    return chosen._replace(errors={**chosen.errors, "refined": flag})


def trace_contact(tips: jax.Array, surface_z: float, tolerance: float) -> jax.Array:
    """1.0 where a tip (``(..., 3)``) touches the surface at height ``surface_z``."""
    return (tips[..., 2] - surface_z < tolerance).astype(jnp.float32)


def draw_trace(
    canvas_: jax.Array,
    points: jax.Array,
    touching: jax.Array,
    width: float,
    ink: float = 1.0,
) -> jax.Array:
    """Ink the polyline ``points`` (``(K, 2)`` px) where both ends of a piece touch
    (``touching``: ``(K,)``); the pieces are united, then composited onto ``canvas_``."""
    drawn = touching[:-1] * touching[1:] > 0.5
    centres = canvas.pixel_centres(canvas_.shape)
    distances = jax.vmap(canvas.segment_distance, in_axes=(None, 0, 0))(
        centres, points[:-1], points[1:]
    )
    nearest = jnp.min(jnp.where(drawn[:, None, None], distances, jnp.inf), axis=0)
    alpha = ink * jnp.clip(0.5 * width + 0.5 - nearest, 0.0, 1.0)
    return canvas.composite(canvas_, alpha)


def ink_timing(sketches: Sketches, stroker_config: StrokerConfig,
               min_length_px: float = 1.0) -> tuple[float, float]:
    """``(landing, lifting)`` of the arm that drew ``sketches`` (``refine.RefineConfig``'s):
    the median share of the way, start to end in the canvas plane, at which the tip first
    touches the paper on pen-down strokes after a pen-up one, and last touches it on pen-up
    strokes after a pen-down one. Executed strokes after the first, at least ``min_length_px``
    long; 0 where ``sketches`` has no such stroke."""
    tips = np.asarray(robot.of(stroker_config).world_to_canvas(
        np.asarray(sketches.tip_trace)[..., :2], stroker_config.canvas_px,
        stroker_config.metres_per_px))  # (N, T, S, 2)
    start, tips = tips[:, :-1, -1], tips[:, 1:]
    way = tips[:, :, -1] - start
    length2 = np.einsum("ntk,ntk->nt", way, way)
    progress = np.einsum("ntsk,ntk->nts", tips - start[:, :, None], way) / np.maximum(
        length2, 1e-12)[..., None]
    touching = np.asarray(sketches.tip_contact)[:, 1:] > 0.5
    down = np.asarray(sketches.pen_down) > 0.5
    before, down = down[:, :-1], down[:, 1:]
    valid = ((np.asarray(sketches.executed)[:, 1:] > 0.5) & (length2 >= min_length_px**2)
             & touching.any(-1))
    first = np.take_along_axis(progress, touching.argmax(-1)[..., None], -1)[..., 0]
    last_index = touching.shape[-1] - 1 - touching[..., ::-1].argmax(-1)
    last = np.take_along_axis(progress, last_index[..., None], -1)[..., 0]
    landing, lifting = first[valid & down & ~before], last[valid & ~down & before]
    return (float(np.clip(np.median(landing), 0.0, 0.99)) if landing.size else 0.0,
            float(np.clip(np.median(lifting), 0.0, 0.99)) if lifting.size else 0.0)


def make_rollout(
    commander: Policy, stroker: Policy, config: RolloutConfig | None = None
) -> Deployment:
    """Compose ``commander`` and ``stroker`` (``ddhrl.deploy.policy`` loads them) for deployment."""
    config = config or RolloutConfig()
    sim = config.sim
    c_cfg = commander.config.env
    s_cfg = config.stroker_config(stroker.config.env)
    cenv = CommanderEnv(np.ones((1, *c_cfg.shape), np.float32), c_cfg)
    senv = StrokerEnv(s_cfg, sim=sim)
    strokes = config.strokes or c_cfg.episode_length
    shape, size = c_cfg.shape, c_cfg.size
    arm = senv.robot
    q_start = jnp.asarray(arm.initial_poses[config.start_pose], jnp.float32)
    c_actor, s_actor = commander.networks.actor, stroker.networks.actor
    # The closed-loop sketch comes first and alone without refinement; refined: the plan's.
    candidates = (False,) if config.refine is None else (False, True)

    def to_px(tip: jax.Array) -> jax.Array:
        return arm.world_to_canvas(tip[..., :2], s_cfg.canvas_px, s_cfg.metres_per_px)

    def start(env, c_params, setting, target, refined, given=None):
        """The first carry, joints and pen; ``refined`` (static): the carry holds the refined
        plan, which ``plan`` then tracks; ``given``: ``(ends, downs)``, a plan to track."""
        s_state = env.reset(jax.random.PRNGKey(0))
        # The block's pose is ours to choose; the env's reset picks one at random.
        s_state = s_state.replace(pipeline_state=env.init_pipeline(q_start))
        c_state = cenv.reset_to(target)
        tip_px = jnp.clip(to_px(env.pen_tip(s_state.pipeline_state)), 0.0, size)
        sketch = c_state.pipeline_state
        # The start pose is solved to hover over the Commander's start pen: where the tip is
        # there to within float noise, the Commander's own pen is kept, so that MJX's and
        # MuJoCo's last digits cannot put the pen on different sides of a pixel's edge.
        noise = jnp.all(jnp.abs(tip_px - sketch.pen) < START_NOISE_PX)
        sketch = sketch.replace(pen=jnp.where(setting.sync & ~noise, tip_px, sketch.pen))
        c_state = c_state.replace(pipeline_state=sketch, obs=cenv.observe(sketch))
        if given is not None:
            c_state = c_state.replace(info={**c_state.info, "plan_end": given[0],
                                            "plan_down": given[1]})
        elif refined:
            _, actions = play_episode(cenv, c_actor, c_params, target, sketch.pen)
            actions = refine.refine_plan(c_cfg, config.refine, target, sketch.pen, actions)
            _, ends, downs = refine.draw_plan(c_cfg, sketch.pen, actions)
            c_state = c_state.replace(info={**c_state.info, "plan_end": ends, "plan_down": downs})
        carry = (c_state, s_state, jnp.zeros(shape, jnp.float32), jnp.ones((), bool))
        return carry, env.joint_angles(s_state.pipeline_state), sketch.pen

    def plan(env, c_params, s_params, carry):
        """The stroke both policies choose: the Commander's goal (its action on its canvas, or
        where the carry holds a refined plan the offset to the plan's next end), the Stroker's
        state with it as its observation, and the Stroker's command."""
        c_prev, s_prev = carry[:2]
        if "plan_end" not in c_prev.info:
            c_loc, _ = c_actor.apply(c_params, c_prev.obs)
            goal = paper_action(deterministic_action(c_loc))
        else:
            sketch, planned = c_prev.pipeline_state, c_prev.info
            goal = refine.tracking_goal(c_cfg, sketch.pen, planned["plan_end"][sketch.step],
                                        planned["plan_down"][sketch.step])
        s_obs = env.observe(s_prev.pipeline_state, goal)
        s_loc, _ = s_actor.apply(s_params, s_obs)
        s_posed = s_prev.replace(obs=s_obs)
        command = env.command(s_posed, deterministic_action(s_loc))
        return goal, s_posed, command

    def advance(env, setting, carry, goal, s_posed, command, result):
        """The canvases, pens and records after the planned stroke ended in ``result``."""
        c_prev, s_prev, real_prev, active = carry
        sketch = c_prev.pipeline_state
        s_state = env.conclude(s_posed, command, result)

        start_tip, trace = s_state.info["stroke_start"], s_state.info["tip_trace"]
        reached = to_px(trace[-1])
        commanded, down = canvas.stroke_end(sketch.pen, goal, c_cfg.half_size, shape)
        def synced():
            joints = jnp.concatenate([env.joint_angles(s_prev.pipeline_state)[None],
                                      s_state.info["joint_trace"]])
            tips = jax.vmap(arm.kinematic_tip)(joints)[0]
            touching = trace_contact(tips, arms.SURFACE_Z, s_cfg.contact_tolerance)
            px = to_px(tips)
            return draw_trace(sketch.canvas, px, touching, setting.line_width,
                              setting.ink), jnp.clip(px[-1], 0.0, size)

        def as_commanded():
            drawn = canvas.draw_segment(sketch.canvas, sketch.pen, commanded,
                                        down * setting.ink, setting.line_width)
            return drawn, commanded

        # ``setting`` is not batched, so under vmap this stays a branch: one update is computed.
        drawn, pen = jax.lax.cond(setting.sync, synced, as_commanded)
        sketch = sketch.replace(canvas=drawn, pen=pen, step=sketch.step + 1)
        c_state = c_prev.replace(pipeline_state=sketch, obs=cenv.observe(sketch))

        tips = jnp.concatenate([start_tip[None], trace])
        touching = trace_contact(tips, setting.surface_z, s_cfg.contact_tolerance)
        real = draw_trace(real_prev, to_px(tips), touching, setting.line_width, setting.ink)
        errors = {k: s_state.metrics[k] for k in ERROR_KEYS}
        errors["drift_mm"] = 1000.0 * s_cfg.metres_per_px * jnp.linalg.norm(sketch.pen - reached)
        out = {
            "q": env.joint_angles(s_state.pipeline_state),
            "servo_targets": command.q_target,
            "pen": sketch.pen,
            "commanded": commanded,
            "reached": reached,
            "pen_down": down,
            "tip_trace": trace,
            "tip_contact": touching[1:],
            "errors": errors,
        }
        # After a protective stop, strokes leave everything as it was.
        still = {
            "q": env.joint_angles(s_prev.pipeline_state),
            "servo_targets": env.joint_angles(s_prev.pipeline_state),
            "pen": c_prev.pipeline_state.pen,
            "reached": to_px(start_tip),
            "tip_trace": jnp.broadcast_to(start_tip, trace.shape),
            "tip_contact": jnp.zeros_like(touching[1:]),
        }
        halted = (c_prev, s_prev, real_prev, out | still)
        c_state, s_state, real, out = _select(active, (c_state, s_state, real, out), halted)
        out["executed"] = active.astype(jnp.float32)
        if config.stop_on_unsafe:
            active = active & (s_state.metrics["unsafe"] < 0.5)
        return (c_state, s_state, real, active), out

    def finish(target, carry, q0, pen0, out):
        c_state, _, real, _ = carry
        imaginary = c_state.pipeline_state.canvas
        return Sketches(
            imaginary=imaginary,
            real=real,
            rel_l2_imaginary=relative_l2(imaginary, target),
            rel_l2_real=relative_l2(real, target),
            joints=jnp.concatenate([q0[None], out["q"]]),
            servo_targets=out["servo_targets"],
            pen=jnp.concatenate([pen0[None], out["pen"]]),
            commanded=out["commanded"],
            reached=out["reached"],
            pen_down=out["pen_down"],
            executed=out["executed"],
            tip_trace=out["tip_trace"],
            tip_contact=out["tip_contact"],
            errors=out["errors"],
        )

    if sim == "mujoco":
        return Deployment(config, cenv, senv, *_native_run(
            senv, strokes, candidates, start, plan, advance, finish))

    def candidate(c_params, s_params, target, setting, refined, given=None):
        # A scan of its own, shaped as the unrefined rollout's: the closed-loop candidate is
        # the sketch ``refine=None`` draws, not a slice of a wider batch.
        env = senv.with_scene(setting.scene) if sim == "mjx" else senv

        def body(carry, _):
            goal, s_posed, command = plan(env, c_params, s_params, carry)
            result = env.execute(s_posed.pipeline_state, command.q_target)
            return advance(env, setting, carry, goal, s_posed, command, result)

        carry, q0, pen0 = start(env, c_params, setting, target, refined, given)
        length = strokes if given is None else given[1].shape[0]
        carry, out = jax.lax.scan(body, carry, length=length)
        return finish(target, carry, q0, pen0, out)

    def one(c_params, s_params, target, setting):
        return _chosen([candidate(c_params, s_params, target, setting, refined)
                        for refined in candidates])

    def tracked(c_params, s_params, target, ends, downs, setting):
        return candidate(c_params, s_params, target, setting, False, (ends, downs))

    run = jax.jit(jax.vmap(one, in_axes=(None, None, 0, None)))
    track = jax.jit(jax.vmap(tracked, in_axes=(None, None, 0, 0, 0, None)))
    return Deployment(config=config, commander_env=cenv, stroker_env=senv, run=run,
                      track=track)


def tracking_plan(lines_px, start_px, reach_px: float) -> tuple[np.ndarray, np.ndarray]:
    """``(ends (P, 2), downs (P,))``: a plan for ``Deployment.track`` that draws the polylines
    ``lines_px`` (each ``(L, 2)`` canvas px) in their order from ``start_px``: a pen-up travel
    to each line's start, a pen-down stroke of no length there, then its segments pen-down,
    every move cut into equal strokes of at most ``reach_px`` along each axis (the stroke
    square's half-size: what a goal can say). The stroke in place lands the pen where the line
    begins: a pen-down stroke from the air lands only part of the way along (the joints
    interpolate lowering and moving together), which on a tiled sketch's short strokes loses a
    line's first segment."""
    ends, downs = [], []
    at = np.asarray(start_px, np.float64)
    for line in lines_px:
        line = np.asarray(line, np.float64)
        for point, down in zip(line, [0.0] + [1.0] * (len(line) - 1), strict=True):
            pieces = max(1, int(np.ceil(np.abs(point - at).max() / reach_px - 1e-9)))
            ends += [at + (point - at) * (i / pieces) for i in range(1, pieces + 1)]
            downs += [down] * pieces
            at = point
            if not down:
                ends.append(point)
                downs.append(1.0)
    return (np.asarray(ends, np.float32).reshape(-1, 2), np.asarray(downs, np.float32))


def _chosen(sketches: list[Sketches]) -> Sketches:
    """The only candidate, or ``choose_sketch`` of the closed-loop and the refined one."""
    return sketches[0] if len(sketches) == 1 else choose_sketch(*sketches)


def _concat(trees: list) -> object:
    return jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


def _part(tree, i: int, n: int) -> object:
    return jax.tree.map(lambda x: x[i * n:(i + 1) * n], tree)


def _native_run(env: StrokerEnv, strokes: int, candidates: tuple[bool, ...], start, plan,
                advance, finish):
    """``(run, track)`` for native MuJoCo: the rollout's pieces jitted and vmapped, the physics
    of each stroke on the host (``ddhrl.stroker.native``), the loop over strokes in Python; the
    candidates' strokes are simulated as one batch. ``strokes`` may be overridden per call
    (``strokes=1`` compiles every piece at the cost of one stroke)."""
    start_ = {refined: jax.jit(jax.vmap(
        lambda c, target, setting, refined=refined: start(env, c, setting, target, refined),
        in_axes=(None, 0, None))) for refined in candidates}
    given_ = jax.jit(jax.vmap(
        lambda c, target, setting, ends, downs: start(env, c, setting, target, False,
                                                      (ends, downs)),
        in_axes=(None, 0, None, 0, 0)))
    plan_ = jax.jit(jax.vmap(lambda c, s, carry: plan(env, c, s, carry), in_axes=(None, None, 0)))
    advance_ = jax.jit(jax.vmap(
        lambda setting, carry, goal, posed, command, result: advance(
            env, setting, carry, goal, posed, command, result),
        in_axes=(None, 0, 0, 0, 0, 0)))
    finish_ = jax.jit(jax.vmap(finish))
    chosen_ = jax.jit(jax.vmap(lambda *sketches: _chosen(list(sketches))))
    simulators: dict[tuple, NativeStrokes] = {}

    def execute(c_params, s_params, targets, setting: Setting, starts, n_strokes: int):
        scene = {k: np.asarray(v) for k, v in setting.scene.items()}
        key = tuple((k, v.tobytes()) for k, v in sorted(scene.items()))
        if key not in simulators:
            simulators[key] = NativeStrokes(env, scene)
        physics, n = simulators[key], len(targets)
        carries = [carry for carry, _, _ in starts]
        outs: list[list] = [[] for _ in starts]
        for _ in range(n_strokes):
            planned = [plan_(c_params, s_params, carry) for carry in carries]
            result = physics.execute(
                _concat([posed.pipeline_state for _, posed, _ in planned]),
                _concat([command.q_target for _, _, command in planned]),
                active=_concat([carry[3] for carry in carries]))
            for i, (goal, posed, command) in enumerate(planned):
                carries[i], out = advance_(setting, carries[i], goal, posed, command,
                                           _part(result, i, n))
                outs[i].append(out)
        return [finish_(targets, carry, q0, pen0,
                        jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *out))
                for carry, (_, q0, pen0), out in zip(carries, starts, outs, strict=True)]

    def run(c_params, s_params, targets, setting: Setting, strokes_: int | None = None):
        starts = [start_[refined](c_params, targets, setting) for refined in candidates]
        return chosen_(*execute(c_params, s_params, targets, setting, starts,
                                strokes_ or strokes))

    def track(c_params, s_params, targets, ends, downs, setting: Setting):
        starts = [given_(c_params, targets, setting, ends, downs)]
        return execute(c_params, s_params, targets, setting, starts, downs.shape[1])[0]

    return run, track
