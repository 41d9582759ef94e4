"""A deployed sketch as a robot program or a plot, checked in simulation before it is written.

``from_sketches`` takes one sketch of a ``rollout.Sketches`` batch: the joint servo targets of
its executed strokes (what the arm is told, one every ``stroke_s`` seconds: the Stroker's
control rate), the joints the simulated arm reached, the pen-down flags, and the planned
(Commander) and simulated (pen tip) end points. ``replay`` plays the servo targets again in
native MuJoCo from the start pose (the deployment's scene, every substep) and ``violations``
checks the replayed motion against the arm's limits (``LIMITS``). ``visit_in_order`` rebuilds
the program to draw its pen-down runs in vpype's order (``plot.order``), with direct pen-up
travel between them. The writers make a JSON or CSV trajectory and a URScript program (for an
arm that runs one); ``strokes_mm`` gives the polylines that ``plot`` lays out as SVG or G-code.

Frames and units: joints in rad; the robot's base frame is the scene's world frame (the base
at the origin, z up, the table top and sheet at ``arms.SURFACE_Z``); sheet coordinates are
millimetres from the sheet's top-left corner, x right, y down (the canvas's image axes), the
sheet 210 x 210 mm centred at the arm's ``drawing_centre``.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import io
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.core.geometry import DRAWING_HALF_SIZE
from ddhrl.deploy import plot
from ddhrl.deploy.plot import SHEET_MM
from ddhrl.stroker import arms, robot
from ddhrl.stroker.env import StrokerEnv


@dataclasses.dataclass(frozen=True)
class Limits:
    """What the exported motion must respect: the arm's joint range, speed, acceleration and,
    where its maker publishes one, jerk, per joint, and its TCP speed (``arms.Arm``, which
    says where each comes from: ``Arm.limits_source``). The clearances are the scene's: the
    arm's safety radii above the table for the links and the tool, the pen's
    ``arms.PEN_TRAVEL``; ink only on the sheet."""

    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    joint_speed: tuple[float, ...]
    joint_acceleration: tuple[float, ...]
    joint_jerk: tuple[float, ...] | None
    tcp_speed: float
    sheet_margin_m: float = 0.0

    @classmethod
    def of(cls, arm: arms.Arm) -> Limits:
        return cls(arm.joint_lower, arm.joint_upper, arm.joint_speed, arm.joint_acceleration,
                   arm.joint_jerk, arm.tcp_speed)


LIMITS = {name: Limits.of(arm) for name, arm in arms.ARMS.items()}
"""Each arm's limits, by name."""
PROGRAMS = ("urscript",)
"""The robot program formats there are writers for; an arm runs those its spec names."""


def check_program(arm: arms.Arm, program: str) -> None:
    """Raises ``ValueError`` unless ``arm``'s controller runs ``program``."""
    if program not in arm.programs:
        raise ValueError(f"the {arm.title} runs no {program} program; export its joint "
                         "trajectory (trajectory or csv) instead")


class Trajectory(NamedTuple):
    """One sketch's executed strokes (``K`` of them) by an arm of ``n`` joints."""

    robot: robot.Robot  # the arm that draws it
    stroke_s: float  # seconds per stroke (the control period)
    substep_s: float  # the simulation's timestep
    start: np.ndarray  # (n,) joints before the first stroke (rad)
    servo_targets: np.ndarray  # (K, n) each stroke's joint targets (rad)
    joints: np.ndarray  # (K, n) joints the simulated arm reached at each stroke's end
    pen_down: np.ndarray  # (K,) the Commander's pen-down flag
    planned_mm: np.ndarray  # (K, 2) the Commander's end points on the sheet
    tip_mm: np.ndarray  # (K, 2) the simulated tip at each stroke's end on the sheet
    trace_m: np.ndarray  # (K, S, 3) the simulated tip after each substep (base frame)
    contact: np.ndarray  # (K, S) 1 where that tip touches the sheet
    pen_mm: np.ndarray  # (K, 2) the Commander's pen at each stroke's start (the synced tip)


def sheet_mm(xy_m: np.ndarray, arm: robot.Robot) -> np.ndarray:
    """Base-frame (x, y) in metres -> millimetres on ``arm``'s sheet (top-left origin, y
    down): the canvas's image coordinates with millimetre pixels."""
    return np.asarray(arm.world_to_canvas(jnp.asarray(xy_m), SHEET_MM, 1e-3))


def from_sketches(sketches, index: int, env: StrokerEnv) -> Trajectory:
    """The ``index``-th sketch of a ``rollout.Sketches`` batch deployed with ``env`` (the
    deployment's ``stroker_env``; physics)."""
    one = jax.tree.map(lambda x: np.asarray(x[index]), sketches)
    keep = one.executed > 0.5
    mpp = env.config.metres_per_px
    to_mm = 1000.0 * mpp
    return Trajectory(
        robot=env.robot,
        stroke_s=float(env.config.n_substeps * env.mj_model.opt.timestep),
        substep_s=float(env.mj_model.opt.timestep),
        start=one.joints[0],
        servo_targets=one.servo_targets[keep],
        joints=one.joints[1:][keep],
        pen_down=one.pen_down[keep],
        planned_mm=one.commanded[keep] * to_mm,
        tip_mm=sheet_mm(one.tip_trace[keep][:, -1, :2], env.robot),
        trace_m=one.tip_trace[keep],
        contact=one.tip_contact[keep],
        pen_mm=one.pen[:-1][keep] * to_mm,
    )


def _pose_error(arm: robot.Robot, q: jax.Array, target: jax.Array) -> jax.Array:
    """(6,) flange position error (m) and orientation error (rad, small-angle) of ``q``."""
    pose = arm.flange_pose(q)
    rotation = 0.5 * jnp.sum(jnp.cross(pose[:3, :3].T, target[:3, :3].T), axis=0)
    return jnp.concatenate([target[:3, 3] - pose[:3, 3], rotation])


@functools.partial(jax.jit, static_argnums=0)
def _solve(arm: robot.Robot, seed: jax.Array, target: jax.Array) -> jax.Array:
    """Damped least squares from ``seed`` to the flange pose ``target`` (a redundant arm's
    least-norm steps)."""

    def step(q, _):
        error = _pose_error(arm, q, target)
        jac = -jax.jacfwd(_pose_error, argnums=1)(arm, q, target)
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + 1e-6 * jnp.eye(6), error)
        return q + dq, None

    q, _ = jax.lax.scan(step, seed, length=12)
    return q


def retarget(trajectory: Trajectory, offset_xy) -> tuple[Trajectory, float]:
    """The trajectory for the sheet moved by ``offset_xy`` (m, base frame; same height and
    orientation): every joint configuration's flange pose moved by the offset, solved by
    damped least squares from the previous solution. Returns it and the largest flange pose
    error left (m or rad). The tip trace and the sheet coordinates stay the original sheet's
    (what is drawn on the sheet does not change); ``replay`` simulates the moved joints."""
    shift = jnp.asarray([*np.asarray(offset_xy, np.float32), 0.0])
    arm = trajectory.robot

    def moved(q):
        pose = arm.flange_pose(jnp.asarray(q, jnp.float32))
        return pose.at[:3, 3].add(shift)

    seed = jnp.asarray(trajectory.start, jnp.float32)
    solved, worst = [], 0.0
    for q in (trajectory.start, *trajectory.servo_targets, *trajectory.joints):
        target = moved(q)
        seed = _solve(arm, seed, target)
        worst = max(worst, float(jnp.max(jnp.abs(_pose_error(arm, seed, target)))))
        solved.append(np.asarray(seed, np.float64))
    k = len(trajectory.servo_targets)
    out = trajectory._replace(start=solved[0], servo_targets=np.array(solved[1:1 + k]),
                              joints=np.array(solved[1 + k:]))
    return out, worst


class Replay(NamedTuple):
    qpos: np.ndarray  # (K, S, n + 1) joints and the pen's slide after each substep
    tips: np.ndarray  # (K, S, 3) the pen tip


def replay(trajectory: Trajectory, env: StrokerEnv, scene=None) -> Replay:
    """The servo targets played again in native MuJoCo from ``trajectory.start`` at rest."""
    from ddhrl.stroker.native import NativeStrokes

    physics = NativeStrokes(env, scene, threads=1)
    qpos = np.concatenate([trajectory.start, [0.0]])[None]
    qvel = np.zeros_like(qpos)
    ctrl = trajectory.start[None]
    traces = []
    for target in trajectory.servo_targets:
        trace, qvel, ctrl = physics.simulate(qpos, qvel, ctrl, target[None])
        qpos = trace[:, -1]
        traces.append(trace[0])
    qpos_all = (np.stack(traces) if traces
                else np.zeros((0, env.config.n_substeps, qpos.shape[1])))
    tips = (np.asarray(jax.vmap(jax.vmap(env.robot.scene_tip))(
        jnp.asarray(qpos_all, jnp.float32))) if traces else qpos_all[..., :3])
    return Replay(qpos=qpos_all, tips=tips)


class Violation(NamedTuple):
    stroke: int
    what: str  # e.g. "joint speed"
    joint: str | None  # a joint name, or None for the tool or a link
    value: float
    limit: float

    def __str__(self) -> str:
        where = f" of {self.joint}" if self.joint else ""
        beyond = "exceeds" if self.value > self.limit else "is below"
        return (f"stroke {self.stroke}: {self.what}{where} {self.value:.4g} {beyond} the limit "
                f"{self.limit:.4g}")


def joint_motion(trajectory: Trajectory, replayed: Replay
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(q, velocity, acceleration, jerk)`` of the replay, per substep: ``q`` (1 + K*S, n + 1)
    from the start pose at rest, the arm's joints' finite-difference velocity, acceleration and
    jerk (K*S, n)."""
    dt, n = trajectory.substep_s, len(trajectory.start)
    start = np.concatenate([trajectory.start, [0.0]])[None]
    q = np.concatenate([start, replayed.qpos.reshape(-1, n + 1)])
    velocity = np.diff(q[:, :n], axis=0) / dt
    acceleration = np.diff(np.concatenate([np.zeros((1, n)), velocity]), axis=0) / dt
    jerk = np.diff(np.concatenate([np.zeros((1, n)), acceleration]), axis=0) / dt
    return q, velocity, acceleration, jerk


def violations(trajectory: Trajectory, replayed: Replay, limits: Limits | None = None,
               contact_tolerance: float = 5e-4, sheet_centre=None) -> list[Violation]:
    """The first breach of each limit (``limits``, default the arm's: ``LIMITS``), in stroke
    order; ink must land on the sheet centred at ``sheet_centre`` (base-frame xy, m; default
    the arm's drawing area)."""
    arm = trajectory.robot
    limits = limits or LIMITS[arm.arm.name]
    sheet_centre = arm.drawing_centre if sheet_centre is None else sheet_centre
    dt, n = trajectory.substep_s, arm.joint_count
    q, velocity, acceleration, jerk = joint_motion(trajectory, replayed)
    start_tip = np.asarray(arm.scene_tip(jnp.asarray(q[0], jnp.float32)))
    tips = np.concatenate([start_tip[None], replayed.tips.reshape(-1, 3)])
    tcp_speed = np.linalg.norm(np.diff(tips, axis=0), axis=-1) / dt
    frames = jax.vmap(arm.link_frames)(jnp.asarray(q[1:, :n], jnp.float32))
    heights = np.asarray(jax.vmap(arm.safety_points)(frames))[..., 2] - arms.SURFACE_Z
    slide = q[1:, n]
    on_sheet = tips[1:, 2] - arms.SURFACE_Z < contact_tolerance
    outside = np.abs(tips[1:, :2] - np.asarray(sheet_centre)).max(-1) - DRAWING_HALF_SIZE
    substeps = replayed.qpos.shape[1] if replayed.qpos.size else 1
    found: list[Violation] = []

    def check(name, values, limit, joint=None, sign=1.0):
        """``sign`` -1: ``values`` and ``limit`` are a lower bound's, negated."""
        over = np.flatnonzero(values > limit)
        if over.size:
            found.append(Violation(int(over[0] // substeps), name, joint,
                                   sign * float(values[over[0]]), sign * float(limit)))

    for j, joint in enumerate(arm.arm.joint_names):
        check("joint position", q[1:, j], limits.joint_upper[j], joint)
        check("joint position", -q[1:, j], -limits.joint_lower[j], joint, sign=-1.0)
        check("joint speed", np.abs(velocity[:, j]), limits.joint_speed[j], joint)
        check("joint acceleration", np.abs(acceleration[:, j]), limits.joint_acceleration[j],
              joint)
        if limits.joint_jerk is not None:
            check("joint jerk", np.abs(jerk[:, j]), limits.joint_jerk[j], joint)
    check("TCP speed", tcp_speed, limits.tcp_speed)
    check("pen spring travel", slide, arms.PEN_TRAVEL)
    lowest = np.min(heights - arm.safety_radii, axis=-1)
    check("table clearance shortfall (m)", -lowest, 0.0)
    check("ink outside the sheet (m)", np.where(on_sheet, outside, -1.0), limits.sheet_margin_m)
    return sorted(found, key=lambda v: v.stroke)


# ---- writers -------------------------------------------------------------------------------

def to_json(trajectory: Trajectory) -> str:
    k, arm = len(trajectory.servo_targets), trajectory.robot
    strokes = [{
        "t_s": round((i + 1) * trajectory.stroke_s, 6),
        "servo_target_rad": trajectory.servo_targets[i].round(6).tolist(),
        "joints_reached_rad": trajectory.joints[i].round(6).tolist(),
        "pen_down": bool(trajectory.pen_down[i] > 0.5),
        "planned_mm": trajectory.planned_mm[i].round(3).tolist(),
        "simulated_tip_mm": trajectory.tip_mm[i].round(3).tolist(),
    } for i in range(k)]
    return json.dumps({
        "robot": arm.arm.name,
        "joint_names": list(arm.arm.joint_names),
        "stroke_s": trajectory.stroke_s,
        "start_rad": trajectory.start.round(6).tolist(),
        "sheet_mm": [SHEET_MM] * 2,
        "sheet_centre_base_m": [*arm.drawing_centre.tolist(), arms.SURFACE_Z],
        "strokes": strokes,
    }, indent=1) + "\n"


def to_csv(trajectory: Trajectory) -> str:
    out = io.StringIO()
    writer = csv.writer(out)
    names = trajectory.robot.arm.joint_names
    writer.writerow(["stroke", "t_s", *(f"{j}_target_rad" for j in names),
                     *(f"{j}_reached_rad" for j in names), "pen_down",
                     "planned_x_mm", "planned_y_mm", "tip_x_mm", "tip_y_mm"])
    for i in range(len(trajectory.servo_targets)):
        writer.writerow([i, f"{(i + 1) * trajectory.stroke_s:.6g}",
                         *(f"{x:.6f}" for x in trajectory.servo_targets[i]),
                         *(f"{x:.6f}" for x in trajectory.joints[i]),
                         int(trajectory.pen_down[i] > 0.5),
                         *(f"{x:.3f}" for x in trajectory.planned_mm[i]),
                         *(f"{x:.3f}" for x in trajectory.tip_mm[i])])
    return out.getvalue()


APPROACH = dict(a=0.5, v=0.25)
"""movej to and from the approach pose: joint acceleration (rad/s^2) and speed (rad/s)."""
APPROACH_LIFT = 0.05
"""m: the approach and retreat pose is the start pose with the flange this much higher."""


def lifted(arm: robot.Robot, q, height: float = APPROACH_LIFT) -> np.ndarray:
    """Joint angles with the flange ``height`` above its pose at ``q``, the pen as it was."""
    q = jnp.asarray(q, jnp.float32)
    return np.asarray(_solve(arm, q, arm.flange_pose(q).at[2, 3].add(height)), np.float64)
SERVO = dict(lookahead_time=0.1, gain=300)
"""servoj's smoothing (s) and proportional gain, URScript's defaults."""


def _joints(q) -> str:
    return "[" + ", ".join(f"{x:.6f}" for x in q) + "]"


def to_urscript(trajectory: Trajectory, name: str = "ddhrl_sketch",
                sheet_centre=None) -> str:
    """A URScript program: movej to the approach pose (``APPROACH_LIFT`` above the start
    pose), down to the start pose (the pen lifted above the sheet), one ``servoj`` per stroke
    to its servo target over ``stroke_s`` (the Stroker's control rate), ``stopj``, and back up
    to the approach pose. ``sheet_centre``: base-frame xyz (m), default the arm's drawing
    area's; ``ValueError`` for an arm that runs no URScript (``check_program``)."""
    arm = trajectory.robot
    check_program(arm.arm, "urscript")
    if sheet_centre is None:
        sheet_centre = (*arm.drawing_centre, arms.SURFACE_Z)
    k = len(trajectory.servo_targets)
    header = [
        f"# {name}: {k} strokes exported by ddhrl (python -m ddhrl.cli.export).",
        "# Assumptions, all the scene's (xml/ur5e_pen.xml); check them against your cell:",
        "# - robot: UR5e, joint angles in rad in the order base, shoulder, elbow, wrist 1-3;",
        "# - tool: Robotiq 2F-85 closed on a spring-mounted pen, tip "
        f"{arm.arm.tip_offset * 1000:.0f} mm along the flange z axis,",
        f"#   spring travel {arms.PEN_TRAVEL * 1000:.0f} mm (the pen presses into the sheet "
        "by design);",
        f"# - sheet: 210 x 210 mm, edges along the base axes, centre at x={sheet_centre[0]:.3f} "
        f"y={sheet_centre[1]:.3f} z={sheet_centre[2]:.3f} m",
        "#   in the base frame (the DH base frame, base on the table top); the joints below "
        "hold only there;",
        f"# - timing: one servoj per stroke, t={trajectory.stroke_s:g} s, lookahead "
        f"{SERVO['lookahead_time']} s, gain {SERVO['gain']};",
        f"# - approach and retreat: movej a={APPROACH['a']} rad/s^2 v={APPROACH['v']} rad/s "
        f"to the pose {APPROACH_LIFT * 1000:.0f} mm above the start pose,",
        "#   then to the start pose (pen lifted above the sheet), and back up at the end.",
        "# Simulated before writing: joint limits, 180 deg/s, TCP 1 m/s, table clearance, "
        "ink on the sheet.",
    ]
    body = [f"def {name}():",
            f"  approach = {_joints(lifted(arm, trajectory.start))}",
            f"  start = {_joints(trajectory.start)}",
            f"  movej(approach, a={APPROACH['a']}, v={APPROACH['v']})",
            f"  movej(start, a={APPROACH['a']}, v={APPROACH['v']})"]
    for i, target in enumerate(trajectory.servo_targets):
        pen = "down" if trajectory.pen_down[i] > 0.5 else "up"
        body.append(f"  servoj({_joints(target)}, t={trajectory.stroke_s:g}, "
                    f"lookahead_time={SERVO['lookahead_time']}, gain={SERVO['gain']})"
                    f"  # stroke {i}, pen {pen}")
    body += ["  stopj(2.0)", f"  movej(approach, a={APPROACH['a']}, v={APPROACH['v']})", "end",
             f"{name}()"]
    return "\n".join(header + body) + "\n"


def strokes_mm(trajectory: Trajectory, source: str) -> list[np.ndarray]:
    """Polylines (each ``(P, 2)`` sheet mm) of ink: ``commander`` (one per run of pen-down
    strokes, what is drawn between two pen lifts: each stroke from where its pen was, the
    synced tip, to its planned end) or ``robot`` (the simulated tip's trace where it touched
    the sheet)."""
    if source == "commander":
        return plot.pen_down_lines(trajectory.pen_mm, trajectory.planned_mm, trajectory.pen_down)
    if source != "robot":
        raise ValueError(f"source must be 'commander' or 'robot', got {source!r}")
    points = sheet_mm(trajectory.trace_m.reshape(-1, 3)[:, :2], trajectory.robot)
    touching = trajectory.contact.reshape(-1) > 0.5
    lines: list[list[np.ndarray]] = []
    current: list[np.ndarray] = []
    for point, touch in zip(points, touching, strict=True):
        if touch:
            current.append(point)
        elif current:
            lines.append(current)
            current = []
    if current:
        lines.append(current)
    return [np.asarray(line) for line in lines if len(line) >= 2]


# ---- the pen-down runs in the plot's order --------------------------------------------------

def pen_down_runs(pen_down) -> list[tuple[int, int]]:
    """``(first, stop)`` stroke indices of each run of pen-down strokes: what the pen draws
    between two lifts."""
    down = np.concatenate([[0], (np.asarray(pen_down) > 0.5).astype(int), [0]])
    edges = np.flatnonzero(np.diff(down))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _tips_mm(arm: robot.Robot, qs) -> np.ndarray:
    """(K, 2) sheet mm of ``arm``'s tip, pen not pressed, at each of the joints ``qs`` (K, n)."""
    qpos = jnp.concatenate([jnp.asarray(qs, jnp.float32), jnp.zeros((len(qs), 1))], axis=1)
    return sheet_mm(np.asarray(jax.vmap(arm.scene_tip)(qpos))[:, :2], arm)


def _travel(q0, q1, step: float) -> list[np.ndarray]:
    """Servo targets from ``q0`` to ``q1`` in equal joint steps of at most ``step`` rad (none
    where they are the same)."""
    n = int(np.ceil(np.abs(q1 - q0).max() / step - 1e-9))  # 1e-9: a step's rounding
    return [q0 + (q1 - q0) * (i / n) for i in range(1, n + 1)]


def pen_up_travel_mm(trajectory: Trajectory) -> float:
    """How far the simulated tip moves (sheet plane, mm) while off the sheet."""
    tips = trajectory.trace_m.reshape(-1, 3)[:, :2]
    off = trajectory.contact.reshape(-1)[1:] < 0.5
    return float(1000.0 * np.linalg.norm(np.diff(tips, axis=0), axis=-1)[off].sum())


def visit_in_order(trajectory: Trajectory, env: StrokerEnv, scene=None,
                   order: list[int] | None = None, surface_z: float = arms.SURFACE_Z
                   ) -> Trajectory:
    """The program with its pen-down runs (``pen_down_runs``) in ``order``: by default
    ``plot.order`` of their polylines from the start pose's tip, vpype's ``linesort``, as the
    plot's, but without merging or reversing a run (its joints draw it one way).

    What is reordered: whole runs, each the Stroker's own servo targets, unchanged; the sketch
    is closed loop (each stroke was planned on the canvas the previous ones left), so strokes
    are never split or re-planned. What is new: every pen-up stroke of the Commander's is
    replaced. Before a run the arm travels (joint interpolation, steps no larger than the
    sketch's largest servo step, at the height of the lifted pen) to the servo target the run
    started from, so it lands as it did; after a run one stroke lifts the flange straight up
    to the start pose's height (no ink dragged). The Commander's pen-up strokes after its
    last ink are dropped. Replayed in native MuJoCo (``env``, ``scene``): the joints reached,
    the trace, its contact (below ``surface_z`` plus the Stroker's tolerance) and the tip are
    the replay's. A sketch without ink is returned as it is."""
    runs = pen_down_runs(trajectory.pen_down)
    if not runs:
        return trajectory
    arm = trajectory.robot
    if order is None:
        start_mm = _tips_mm(arm, trajectory.start[None])[0]
        order = plot.order(strokes_mm(trajectory, "commander"), start_mm)
    if sorted(order) != list(range(len(runs))):
        raise ValueError(f"order {order} is not a permutation of the {len(runs)} runs")
    steps = np.diff(np.concatenate([trajectory.start[None], trajectory.servo_targets]), axis=0)
    step = max(float(np.abs(steps).max()), 1e-3)  # a floor: a sketch whose arm never moved
    height = float(arm.flange_pose(jnp.asarray(trajectory.start, jnp.float32))[2, 3])
    targets, kept = [], []  # new servo targets; each one's source stroke, or -1 where new
    ctrl = np.asarray(trajectory.start, np.float64)
    for run in order:
        first, stop = runs[run]
        before = trajectory.servo_targets[first - 1] if first else trajectory.start
        for q in _travel(ctrl, np.asarray(before, np.float64), step):
            targets.append(q)
            kept.append(-1)
        targets += list(trajectory.servo_targets[first:stop])
        kept += list(range(first, stop))
        end = trajectory.servo_targets[stop - 1]
        flange_z = float(arm.flange_pose(jnp.asarray(end, jnp.float32))[2, 3])
        ctrl = lifted(arm, end, height - flange_z)
        targets.append(ctrl)
        kept.append(-1)
    targets = np.asarray(targets, np.float64)
    kept = np.asarray(kept)
    new = kept < 0
    aimed = _tips_mm(arm, targets)
    planned = np.where(new[:, None], aimed, trajectory.planned_mm[kept])
    previous = np.concatenate([_tips_mm(arm, trajectory.start[None]), aimed[:-1]])
    out = trajectory._replace(
        servo_targets=targets,
        pen_down=np.where(new, 0.0, trajectory.pen_down[kept]).astype(trajectory.pen_down.dtype),
        planned_mm=planned.astype(trajectory.planned_mm.dtype),
        pen_mm=np.where(new[:, None], previous, trajectory.pen_mm[kept]).astype(
            trajectory.pen_mm.dtype))
    replayed = replay(out, env, scene)
    contact = replayed.tips[..., 2] - surface_z < env.config.contact_tolerance
    return out._replace(joints=replayed.qpos[:, -1, :len(trajectory.start)],
                        trace_m=replayed.tips, contact=contact.astype(np.float32),
                        tip_mm=sheet_mm(replayed.tips[:, -1, :2], arm))


def order_summary(before: Trajectory, after: Trajectory) -> str:
    """One line: the program's strokes, time and pen-up travel before and after
    ``visit_in_order``."""
    k0, k1 = len(before.servo_targets), len(after.servo_targets)
    return (f"{k0} -> {k1} strokes ({k0 * before.stroke_s:.1f} -> {k1 * after.stroke_s:.1f} s), "
            f"pen-up travel {pen_up_travel_mm(before):.1f} -> {pen_up_travel_mm(after):.1f} mm")
