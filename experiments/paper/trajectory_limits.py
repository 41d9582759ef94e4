"""Would the arm's motion pass the export's checks? Sketches of pairs against their arm's limits
(``ddhrl.deploy.trajectory.LIMITS``).

    python -m experiments.paper.trajectory_limits [--ckpt PAIR ...] [--stroker SPEC ...]
        [--commander pretrained] [--limit 16] [--substeps N] [--timestep S] [--integrator NAME]
        [--out experiments/results/trajectory_limits.json]

A row per ``--ckpt`` pair, and per ``--stroker`` (a Stroker as
``experiments.paper.strokers.load_stroker`` names them: a run, ``pretrained``, or ``ik``)
deployed with ``--commander``'s Commander. Each pair sketches the first ``--limit`` builtin test
targets in native physics (50 strokes, sync, the training scene; ``--substeps``, ``--timestep``
and ``--integrator`` change the physics as ``ddhrl.eval``'s do: fewer substeps shorten a stroke,
a longer timestep with fewer substeps keeps its duration); each sketch is made a trajectory and
replayed as ``python -m ddhrl.cli.export`` does (``ddhrl.deploy.trajectory``), and checked
against its arm's limits. A row per pair: how many sketches breach a limit (the export would
refuse them) and which, and per joint the largest acceleration (rad/s^2, per substep) over the
sketches, its median, and the limit.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import jax
import numpy as np

from ddhrl import data
from ddhrl.deploy import policy, rollout, trajectory
from ddhrl.stroker.config import INTEGRATORS, integrator_name
from experiments.common import machine_info, print_table, write_json
from experiments.paper.strokers import load_stroker


def check_pair(name: str, commander: policy.Policy, stroker: policy.Policy, limit: int,
               physics: rollout.RolloutConfig | None = None) -> dict:
    """``physics``: its ``n_substeps`` and ``physics`` overrides (None: the Stroker's)."""
    physics = physics or rollout.RolloutConfig()
    targets = data.load("builtin:test", limit=limit).images
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="mujoco", n_substeps=physics.n_substeps, physics=physics.physics))
    sketches = jax.device_get(deployment.sketch(commander, stroker, targets))
    worst, breaches = [], collections.Counter()
    refused = 0
    for i in range(len(targets)):
        path = trajectory.from_sketches(sketches, i, deployment.stroker_env)
        replayed = trajectory.replay(path, deployment.stroker_env)
        found = trajectory.violations(path, replayed)
        refused += bool(found)
        breaches.update(f"{v.what} {v.joint or ''}".strip() for v in found)
        worst.append(np.abs(trajectory.joint_motion(path, replayed)[2]).max(0))
    worst = np.asarray(worst)
    arm = deployment.stroker_env.robot.arm
    names = arm.joint_names
    return {
        "ckpt": name, "substeps": deployment.stroker_env.config.n_substeps,
        "timestep": float(deployment.stroker_env.mj_model.opt.timestep),
        "integrator": integrator_name(deployment.stroker_env.mj_model),
        "sketches": len(targets), "refused": refused, "breaches": dict(breaches),
        "max_acceleration": dict(zip(names, worst.max(0).round(1).tolist(), strict=True)),
        "median_max_acceleration": dict(zip(names, np.median(worst, 0).round(1).tolist(),
                                            strict=True)),
        "acceleration_limit": dict(zip(names, arm.joint_acceleration, strict=True)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.trajectory_limits")
    ap.add_argument("--ckpt", action="append", default=[], help="a pair (repeatable)")
    ap.add_argument("--stroker", action="append", default=[],
                    help="a Stroker deployed with --commander's Commander (repeatable)")
    ap.add_argument("--commander", default="pretrained", help="pair whose commander/ deploys")
    ap.add_argument("--limit", type=int, default=16)
    ap.add_argument("--substeps", type=int, help="physics steps a stroke (default: the Stroker's)")
    ap.add_argument("--timestep", type=float, help="physics timestep in s (default: the scene's)")
    ap.add_argument("--integrator", choices=INTEGRATORS, help="default: the scene's")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/trajectory_limits.json"))
    args = ap.parse_args(argv)
    if not args.ckpt and not args.stroker:
        ap.error("give at least one --ckpt or --stroker")
    overrides = {"timestep": args.timestep, "integrator": args.integrator}
    physics = rollout.RolloutConfig(
        n_substeps=args.substeps,
        physics={k: v for k, v in overrides.items() if v is not None})
    rows = [check_pair(ckpt, *policy.load_pair(ckpt), args.limit, physics) for ckpt in args.ckpt]
    if args.stroker:
        commander = policy.load_pair(args.commander).commander
        rows += [check_pair(spec, commander, load_stroker(spec), args.limit,
                            physics) for spec in args.stroker]
    print_table([{**{k: r[k] for k in ("ckpt", "sketches", "refused")},
                  "worst_joint_acceleration": max(r["max_acceleration"].values())} for r in rows],
                ["ckpt", "sketches", "refused", "worst_joint_acceleration"])
    command = " ".join(["python -m experiments.paper.trajectory_limits",
                        *(argv if argv is not None else sys.argv[1:])])
    write_json(args.out, {"meta": {**machine_info(), "command": command}, "rows": rows})
    print(f"trajectory_limits: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
