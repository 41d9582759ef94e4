"""Commander runs side by side, a row per recipe and its seeds: the controlled ablation table.

    python -m experiments.paper.commander_ablation --row NAME=RUN[,RUN...] [--row ...]
        [--keep JSON [--add NAME=RUN[,RUN...]]] [--limit 256]
        [--out experiments/results/commander_ablation.json]

Each RUN is a run directory holding ``commander/`` (e.g. ``runs/ego_s0``) or ``pretrained``; a
row holds the seeds of one recipe (``python -m ddhrl.cli.recipes list``). ``--keep`` keeps an
earlier table's rows as evaluated, in its order, a ``--row`` of one of its recipes replacing
that row in place; ``--add`` appends seeds to a kept row (whose earlier runs may no longer be at
hand). Every Commander sketches, with its deterministic policy on its imaginary canvas,
``--limit`` targets of each set in ``SETS`` (the Quick, Draw! valid split is the one to choose a
recipe on; test and UNIPEN digits are reported); ``ddhrl.core.quality``'s rel-L2, blurred rel-L2
and chamfer distance per set. The JSON holds a row per run (with its training steps and
wall-clock from ``metrics.jsonl``) and per recipe the mean and the spread (min, max) over its
seeds; ``.md`` beside it is the generated table, with a second one from the training logs: each
recipe's logged evaluation (``eval/rel_l2`` on its trainer's ``eval_data``) at the steps the
first row's runs logged (each run's nearest logged step), so that rows trained for different
lengths or resumed still meet at equal steps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import numpy as np

from ddhrl import data
from ddhrl.commander.env import CommanderEnv, make_sketcher
from ddhrl.core import quality
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.deploy import policy
from experiments.common import (
    STEP_TOLERANCE,
    curve_table,
    logged_curve,
    machine_info,
    seed_spread,
    seed_spread_table,
    training_log,
    write_json,
)

SETS = {
    "qd_valid": "data:quickdraw/quickdraw_345cat_stroke3.npz:valid",
    "qd_test": "data:quickdraw/quickdraw_345cat_stroke3.npz:test",
    "unipen": "data:eval/unipen_digits.npz",
}
COLUMNS = [f"{s}/{k}" for s in SETS for k in quality.KEYS]


def training_record(run_dir: Path) -> dict:
    """The last logged step and wall-clock of a run's training (``{}`` for an export)."""
    log = training_log(run_dir)
    return {k: log[-1][k] for k in ("step", "training/walltime") if k in log[-1]} if log else {}


def training_curve(run_dir: Path) -> dict[int, float]:
    """Step -> the logged ``eval/rel_l2`` of a trainer's run (``{}`` without one)."""
    return logged_curve(run_dir, "eval/rel_l2")


def evaluate_run(run: str, limit: int) -> dict:
    run_dir = policy.resolve_checkpoint(run) / policy.COMMANDER
    commander = policy.load_commander(run_dir)
    row = {"run": run, **training_record(run_dir), "curve": training_curve(run_dir)}
    if "step" in row:
        row["steps_M"] = row["step"] / 1e6
    for name, spec in SETS.items():
        targets = data.load(spec, size=commander.config.env.size, limit=limit).images
        env = CommanderEnv(targets, commander.config.env)
        _, scores = jax.device_get(make_sketcher(env, commander.networks.actor)(
            commander.actor_params, env.targets))
        row.update({f"{name}/{k}": float(np.mean(v)) for k, v in scores.items()})
    return row


def kept_recipes(path: Path | None, limit: int) -> dict[str, dict]:
    """The recipes of the table at ``path`` (``{}`` for None), in its order, their rows marked
    with the evaluation that made them (rows kept before already are); the table must have
    sketched ``limit`` targets a set. Their curves' steps are ints again (JSON keys are
    strings)."""
    if path is None:
        return {}
    earlier = json.loads(path.read_text())
    meta = earlier["meta"]
    if meta["limit"] != limit:
        raise ValueError(f"its rows sketched {meta['limit']} targets a set, not {limit}")
    evaluation = {"commit": meta["commit"], "device": meta["device"], "what": meta["what"]}
    return {name: {"rows": [{**row, "evaluation": row.get("evaluation", evaluation),
                             "curve": {int(s): v for s, v in row.get("curve", {}).items()}}
                            for row in group["rows"]]}
            for name, group in earlier["recipes"].items()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.commander_ablation",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--row", action="append", default=[], metavar="NAME=RUN[,RUN...]")
    ap.add_argument("--add", action="append", default=[], metavar="NAME=RUN[,RUN...]",
                    help="runs appended to the row NAME of --keep's table")
    ap.add_argument("--limit", type=int, default=256, help="targets of each set")
    ap.add_argument("--what", default="", help="how the runs were trained (kept in the JSON)")
    ap.add_argument("--keep", type=Path, metavar="JSON",
                    help="an earlier table whose recipes are kept as evaluated, in its order, "
                         "but those a --row names again")
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/commander_ablation.json"))
    args = ap.parse_args(argv)
    if not args.row and not args.add:
        ap.error("give at least one --row or --add")
    try:
        recipes = kept_recipes(args.keep, args.limit)
    except (OSError, ValueError, KeyError) as error:  # a JSONDecodeError is a ValueError
        print(f"commander_ablation: --keep {args.keep}: {error}", file=sys.stderr)
        return 2
    machine = machine_info()
    evaluation = {k: machine[k] for k in ("commit", "device")} | {"what": args.what}
    for option, spec in [("--row", s) for s in args.row] + [("--add", s) for s in args.add]:
        name, _, runs = spec.partition("=")
        if not name or not runs:
            print(f"commander_ablation: {option} wants NAME=RUN[,RUN...], got {spec!r}",
                  file=sys.stderr)
            return 2
        if option == "--add" and name not in recipes:
            print(f"commander_ablation: --add {name}: no such row kept from --keep "
                  f"({', '.join(recipes) or 'none'})", file=sys.stderr)
            return 2
        try:
            rows = [evaluate_run(run, args.limit) for run in runs.split(",")]
        except (CheckpointError, ValueError, OSError) as error:  # DataError is a ValueError
            print(f"commander_ablation: {error}", file=sys.stderr)
            return 2
        for row in rows:
            row["evaluation"] = evaluation
            print(json.dumps({k: v for k, v in row.items() if k != "curve"}))
        # a --row of a kept recipe replaces its rows in place: the first recipe is the curves' base
        recipes[name] = {"rows": (recipes[name]["rows"] if option == "--add" else []) + rows}
    columns = (["steps_M"] if all("steps_M" in r for g in recipes.values() for r in g["rows"])
               else []) + COLUMNS
    for group in recipes.values():
        group["summary"] = seed_spread(group["rows"], columns)
    meta = {**machine, "what": args.what, "limit": args.limit, "sets": SETS,
            "command": " ".join(["python -m experiments.paper.commander_ablation",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "recipes": recipes})
    commits = sorted({r["evaluation"]["commit"] for g in recipes.values() for r in g["rows"]})
    table = seed_spread_table(recipes, columns, "recipe", ".3f")
    curves = curve_table({name: [r["curve"] for r in g["rows"]] for name, g in recipes.items()
                          if all(r["curve"] for r in g["rows"])})
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/paper/commander_ablation.py` from `{args.out.name}` "
        f"({args.limit} targets a set, imaginary canvas, deterministic policy; evaluated at commit "
        f"{', '.join(commits)} on {meta['device']}; the JSON says which row where). Mean over "
        f"seeds (min-max); steps_M: the millions of training steps each run had.\n\n{table}"
        + (f"\nThe training logs' evaluation (`eval/rel_l2`, the trainer's `eval_data`) at the "
           f"steps the first row's runs logged, each run's nearest logged step within "
           f"{STEP_TOLERANCE:.0%} (- where a run of the row logged none):"
           f"\n\n{curves}" if curves else ""))
    print(table + curves)
    return 0


if __name__ == "__main__":
    sys.exit(main())
