"""How Strokers press: their signed miss, and the pen-down strokes that barely touch the paper.

    python -m experiments.paper.stroker_press --group NAME=RUN[,RUN...] [--group ...]
        [--arms 256] [--strokes 40] [--out experiments/results/stroker_press.json]

A Stroker's mean tip error says how far it misses, not in which direction. Deployed without
sync, a miss the Commander never sees adds up along a sketch when it has a direction: in xy
the lines drift, in z the pen floats above the paper and a pen-down stroke leaves less ink than
planned. For each RUN (as ``experiments.paper.strokers.load_stroker`` reads it) on the test
goals of ``stroker_compare`` (``--arms`` arms x ``--strokes`` consecutive random goals,
``strokers.TEST_GOAL_SEED``, native MuJoCo): the mean signed miss (goal minus reached tip, mm,
x y z) over safe strokes, the norm of its xy part, the mean z miss of pen-down strokes, and
the share of pen-down strokes whose tip touches the paper over less than half of its recorded
trace (``info["tip_contact"]``; a pen-down stroke after a pen-up one starts lifted, so the
share is never 0). The JSON holds a row per Stroker and per group the mean and the spread
(min, max); ``.md`` beside it is the generated table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

from ddhrl.stroker.env import goal_position
from ddhrl.stroker.train import deterministic_policy, make_stroke_evaluator
from experiments.common import machine_info, seed_spread, seed_spread_table, write_json
from experiments.paper.strokers import TEST_GOAL_SEED, evaluation_env, load_stroker

COLUMNS = ("miss_x_mm", "miss_y_mm", "miss_z_mm", "mean_xy_miss_norm_mm", "down_miss_z_mm",
           "down_barely_inked")


def pressing(run: str, arms: int, strokes: int) -> dict:
    """``run``'s signed misses and light pen-down strokes on the test goals (module docstring)."""
    stroker = load_stroker(run)
    env = evaluation_env(stroker.config.env, "mujoco")

    def record(before, after):
        start, reached = after.info["achieved"][:, :3], after.info["achieved"][:, 3:6]
        # The observation is [q, goal, features...] (StrokerEnv.observe).
        joints = jax.vmap(env.joint_angles)(before.pipeline_state).shape[-1]
        asked = before.obs[:, joints:joints + 3]
        goal = jax.vmap(lambda s, g: goal_position(s, g, env.config))(start, asked)
        return {"miss": goal - reached, "down": asked[:, 0] > 0.5,
                "contact": after.info["tip_contact"].mean(1),
                "safe": after.metrics["unsafe"] < 0.5}

    evaluate = make_stroke_evaluator(env, deterministic_policy(stroker.networks.actor), arms,
                                     strokes, record)
    out = jax.device_get(evaluate(stroker.actor_params, jax.random.PRNGKey(TEST_GOAL_SEED)))
    safe = np.asarray(out["safe"])
    miss_mm, down = 1000.0 * np.asarray(out["miss"])[safe], np.asarray(out["down"])[safe]
    mean = miss_mm.mean(0)
    return {"run": run, "miss_x_mm": float(mean[0]), "miss_y_mm": float(mean[1]),
            "miss_z_mm": float(mean[2]), "mean_xy_miss_norm_mm": float(np.linalg.norm(mean[:2])),
            "down_miss_z_mm": float(miss_mm[down, 2].mean()),
            "down_barely_inked": float((np.asarray(out["contact"])[safe][down] < 0.5).mean()),
            "strokes": int(safe.sum())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.stroker_press",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--group", action="append", required=True, metavar="NAME=RUN[,RUN...]")
    ap.add_argument("--arms", type=int, default=256)
    ap.add_argument("--strokes", type=int, default=40)
    ap.add_argument("--what", default="", help="what the runs were (kept in the JSON)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stroker_press.json"))
    args = ap.parse_args(argv)
    groups = {}
    try:
        for item in args.group:
            name, sep, runs = item.partition("=")
            if not sep or not runs:
                raise ValueError(f"--group {item!r}: expected NAME=RUN[,RUN...]")
            rows = [pressing(run, args.arms, args.strokes) for run in runs.split(",")]
            groups[name] = {"rows": rows, "summary": seed_spread(rows, COLUMNS)}
            print(name, {k: round(groups[name]["summary"][k]["mean"], 3) for k in COLUMNS},
                  flush=True)
    except (OSError, ValueError) as error:
        print(f"stroker_press: {error}", file=sys.stderr)
        return 2
    meta = {**machine_info(), "arms": args.arms, "strokes": args.strokes,
            "goal_seed": TEST_GOAL_SEED, "sim": "mujoco", "what": args.what,
            "command": "python -m experiments.paper.stroker_press "
                       + " ".join(argv if argv is not None else sys.argv[1:])}
    write_json(args.out, {"meta": meta, "groups": groups})
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/paper/stroker_press.py` from `{args.out.name}` (native "
        f"MuJoCo, {args.arms} arms x {args.strokes} test goals; commit {meta['commit']}). Mean "
        "over seeds (min-max); misses are goal minus reached tip in mm; down_barely_inked: the "
        "share of pen-down strokes touching the paper over less than half their trace.\n\n"
        + seed_spread_table(groups, COLUMNS, "group"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
