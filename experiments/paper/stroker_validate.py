"""Choose among Strokers on validation goals: every RUN on the same goals, never the test goals.

    python -m experiments.paper.stroker_validate RUN [RUN ...] [--seeds 0,1,2] [--out F]

A run's training validates its actors on goals of its own seed
(``ddhrl.stroker.train.validation_key``), so the validation values of two seeds'
``best/about.json`` are over different goals. Here every RUN (as
``experiments.paper.strokers.load_stroker`` reads it: a run directory, its ``best/``, a pair, or
``ik``) is evaluated in native physics on the validation goals of each of ``--seeds`` (the
trainer's ``eval_envs`` arms x ``eval_strokes`` goals of the ``residual`` preset, unless
overridden): per goal set and over all of them, mean and p99 tip error, angle, Euler, unsafe.
The chosen run is the one with the lowest mean tip error over all the sets, the trainer's own
``SELECT``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

from ddhrl.stroker.config import PRESETS
from ddhrl.stroker.train import (
    deterministic_policy,
    make_stroke_evaluator,
    summarise_strokes,
    validation_key,
)
from experiments.common import machine_info, write_json
from experiments.paper.strokers import evaluation_env, load_stroker


def evaluate(run: str, seeds: list[int], arms: int, strokes: int) -> dict:
    stroker = load_stroker(run)
    env = evaluation_env(stroker.config.env, "mujoco")
    evaluate_ = make_stroke_evaluator(env, deterministic_policy(stroker.networks.actor), arms,
                                      strokes)
    sets = {}
    for seed in seeds:
        key = validation_key(dataclasses.replace(stroker.config, seed=seed))
        sets[seed] = jax.device_get(evaluate_(stroker.actor_params, key))
    every = {k: np.concatenate([np.asarray(s[k]) for s in sets.values()]) for k in sets[seeds[0]]}

    def row(per_stroke):
        return {k.removeprefix("eval/"): v for k, v in summarise_strokes(per_stroke).items()}

    return {"run": run, "all": row(every),
            "per_seed": {str(seed): row(per_stroke) for seed, per_stroke in sets.items()}}


def main(argv=None) -> int:
    preset = PRESETS["residual"]
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.stroker_validate")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--seeds", default="0,1,2", help="whose validation goals")
    ap.add_argument("--arms", type=int, default=preset.eval_envs)
    ap.add_argument("--strokes", type=int, default=preset.eval_strokes)
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/stroker_validate.json"))
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    rows = []
    for run in args.runs:
        rows.append(evaluate(run, seeds, args.arms, args.strokes))
        print(json.dumps({"run": run, **rows[-1]["all"]}))
    chosen = min(rows, key=lambda r: r["all"]["tip_error_mm"])["run"]
    meta = {**machine_info(), "sim": "mujoco", "seeds": seeds, "arms": args.arms,
            "strokes": args.strokes,
            "command": " ".join(["python -m experiments.paper.stroker_validate",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "rows": rows, "chosen": chosen})
    print(f"stroker_validate: lowest mean tip error on the validation goals: {chosen}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
