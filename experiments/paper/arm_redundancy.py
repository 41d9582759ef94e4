"""What a Stroker does with the joints its task leaves free: drift, travel and limit margins.

    python -m experiments.paper.arm_redundancy --group NAME=RUN[,RUN...] [--group ...]
        [--commander pretrained] [--targets SPEC] [--limit 64]
        [--out experiments/results/arm_redundancy.json]

Each RUN names a Stroker as ``experiments.paper.strokers.load_stroker`` reads it; a group holds
the seeds of one recipe (and one arm). Each Stroker is deployed with the ``--commander``'s
Commander on ``--limit`` targets in native MuJoCo with sync (``ddhrl.deploy.deployer``,
protective stops on), and the deployment's own per-stroke joint states
(``rollout.Sketches.joints``: the start pose, then the arm after each stroke) are summarised
per joint (``joint_summary``): the drift over a sketch (the state after its last executed
stroke minus the start pose; mean |drift| and its p95 over sketches, and the mean signed
drift), the range the joint travels in a sketch, and its smallest margin to the arm's joint
limits (``ddhrl.stroker.arms.Arm.joint_lower/upper``). The pen's Euler error (Eq. 2's
orientation term, in degrees) is averaged over the executed strokes of the first and the last
``WINDOW`` strokes of the sketches (``window_mean``).

What the task leaves free. Eq. 2 rewards the tip (3 numbers) and the pen's Euler angles
``(gamma, psi)`` (2: the pen's axis; its spin about that axis is dropped, a pen is round,
``ddhrl.stroker.robot.pen_angles``). So 6 - 5 = 1 joint-space direction is free on the UR5e
(the pen's spin: the pen lies along the flange's z, wrist_3's axis) and 7 - 5 = 2 on the Panda:
the pen's spin (joint 7's axis) and the elbow's self-motion. The elbow: the elbow body's origin
(``ELBOW``) by the arm's MuJoCo forward kinematics (``mj_kinematics`` of the model), its
displacement over a sketch (``elbow_drift_m``: includes the elbow's motion that the pen's
travel across the page forces), and its null-space part (``elbow_null_m``): the distance from
the elbow after the last stroke to the elbow of the pose that holds the flange exactly where
it ended (position and full orientation) and is nearest the start pose in joint space
(``self_motion_reference``: Gauss-Newton, the null space pulled towards the start). The UR5e
has no such null space, so its ``elbow_null_m`` is ~0 by construction: the check of the
method.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import mujoco
import numpy as np

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import robot as robots
from experiments.common import machine_info, seed_spread, write_json
from experiments.paper.strokers import load_stroker

QUICKDRAW_TEST = "data:quickdraw/quickdraw_345cat_stroke3.npz:test"
WINDOW = 10
"""Strokes in the first and the last window of the pen's Euler error."""
ELBOW = {"ur5e": "forearm_link", "panda": "link4"}
"""The body whose origin is the elbow (the UR5e's elbow joint; the Panda's joint 4)."""
REDUNDANT = {"panda": 2}
"""The joint (index) reported as the redundant one: the Panda's joint 3 (upper-arm roll)."""
SUMMARY_COLUMNS = ("elbow_drift_m_mean", "elbow_drift_m_p95", "elbow_null_m_mean",
                   "elbow_null_m_p95", "euler_first", "euler_last", "stopped",
                   "stopped_by_joint_limit", "rel_l2_real")


# -- pure summaries (tests/test_arm_redundancy.py) ---------------------------------------------

def valid_states(executed: np.ndarray) -> np.ndarray:
    """(N, T + 1) mask of the joint states a sketch reached: its start and after each executed
    stroke (after a protective stop the state only repeats)."""
    executed = np.asarray(executed) > 0.5
    return np.concatenate([np.ones((len(executed), 1), bool), executed], axis=1)


def last_state(joints: np.ndarray, executed: np.ndarray) -> np.ndarray:
    """(N, n) each sketch's joint state after its last executed stroke (its start if none)."""
    valid = valid_states(executed)
    last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)
    return np.asarray(joints)[np.arange(len(joints)), last]


def joint_summary(joints: np.ndarray, executed: np.ndarray, lower, upper) -> dict:
    """Per joint (lists of n) over ``N`` sketches' joint states ``joints`` (N, T + 1, n), of
    which ``executed`` (N, T) says which strokes ran, with limits ``lower``/``upper`` (n,):

    - ``drift_abs_mean``, ``drift_abs_p95``, ``drift_mean``: |drift| and drift (rad), drift =
      state after the last executed stroke minus the start;
    - ``range_mean``, ``range_max``: max - min of the joint over each sketch's states (rad);
    - ``margin_min``: the smallest margin to either limit over every sketch and state (rad;
      negative: past a limit); ``margin_mean``: the mean over sketches of each one's smallest;
      ``margin_start``: the smallest at the start poses; ``margin_side``: which limit the
      smallest margin is to (-1 lower, +1 upper).
    """
    joints = np.asarray(joints, np.float64)
    lower, upper = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    valid = valid_states(executed)[..., None]
    drift = last_state(joints, executed) - joints[:, 0]
    high = np.where(valid, joints, -np.inf).max(axis=1)
    low = np.where(valid, joints, np.inf).min(axis=1)
    to_lower = np.where(valid, joints - lower, np.inf).min(axis=1)  # (N, n)
    to_upper = np.where(valid, upper - joints, np.inf).min(axis=1)
    margin = np.minimum(to_lower, to_upper)
    start = np.minimum(joints[:, 0] - lower, upper - joints[:, 0])
    side = np.where(to_lower.min(axis=0) <= to_upper.min(axis=0), -1, 1)
    return {
        "drift_abs_mean": np.abs(drift).mean(axis=0).tolist(),
        "drift_abs_p95": np.percentile(np.abs(drift), 95, axis=0).tolist(),
        "drift_mean": drift.mean(axis=0).tolist(),
        "range_mean": (high - low).mean(axis=0).tolist(),
        "range_max": (high - low).max(axis=0).tolist(),
        "margin_min": margin.min(axis=0).tolist(),
        "margin_mean": margin.mean(axis=0).tolist(),
        "margin_start": start.min(axis=0).tolist(),
        "margin_side": side.tolist(),
    }


def window_mean(values: np.ndarray, mask: np.ndarray, window: int = WINDOW) -> tuple[float, float]:
    """Mean of per-stroke ``values`` (N, T) where ``mask`` over the first and the last
    ``window`` strokes (NaN where none counts)."""
    values, mask = np.asarray(values, np.float64), np.asarray(mask) > 0.5

    def mean(part):
        return float(values[:, part][mask[:, part]].mean()) if mask[:, part].any() else np.nan

    return mean(slice(0, window)), mean(slice(values.shape[1] - window, None))


# -- kinematics (MuJoCo of the arm's model) ----------------------------------------------------

def body_positions(model: mujoco.MjModel, joints: np.ndarray, body: str) -> np.ndarray:
    """World position (..., 3) of ``body``'s origin at arm joint angles ``joints`` (..., n)."""
    joints = np.asarray(joints, np.float64)
    data, n, index = mujoco.MjData(model), joints.shape[-1], model.body(body).id
    flat = joints.reshape(-1, n)
    out = np.empty((len(flat), 3))
    for i, q in enumerate(flat):
        data.qpos[:n] = q
        mujoco.mj_kinematics(model, data)
        out[i] = data.xpos[index]
    return out.reshape(*joints.shape[:-1], 3)


def self_motion_reference(robot: robots.Robot, q_end: np.ndarray, q_start: np.ndarray,
                          iterations: int = 200, gain: float = 0.5) -> np.ndarray:
    """The joint angles nearest ``q_start`` that put the flange exactly where ``q_end`` puts it
    (position and orientation): Gauss-Newton from ``q_end`` on the flange's pose error, its
    null-space share pulled towards ``q_start``. For a 6-joint arm it is ``q_end``; for a
    redundant one ``q_end`` moved along its self-motion only."""
    model, n = robot.model, robot.joint_count
    site = model.site(robot.arm.flange_site).id
    data = mujoco.MjData(model)

    def flange(q):
        data.qpos[:n] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()

    p_goal, r_goal = flange(q_end)
    jac_pos, jac_rot = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    q = np.asarray(q_end, np.float64).copy()
    for _ in range(iterations):
        p, r = flange(q)
        # Small rotation taking r to r_goal: half the sum of the axes' cross products.
        residual = np.concatenate([p - p_goal,
                                   -0.5 * np.sum(np.cross(r.T, r_goal.T), axis=0)])
        mujoco.mj_jacSite(model, data, jac_pos, jac_rot, site)
        jac = np.concatenate([jac_pos[:, :n], jac_rot[:, :n]])
        pinv = np.linalg.pinv(jac, rcond=1e-9)
        null = (np.eye(n) - pinv @ jac) @ (q_start - q)
        step = -pinv @ residual + gain * null
        q = q + step * min(1.0, 0.1 / max(np.max(np.abs(step)), 1e-12))
        if np.max(np.abs(residual)) < 1e-10 and np.max(np.abs(null)) < 1e-8:
            break
    return q


def elbow_summary(robot: robots.Robot, joints: np.ndarray, executed: np.ndarray) -> dict:
    """The elbow's displacement over each sketch and its null-space part (m), mean and p95."""
    body = ELBOW[robot.arm.name]
    start, end = np.asarray(joints)[:, 0], last_state(joints, executed)
    drift = np.linalg.norm(body_positions(robot.model, end, body)
                           - body_positions(robot.model, start, body), axis=-1)
    reference = np.stack([self_motion_reference(robot, e, s) for e, s in zip(end, start,
                                                                             strict=True)])
    null = np.linalg.norm(body_positions(robot.model, end, body)
                          - body_positions(robot.model, reference, body), axis=-1)
    return {
        "elbow_body": body,
        "elbow_drift_m_mean": float(drift.mean()),
        "elbow_drift_m_p95": float(np.percentile(drift, 95)),
        "elbow_null_m_mean": float(null.mean()),
        "elbow_null_m_p95": float(np.percentile(null, 95)),
        "null_joint_offset": np.abs(end - reference).mean(axis=0).tolist(),
    }


# -- the experiment ----------------------------------------------------------------------------

def evaluate_stroker(run: str, commander, targets: np.ndarray) -> dict:
    stroker = load_stroker(run)
    robot = robots.of(stroker.config.env)
    deployer = deploy.Deployer(policy.Pair(commander, stroker),
                               rollout.RolloutConfig(sim="mujoco"))
    result = deployer.evaluate(targets)
    sketches = result.sketches
    joints, executed = np.asarray(sketches.joints), np.asarray(sketches.executed)
    safe = executed * (np.asarray(sketches.errors["unsafe"]) < 0.5)
    first, last = window_mean(sketches.errors["euler_error_deg"], safe)
    return {
        "run": run,
        "robot": robot.arm.name,
        "joint_names": list(robot.arm.joint_names),
        "joint_lower": list(robot.arm.joint_lower),
        "joint_upper": list(robot.arm.joint_upper),
        "joints": joint_summary(joints, executed, robot.arm.joint_lower, robot.arm.joint_upper),
        **elbow_summary(robot, joints, executed),
        "euler_first": first,
        "euler_last": last,
        "strokes": int(executed.shape[1]),
        **{k: float(result.metrics[k]) for k in ("rel_l2_real", "stopped", "strokes_executed",
                                                  "stopped_by_joint_limit")},
    }


def group_joint_means(rows: list[dict]) -> dict:
    """Per joint summary key, the mean over the group's runs (lists of n)."""
    keys = rows[0]["joints"]
    return {k: np.mean([r["joints"][k] for r in rows], axis=0).tolist()
            for k in keys if k != "margin_side"} | {
        "margin_min_worst": np.min([r["joints"]["margin_min"] for r in rows], axis=0).tolist()}


def markdown(groups: dict, meta: dict, out_name: str) -> str:
    deg = 180.0 / np.pi
    lines = [
        f"Generated by `experiments/paper/arm_redundancy.py` from `{out_name}` (native MuJoCo, "
        f"sync, Commander `{meta['commander']}`, {meta['limit']} targets of `{meta['targets']}`, "
        f"{meta['strokes']} strokes a sketch; commit {meta['commit']}). Angles in degrees; mean "
        "over seeds.",
        "",
        "## Per joint",
        "",
        "Drift: the joint after a sketch's last executed stroke minus its start pose (mean |drift| "
        "and p95 over sketches, and the mean signed drift); range: max - min over a sketch; "
        "margin: the smallest distance to either joint limit (`ddhrl/stroker/arms.py`) over every "
        "sketch and stroke (worst seed), and the mean over sketches of each one's smallest, "
        "next to the start pose's. Self-motion part: the mean |joint after the sketch minus the "
        "same joint in the pose nearest the start that holds the flange where it ended| (the "
        "joints the arm's null space moves; 0 on the UR5e). * marks the Panda's joint 3.",
        "",
        "Which redundancy parameter: Eq. 2 fixes the tip (3) and the pen's axis (2; the spin "
        "about the pen is dropped), so the UR5e keeps 1 free direction (the pen's spin, "
        "wrist_3) and the Panda 2: the pen's spin (joint 7) and the elbow's self-motion. The "
        "Panda is not a spherical-shoulder-spherical-wrist arm (its 0.0825 m elbow and 0.088 m "
        "wrist offsets), so the arm angle (the elbow's swivel about the shoulder-wrist line) "
        "is only approximately its self-motion, and Franka's analytic IK (He and Liu 2021) "
        "takes joint 7 as the free parameter, which here is the pen's spin as well. Reported "
        "instead: joint 3 (the upper arm's roll, the single joint nearest the elbow's swivel), "
        "and the self-motion itself, measured without any parameter: the elbow's offset from "
        "the pose nearest the start that holds the flange where it ended, in metres, and the "
        "joints that offset moves (the column below).",
        "",
        "| group | joint | limits | mean abs drift | p95 abs drift | mean drift | mean range | "
        "max range | margin min (worst seed) | margin mean | margin at start | self-motion part |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, group in groups.items():
        row0, means = group["rows"][0], group["joint_means"]
        redundant = REDUNDANT.get(row0["robot"])
        null = np.mean([r["null_joint_offset"] for r in group["rows"]], axis=0)
        for j, joint in enumerate(row0["joint_names"]):
            star = "*" if j == redundant else ""
            cells = [f"{means[k][j] * deg:.2f}" for k in
                     ("drift_abs_mean", "drift_abs_p95", "drift_mean", "range_mean",
                      "range_max", "margin_min_worst", "margin_mean", "margin_start")]
            limits = f"[{row0['joint_lower'][j] * deg:.0f}, {row0['joint_upper'][j] * deg:.0f}]"
            cells.append(f"{null[j] * deg:.2f}")
            lines.append(f"| {name} | {joint}{star} | {limits} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "## Elbow, pen angle, deployment",
        "",
        "Elbow drift: how far the elbow (body origin named) moves over a sketch; its null-space "
        "part: the distance from the elbow after the sketch to the elbow of the pose nearest the "
        "start pose that holds the flange where it ended (0 for a 6-joint arm: the method's "
        "check). Euler: the pen's Euler error over the executed safe strokes of the first and "
        f"the last {WINDOW} strokes. Mean over seeds (min-max).",
        "",
        "| group | seeds | elbow | " + " | ".join(SUMMARY_COLUMNS) + " |",
        "|---|---:|---|" + "---:|" * len(SUMMARY_COLUMNS),
    ]
    for name, group in groups.items():
        cells = [f"{s['mean']:.3g} ({s['min']:.3g}-{s['max']:.3g})"
                 for s in (group["summary"][k] for k in SUMMARY_COLUMNS)]
        lines.append(f"| {name} | {len(group['rows'])} | {group['rows'][0]['elbow_body']} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.arm_redundancy")
    ap.add_argument("--group", action="append", default=[], metavar="NAME=RUN[,RUN...]")
    ap.add_argument("--commander", default="pretrained", help="pair whose commander/ deploys")
    ap.add_argument("--targets", default=QUICKDRAW_TEST)
    ap.add_argument("--limit", type=int, default=64)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/arm_redundancy.json"))
    ap.add_argument("--table-only", action="store_true",
                    help="only rewrite the .md from the JSON at --out")
    args = ap.parse_args(sys.argv[1:] if argv is None else argv)
    if args.table_only:
        saved = json.loads(args.out.read_text())
        table = markdown(saved["groups"], saved["meta"], args.out.name)
        args.out.with_suffix(".md").write_text(table)
        print(table)
        return 0
    if not args.group:
        ap.error("give at least one --group")
    commander = policy.load_commander(policy.resolve_checkpoint(args.commander) / policy.COMMANDER)
    targets = data.load(args.targets, size=commander.config.env.size, limit=args.limit).images
    groups = {}
    for spec in args.group:
        name, _, runs = spec.partition("=")
        rows = []
        for run in runs.split(","):
            rows.append(evaluate_stroker(run, commander, targets))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "joints"}), flush=True)
        groups[name] = {"rows": rows, "summary": seed_spread(rows, SUMMARY_COLUMNS),
                        "joint_means": group_joint_means(rows)}
    meta = {**machine_info(), "sim": "mujoco", "sync": True, "targets": args.targets,
            "limit": args.limit, "commander": args.commander,
            "strokes": next(g["rows"][0]["strokes"] for g in groups.values()),
            "command": " ".join(["python -m experiments.paper.arm_redundancy",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "groups": groups})
    table = markdown(groups, meta, args.out.name)
    args.out.with_suffix(".md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
