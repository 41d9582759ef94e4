"""An analytic Stroker to read the learned one against: damped Gauss-Newton inverse kinematics.

    python -m experiments.baselines.stroker_ik [--kinematic 256x50] [--physics 256x50]
        [--boxes 0.1,0.12] [--out F]

Each stroke solves, by forward kinematics from the joint angles, for the joint change that puts
what Eq. 2 scores (the pressed tip's xy, the free tip's height, the pen's Euler angles) on the
goal's: ``ddhrl.stroker.ik.ik_dq``, the same step the "ik_residual" Stroker adds its residual
to. It sees only the observation, so it aims from the tip that forward kinematics puts at the
joint angles (the env aims from the simulated one). It is evaluated exactly as the trained
Stroker is (``ddhrl.stroker.train.make_stroke_evaluator``: arms from random initial poses,
consecutive random goals, the same metrics), in forward kinematics and in physics (MJX on a GPU,
native MuJoCo on a CPU). What it reaches is what the arm, its servos and the action box allow,
so the learned Stroker's remaining error is the learner's. ``--boxes`` repeats the
forward-kinematics evaluation at other action boxes (how many goals each box leaves out of
reach).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ddhrl.stroker import ik, robot
from ddhrl.stroker.arms import ARMS
from ddhrl.stroker.config import StrokerConfig, default_sim
from ddhrl.stroker.env import StrokerEnv, goal_position
from ddhrl.stroker.train import make_stroke_evaluator, summarise_strokes
from experiments.common import machine_info, print_table, write_json


def ik_action(q: jax.Array, goal: jax.Array, config: StrokerConfig,
              iterations: int = ik.ITERATIONS) -> jax.Array:
    """The action (n,) in [-1, 1] for the Commander's ``goal`` from joint angles ``q``."""
    # The stroke starts where the pressed tip is: its xy, and (as the env) its height.
    target = goal_position(robot.of(config).kinematic_tip(q)[0], goal, config)
    return ik.ik_dq(q, target, config, iterations) / config.max_joint_delta


def ik_policy(config: StrokerConfig, iterations: int = ik.ITERATIONS):
    """``policy(params, obs) -> actions`` for ``make_stroke_evaluator`` (``params`` unused)."""

    def policy(_, obs):
        n, goal = config.joint_count, config.goal_slice
        return jax.vmap(lambda o: ik_action(o[:n], o[goal], config, iterations))(obs)

    return policy


def evaluate(sim: str, arms: int, strokes: int, seed: int = 0, iterations: int = ik.ITERATIONS,
             max_joint_delta: float = StrokerConfig.max_joint_delta,
             robot: str = StrokerConfig.robot) -> dict:
    """The IK Stroker's evaluation row for arm ``robot``, simulated by ``sim``
    (``ddhrl.stroker.config.SIMS``); ``over_half_px`` is the fraction of safe strokes that miss
    by more than half a pixel (2.5 mm): goals the action box cannot reach."""
    mode = "kinematic" if sim == "kinematic" else "physics"
    env = StrokerEnv(StrokerConfig(mode=mode, max_joint_delta=max_joint_delta, robot=robot),
                     sim=sim)
    run = make_stroke_evaluator(env, ik_policy(env.config, iterations), arms, strokes)
    t0 = time.time()
    per_stroke = jax.device_get(run(None, jax.random.PRNGKey(seed + 1)))
    row = summarise_strokes(per_stroke)
    tips = per_stroke["tip_error_mm"][per_stroke["unsafe"] < 0.5]
    return {"robot": robot, "sim": sim, "arms": arms, "strokes_per_arm": strokes,
            "iterations": iterations,
            "max_joint_delta": max_joint_delta,
            **{k.removeprefix("eval/"): v for k, v in row.items()},
            "over_half_px": float(np.mean(tips > 0.5 * env.config.metres_per_px * 1000)),
            "wall_s": time.time() - t0}


def _size(text: str) -> tuple[int, int]:
    arms, strokes = text.split("x")
    return int(arms), int(strokes)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.baselines.stroker_ik")
    ap.add_argument("--kinematic", type=_size, default=(256, 50), help="ARMSxSTROKES")
    ap.add_argument("--physics", type=_size, default=(256, 50),
                    help="ARMSxSTROKES in physics (MJX on a GPU, native MuJoCo elsewhere)")
    ap.add_argument("--boxes", default="0.1,0.12",
                    help="action boxes (max_joint_delta, rad) of the kinematic rows")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--robot", choices=sorted(ARMS), default=StrokerConfig.robot,
                    help="the arm (ddhrl.stroker.arms)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stroker_ik.json"))
    args = ap.parse_args(argv)
    boxes = [float(b) for b in args.boxes.split(",")]
    rows = [evaluate("kinematic", *args.kinematic, args.seed, max_joint_delta=b,
                     robot=args.robot) for b in boxes]
    rows.append(evaluate(default_sim(), *args.physics, args.seed, robot=args.robot))
    print_table(rows, ["robot", "sim", "arms", "strokes_per_arm", "max_joint_delta", "tip_error_mm",
                       "tip_error_mm_p99", "over_half_px", "angle_error_deg", "euler_error_deg",
                       "unsafe", "wall_s"])
    write_json(args.out, {"meta": machine_info(), "rows": rows})
    print(f"stroker_ik: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
