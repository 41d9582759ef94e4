"""Physics without a GPU: native MuJoCo (``ddhrl.stroker.native``) against MJX on the same host.

    python -m experiments.bench.native [--quick] [--out experiments/results/bench_native.json]

Two workloads with the shipped models, each timed as wall clock from building the env or the
deployment to the last result, compile included, in a fresh process per row (no compile cache
carried over): the Stroker's evaluation on 256 arms x 40 consecutive goals (10,240 goals,
``ddhrl.stroker.train.make_stroke_evaluator``), and 256 sketches of the builtin targets at the
Stroker's 100 substeps a stroke (``ddhrl.deploy.rollout.make_rollout``, batch 256). Native
MuJoCo runs on all of the host's cores. MJX on a CPU is far too slow for those sizes, so its
rows run smaller (``MJX_SIZES``) and report the same rates; on a GPU MJX runs the full sizes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

import jax

from experiments.common import machine_info, print_table, write_json

FULL = {"stroker": (256, 40), "sketch": (256, 50)}
"""(arms or targets, strokes) of each workload."""
MJX_SIZES = {"stroker": (16, 4), "sketch": (4, 5)}
"""The sizes MJX runs at on a CPU (a few minutes each)."""


def stroker_row(sim: str, arms: int, strokes: int) -> dict:
    from ddhrl.deploy import policy
    from ddhrl.stroker.env import StrokerEnv
    from ddhrl.stroker.train import deterministic_policy, make_stroke_evaluator

    stroker = policy.load_stroker(policy.PRETRAINED / "stroker")
    start = time.perf_counter()
    env = StrokerEnv(dataclasses.replace(stroker.config.env, mode="physics"), sim=sim)
    evaluate = make_stroke_evaluator(env, deterministic_policy(stroker.networks.actor), arms,
                                     strokes)
    jax.block_until_ready(evaluate(stroker.actor_params, jax.random.PRNGKey(0)))
    wall = time.perf_counter() - start
    goals = arms * strokes
    return {"workload": "stroker", "sim": sim, "batch": arms, "strokes": strokes,
            "goals": goals, "wall_s": wall, "goals_per_s": goals / wall}


def sketch_row(sim: str, targets: int, strokes: int) -> dict:
    from ddhrl import data
    from ddhrl.deploy import policy, rollout

    commander, stroker = policy.load_pair("pretrained")
    images = data.load("builtin", size=commander.config.env.size, limit=targets).images
    start = time.perf_counter()
    config = rollout.RolloutConfig(sim=sim, strokes=strokes)
    deployment = rollout.make_rollout(commander, stroker, config)
    jax.block_until_ready(deployment.sketch(commander, stroker, images))
    wall = time.perf_counter() - start
    return {"workload": "sketch", "sim": sim, "batch": targets, "strokes": strokes,
            "sketches": targets, "wall_s": wall, "sketches_per_s": targets / wall,
            "goals_per_s": targets * strokes / wall}


def one_row(workload: str, sim: str, batch: int, strokes: int) -> dict:
    """The row, measured in a fresh Python process."""
    cmd = [sys.executable, "-m", "experiments.bench.native", "--row",
           json.dumps([workload, sim, batch, strokes])]
    done = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"bench_native row {workload}/{sim} failed: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.native")
    ap.add_argument("--quick", action="store_true", help="skip the MJX rows on a CPU")
    ap.add_argument("--out", type=Path, default=Path("runs/bench/bench_native.json"))
    ap.add_argument("--row", help=argparse.SUPPRESS)  # internal: one row in this process
    args = ap.parse_args(argv)
    if args.row:
        workload, sim, batch, strokes = json.loads(args.row)
        row = (stroker_row if workload == "stroker" else sketch_row)(sim, batch, strokes)
        print(json.dumps(row))
        return 0
    gpu = jax.default_backend() == "gpu"
    rows = []
    for workload, (batch, strokes) in FULL.items():
        if not gpu:
            rows.append(one_row(workload, "mujoco", batch, strokes))
        if gpu or not args.quick:
            rows.append(one_row(workload, "mjx", *(FULL if gpu else MJX_SIZES)[workload]))
    print_table(rows, ["workload", "sim", "batch", "strokes", "wall_s", "goals_per_s"])
    write_json(args.out, {"meta": machine_info(), "rows": rows})
    print(f"bench_native: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
