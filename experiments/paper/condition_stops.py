"""Protective stops of a pair's Strokers of each arm in every drawing condition, at the scene's
Newton iterations and at others.

    python -m experiments.paper.condition_stops [--ckpt pretrained] [--robots ur5e,panda]
        [--iterations 0,2] [--limit 64] [--out runs/condition_stops.json]

Every row deploys the pair with one arm's Stroker (native MuJoCo, sync) on the same ``--limit``
Quick, Draw! test targets under one condition of ``ddhrl.stroker.conditions`` and one solver
setting (``--iterations``: 0 is the scene's own, N overrides its Newton iterations), and
reports real rel-L2, the share of sketches a protective stop ended and by which cause.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import arms, conditions
from experiments.common import machine_info, print_table, write_json

QUICKDRAW_TEST = "data:quickdraw/quickdraw_345cat_stroke3.npz:test"


def parse_list(text: str, kind, what: str) -> list:
    try:
        return [kind(x) for x in text.split(",") if x]
    except ValueError as error:
        raise ValueError(f"{what}: {error}") from error


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.condition_stops",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--robots", default=",".join(arms.ARMS))
    ap.add_argument("--iterations", default="0", help="Newton iterations; 0: the scene's")
    ap.add_argument("--targets", default=QUICKDRAW_TEST)
    ap.add_argument("--limit", type=int, default=64)
    ap.add_argument("--out", type=Path, default=Path("runs/condition_stops.json"))
    args = ap.parse_args(argv)
    try:
        robots = parse_list(args.robots, str, "--robots")
        for name in robots:
            arms.get(name)
        iterations = parse_list(args.iterations, int, "--iterations")
        if not iterations or min(iterations) < 0:
            raise ValueError("--iterations: counts >= 0 (0: the scene's)")
        rows = []
        for name in robots:
            pair = policy.load_pair(args.ckpt, name)
            targets = data.load(args.targets, size=pair.commander.config.env.size,
                                limit=args.limit).images
            for count in iterations:
                physics = {"iterations": count} if count else {}
                deployer = deploy.Deployer(pair, rollout.RolloutConfig(sim="mujoco",
                                                                      physics=physics))
                scene = deployer.deployment.stroker_env.mj_model.opt.iterations
                for label in conditions.CONDITIONS:
                    metrics = deployer.evaluate(targets, condition=label).metrics
                    rows.append({"robot": name, "iterations": scene, "condition": label,
                                 "rel_l2_real": metrics["rel_l2_real"],
                                 "stopped": metrics["stopped"],
                                 **{k: metrics[k] for k in metrics
                                    if k.startswith("stopped_by_")}})
                    print_table(rows[-1:], list(rows[-1]))
    except (ValueError, policy.CheckpointError) as error:
        print(f"condition_stops: {error}", file=sys.stderr)
        return 2
    print_table(rows, list(rows[0]))
    meta = {**machine_info(), "ckpt": args.ckpt, "targets": args.targets, "limit": args.limit,
            "command": " ".join(["python -m experiments.paper.condition_stops",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
