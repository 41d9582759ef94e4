"""A stopped sketch's strokes replayed physics step by physics step: the pen's slide, the tip's
height, contact force and slip, the pen's lean and the joint torques, at chosen frictions and
Newton iterations (why a drawing condition stops a sketch on pen travel).

    python -m experiments.paper.pen_travel_trace [--ckpt pretrained] [--robot panda]
        [--friction 0.15] [--deploy-iterations 2] [--compare 0.15:2,1.0:2,0.15:4,0.15:100]
        [--limit 16] [--index K] [--out runs/pen_travel_trace.json]

The pair is deployed (native MuJoCo, sync) on ``--limit`` Quick, Draw! test targets in the
training scene with the contact's friction set to ``--friction`` and the Newton iterations to
``--deploy-iterations`` (0: the scene's); the first sketch a protective
stop ended (or target ``--index``) has its servo targets replayed in native MuJoCo, ramped as
the rollout ramps them, under each ``FRICTION:ITERATIONS`` of ``--compare``. Prints, per
setting, each stroke's deepest slide and the tip's deepest point below the sheet, and writes
every physics step of every setting to ``--out``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
from pathlib import Path

import jax
import mujoco
import numpy as np

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout, trajectory
from ddhrl.stroker import arms, conditions
from experiments.common import machine_info, write_json

QUICKDRAW_TEST = "data:quickdraw/quickdraw_345cat_stroke3.npz:test"


def settings(text: str) -> list[tuple[float, int]]:
    try:
        pairs = [item.split(":") for item in text.split(",") if item]
        out = [(float(mu), int(iterations)) for mu, iterations in pairs]
    except ValueError as error:
        raise ValueError(f"--compare: FRICTION:ITERATIONS,... ({error})") from error
    if not out or any(mu <= 0 or iterations < 1 for mu, iterations in out):
        raise ValueError("--compare: frictions > 0 and iterations >= 1")
    return out


def trace(env, path: trajectory.Trajectory, friction: float, iterations: int) -> dict:
    """Every physics step of ``path``'s servo targets replayed under ``friction``."""
    model = copy.deepcopy(env.mj_model)
    condition = dataclasses.replace(conditions.CONDITIONS["sim"], contact_friction=friction)
    conditions.set_native_scene(model, conditions.scene_fields(model, condition))
    model.opt.iterations = iterations
    arm, data_ = env.robot.arm, mujoco.MjData(model)
    n, site, tip = arm.joint_count, model.site(arm.tip_site).id, model.geom("pen_tip").id
    fractions = np.asarray(env._fractions, np.float64)
    data_.qpos[:n] = data_.ctrl[:] = ctrl0 = path.start
    mujoco.mj_forward(model, data_)
    rows, force, velocity = [], np.zeros(6), np.zeros(6)
    for stroke, target in enumerate(np.asarray(path.servo_targets, np.float64)):
        for fraction in fractions:
            data_.ctrl[:] = ctrl0 + fraction * (target - ctrl0)
            mujoco.mj_step(model, data_)
            mujoco.mj_forward(model, data_)
            normal = tangential = 0.0
            for c in range(data_.ncon):
                if tip in (data_.contact[c].geom1, data_.contact[c].geom2):
                    mujoco.mj_contactForce(model, data_, c, force)
                    normal, tangential = normal + force[0], tangential + np.hypot(*force[1:3])
            mujoco.mj_objectVelocity(model, data_, mujoco.mjtObj.mjOBJ_SITE, site, velocity, 0)
            down = data_.site_xmat[site].reshape(3, 3)[:, 2]  # along the pen, towards the tip
            rows.append({"stroke": stroke, "slide_m": float(data_.qpos[n]),
                         "slide_speed_m_s": float(data_.qvel[n]),
                         "tip_height_m": float(data_.site_xpos[site][2] - arms.SURFACE_Z),
                         "normal_n": normal, "tangential_n": tangential,
                         "slip_m_s": float(np.hypot(*velocity[3:5])),
                         "lean_deg": float(np.degrees(np.arccos(np.clip(-down[2], -1, 1)))),
                         "torques_nm": data_.actuator_force.tolist()})
        ctrl0 = target
    strokes = np.array([r["stroke"] for r in rows])
    deepest = [max(r["slide_m"] for r, s in zip(rows, strokes, strict=True) if s == k)
               for k in range(len(path.servo_targets))]
    return {"friction": friction, "iterations": iterations, "deepest_slide_m": deepest,
            "lowest_tip_m": min(r["tip_height_m"] for r in rows), "steps": rows}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.pen_travel_trace",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--robot", default="panda")
    ap.add_argument("--friction", type=float, default=0.15)
    ap.add_argument("--deploy-iterations", type=int, default=2)
    ap.add_argument("--compare", default="0.15:2,1.0:2,0.15:4,0.15:100")
    ap.add_argument("--targets", default=QUICKDRAW_TEST)
    ap.add_argument("--limit", type=int, default=16)
    ap.add_argument("--index", type=int, help="the target to replay (default: the first stopped)")
    ap.add_argument("--out", type=Path, default=Path("runs/pen_travel_trace.json"))
    args = ap.parse_args(argv)
    try:
        compare = settings(args.compare)
        pair = policy.load_pair(args.ckpt, args.robot)
        targets = data.load(args.targets, size=pair.commander.config.env.size,
                            limit=args.limit).images
        if args.deploy_iterations < 0:
            raise ValueError("--deploy-iterations: a count >= 0 (0: the scene's)")
        physics = {"iterations": args.deploy_iterations} if args.deploy_iterations else {}
        deployer = deploy.Deployer(pair, rollout.RolloutConfig(sim="mujoco", physics=physics))
        result = deployer.evaluate(targets, condition=dataclasses.replace(
            conditions.CONDITIONS["sim"], contact_friction=args.friction))
        executed = np.asarray(result.sketches.executed)
        stopped = np.flatnonzero(executed.sum(1) < executed.shape[1])
        index = args.index if args.index is not None else (stopped[0] if stopped.size else None)
        if index is None or not 0 <= index < len(targets):
            raise ValueError(f"no stopped sketch among {len(targets)} targets to replay; "
                             f"name one with --index")
    except (ValueError, policy.CheckpointError) as error:
        print(f"pen_travel_trace: {error}", file=sys.stderr)
        return 2
    env = deployer.deployment.stroker_env
    path = trajectory.from_sketches(jax.device_get(result.sketches), int(index), env)
    print(f"target {index}: {len(path.servo_targets)} strokes; stopped: {stopped.tolist()}")
    runs = [trace(env, path, mu, iterations) for mu, iterations in compare]
    for run in runs:
        deepest = 1000 * np.asarray(run["deepest_slide_m"])
        print(f"friction {run['friction']:g}, {run['iterations']} iterations: deepest slide "
              f"{deepest.max():.1f} mm (stroke {deepest.argmax()}, "
              f"{np.sum(deepest > 1000 * arms.PEN_TRAVEL)} past the travel), lowest tip "
              f"{1000 * run['lowest_tip_m']:.2f} mm")
    meta = {**machine_info(), "ckpt": args.ckpt, "robot": args.robot, "index": int(index),
            "friction": args.friction, "deploy_iterations": args.deploy_iterations,
            "stopped": stopped.tolist(),
            "command": " ".join(["python -m experiments.paper.pen_travel_trace",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "pen_down": path.pen_down.tolist(), "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
