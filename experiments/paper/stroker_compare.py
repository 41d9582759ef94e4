"""Strokers side by side in native physics: alone on random goals, and deployed with a Commander.

    python -m experiments.paper.stroker_compare --group NAME=RUN[,RUN...] [--group ...]
        [--commander pretrained] [--targets SPEC] [--limit 256] [--arms 256] [--strokes 40]
        [--out experiments/results/stroker_compare.json]

Each RUN names a Stroker as ``experiments.paper.strokers.load_stroker`` reads it (a run
directory, its ``best/``, a pair, or ``ik``: the inverse-kinematics step alone); a group holds
the seeds of one recipe. Every Stroker is evaluated exactly alike, simulated by native MuJoCo:
``--arms`` arms x ``--strokes`` consecutive random goals of ``--goal-seed``
(``experiments.paper.strokers.goal_windows``: the first and the last 10-stroke window and all
goals), then deployed with the ``--commander``'s Commander on ``--limit`` targets with sync
(``ddhrl.deploy.rollout``; protective stops on). The JSON holds a row per Stroker and per group
the mean and the spread (min, max) over its seeds; ``.md`` beside it is the generated table, with
a second one from the training logs: each group's logged tip error (``eval/tip_error_mm``, on
the trainer's validation goals) at the strokes the first group's runs logged, so that groups
trained for different lengths still meet at equal strokes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.sac import driver
from experiments.common import (
    STEP_TOLERANCE,
    curve_table,
    logged_curve,
    machine_info,
    seed_spread,
    seed_spread_table,
    write_json,
)
from experiments.paper.strokers import TEST_GOAL_SEED, goal_windows, load_stroker

QUICKDRAW_TEST = "data:quickdraw/quickdraw_345cat_stroke3.npz:test"
WORST = ("tip_error_mm", "tip_error_mm_p99", "angle_error_deg")
"""Also reported by their worst 10-stroke window: the goal holds in every window or not at all."""
LOGGED = "eval/tip_error_mm"
"""The training log's curve each row keeps."""
COLUMNS = ("tip_error_mm", "tip_error_mm_p99", "angle_error_deg",
           *(f"{k}_worst" for k in WORST), "euler_first", "euler_last",
           "unsafe", "rel_l2_real", "stopped", "strokes_executed")


def validation(run: str) -> dict:
    """How the actor was chosen (``best/about.json``: step and validation metric), if it was."""
    path = policy.resolve_checkpoint(run)
    for about in (path / "about.json", path / driver.BEST / "about.json",
                  path / policy.STROKER / driver.BEST / "about.json"):
        if about.is_file():
            return json.loads(about.read_text())
    return {}


def evaluate_stroker(run: str, commander, targets: np.ndarray, arms: int, strokes: int,
                     goal_seed: int) -> dict:
    stroker = load_stroker(run)
    windows, overall = goal_windows(stroker, "mujoco", arms, strokes, seed=goal_seed)
    deployer = deploy.Deployer(policy.Pair(commander, stroker), rollout.RolloutConfig(sim="mujoco"))
    deployed = deployer.evaluate(targets).metrics
    curve = logged_curve(policy.resolve_checkpoint(run), LOGGED)
    return {
        "run": run,
        "validation": validation(run),
        "strokes_trained": max(curve, default=None),
        "curve": curve,
        **{k: overall[k] for k in ("tip_error_mm", "tip_error_mm_p99", "angle_error_deg",
                                   "unsafe")},
        **{f"{k}_worst": max(w[k] for w in windows) for k in WORST},
        "euler_first": windows[0]["euler_error_deg"],
        "euler_last": windows[-1]["euler_error_deg"],
        "windows": windows,
        **{k: deployed[k] for k in ("rel_l2_real", "stopped", "strokes_executed")},
        **{k: deployed[k] for k in deployed if k.startswith("stopped_by_")},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.stroker_compare")
    ap.add_argument("--group", action="append", required=True, metavar="NAME=RUN[,RUN...]")
    ap.add_argument("--commander", default="pretrained", help="pair whose commander/ deploys")
    ap.add_argument("--targets", default=QUICKDRAW_TEST)
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--arms", type=int, default=256)
    ap.add_argument("--strokes", type=int, default=40)
    ap.add_argument("--goal-seed", type=int, default=TEST_GOAL_SEED,
                    help="seed of the random goals (default: the test goals; choose "
                         "checkpoints on others, experiments.paper.stroker_validate)")
    ap.add_argument("--what", default="", help="how the runs were trained (kept in the JSON)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stroker_compare.json"))
    args = ap.parse_args(argv)
    commander = policy.load_commander(policy.resolve_checkpoint(args.commander) / policy.COMMANDER)
    targets = data.load(args.targets, size=commander.config.env.size, limit=args.limit).images
    groups = {}
    for spec in args.group:
        name, _, runs = spec.partition("=")
        rows = []
        for run in runs.split(","):
            rows.append(evaluate_stroker(run, commander, targets, args.arms, args.strokes,
                                         args.goal_seed))
            print(json.dumps({k: v for k, v in rows[-1].items() if k != "windows"}))
        groups[name] = {"rows": rows, "summary": seed_spread(rows, COLUMNS)}
    meta = {**machine_info(), "what": args.what, "sim": "mujoco", "arms": args.arms,
            "goal_seed": args.goal_seed,
            "strokes": args.strokes, "targets": args.targets, "limit": args.limit,
            "commander": args.commander,
            "command": " ".join(["python -m experiments.paper.stroker_compare",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "groups": groups})
    table = seed_spread_table(groups, COLUMNS, "group")
    curves = curve_table({name: [r["curve"] for r in g["rows"]] for name, g in groups.items()},
                         "group")
    if curves:
        table += (f"\nLogged during training ({LOGGED}, mm, on validation goals) at the strokes "
                  f"the first group's runs logged, each run's nearest logged step within "
                  f"{STEP_TOLERANCE:.0%} (- where a run of the group logged none):\n\n{curves}")
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/paper/stroker_compare.py` from `{args.out.name}` "
        f"(native MuJoCo, {args.arms} arms x {args.strokes} goals; deployed on {args.limit} "
        f"targets; commit {meta['commit']}). Mean over seeds (min-max).\n\n{table}")
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
