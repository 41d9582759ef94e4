"""Improve a Commander's policy on the canvas alone, and export the pair (default: the ego pair,
``checkpoints/ego``, from which the shipped Commander's end-point head was fitted).

    python -m experiments.improve_commander --method canvas --seed 0 --out runs/canvas_s0
    python -m experiments.commander_ablation --row canvas=runs/canvas_s0,... \
        --row start=checkpoints/ego

``--method clone`` fits the policy to its own refined plans (``ddhrl.commander.distill``);
``--method stroke`` fits it to its own episodes with each stroke corrected on the spot
(``ddhrl.commander.distill``'s ``teacher="stroke"``); ``--method canvas`` descends the sketch loss
through the canvas in the policy's parameters (``ddhrl.commander.finetune``). Each keeps the policy
that scores best on the validation targets. ``--head`` adds a convolutional end-point head to the
Commander's actor first (``policy.with_end_point_head``) and fits it alone.
Writes ``OUT/commander`` (that actor, its run's config and ``about.json``: the method, its
config, its validation measures, command, machine and commit), ``OUT/stroker`` (the
checkpoint's, so ``OUT`` is a pair ``--ckpt`` takes), the metrics (``metrics.jsonl``,
``metrics.csv``, ``tb/``) and ``results.json`` / ``results.md``: the curve, for
``experiments/results/``. Training targets come from the Quick, Draw! train split, validation
targets from its valid split (never the test split).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax

from ddhrl import data
from ddhrl.commander import distill, finetune
from ddhrl.core.checkpoint import CheckpointError, write_actor
from ddhrl.core.metrics import MetricsLogger, read_metrics
from ddhrl.deploy.policy import (
    COMMANDER,
    EGO,
    STROKER,
    export_policy,
    load_pair,
    resolve_checkpoint,
    with_end_point_head,
)
from experiments.common import machine_info, write_json

QUICKDRAW = "quickdraw/quickdraw_345cat_stroke3.npz"
CURVE = (("clone/loss", "fit loss"), ("finetune/loss", "batch loss"),
         ("valid/rel_l2", "valid rel-L2"), ("valid/rel_l2_blur", "valid blurred rel-L2"),
         ("valid/chamfer_px", "valid chamfer px"),
         ("demos/policy_rel_l2", "round's plans rel-L2"),
         ("demos/refined_rel_l2", "refined rel-L2"))


def method_config(args):
    """``(train function, its config, total steps, training targets it needs)`` for
    ``--method``; unset options keep the config's defaults."""
    given = {k: v for k, v in {"batch_size": args.batch_size, "learning_rate":
                               args.learning_rate, "eval_every": args.eval_every,
                               "seed": args.seed}.items() if v is not None}
    if args.method in ("clone", "stroke"):
        teacher = "plan" if args.method == "clone" else "stroke"
        refine_config = distill.TEACHER_REFINE[teacher]
        if args.refine is not None:
            refine_config = dataclasses.replace(refine_config, steps=args.refine)
        config = distill.DistillConfig(
            rounds=args.rounds, targets_per_round=args.targets_per_round,
            steps_per_round=args.steps, refine=refine_config, teacher=teacher,
            fit="head" if args.head else "actor", **given)
        return (distill.distill, config, config.rounds * config.steps_per_round,
                config.rounds * config.targets_per_round)
    if args.head:
        raise ValueError("--head fits a head by distillation: --method clone or stroke")
    config = finetune.FinetuneConfig(steps=args.steps, **given)
    return finetune.finetune, config, config.steps, config.batch_size


def write_results(run: Path, dest: Path) -> Path:
    """``dest`` (JSON: the run's ``about.json`` and its metrics rows) and the generated
    ``dest.md`` beside it: the run's curve, a line per logged step."""
    about = json.loads((run / COMMANDER / "about.json").read_text())
    rows = read_metrics(run)
    write_json(dest, {**about, "rows": rows})
    keys = [(k, name) for k, name in CURVE if any(k in row for row in rows)]
    lines = [f"Generated from `{dest.name}` beside this file (`{about['command']}`, "
             f"{about['device']}, commit {about['commit']}): the policy alone on "
             f"{about['valid_targets']} validation targets"
             + (", and each round's demonstrations" if about["method"] != "canvas" else "")
             + f". Kept: the best valid rel-L2, {about['valid/rel_l2']:.4f}.", "",
             "| step | " + " | ".join(name for _, name in keys) + " |",
             "|---:|" + "---:|" * len(keys)]
    merged: dict[int, dict] = {}  # a step's validation and the next round's demonstrations
    for row in rows:
        merged.setdefault(row["step"], {}).update(row)
    for row in merged.values():
        cells = [f"{row[k]:.4f}" if k in row else "" for k, _ in keys]
        lines.append(f"| {row['step']} | " + " | ".join(cells) + " |")
    dest.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return dest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", choices=("clone", "stroke", "canvas"), default="canvas")
    ap.add_argument("--ckpt", default=str(EGO), help="the pair whose Commander starts "
                    "(default: checkpoints/ego, the shipped Commander before its head)")
    ap.add_argument("--train", default=None,
                    help=f"training targets (default: DATA/{QUICKDRAW}:train)")
    ap.add_argument("--valid", default=None,
                    help=f"validation targets (default: DATA/{QUICKDRAW}:valid)")
    ap.add_argument("--train-pool", type=int, default=8192,
                    help="training targets loaded (evenly spaced); each seed draws its own")
    ap.add_argument("--valid-limit", type=int, default=256)
    ap.add_argument("--steps", type=int, default=None,
                    help="Adam steps (clone: per round); default: the method's")
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--learning-rate", type=float, default=None)
    ap.add_argument("--eval-every", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=distill.DistillConfig.rounds, help="clone")
    ap.add_argument("--targets-per-round", type=int,
                    default=distill.DistillConfig.targets_per_round, help="clone")
    ap.add_argument("--refine", type=int, default=None,
                    help="clone, stroke: gradient steps that refine each demonstration (each "
                    "stroke of it for stroke); default: distill.TEACHER_REFINE's")
    ap.add_argument("--head", action="store_true",
                    help="clone, stroke: add an end-point head (policy.with_end_point_head) to "
                    "the Commander and fit it alone")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.steps is None:
        args.steps = (distill.DistillConfig.steps_per_round if args.method != "canvas"
                      else finetune.FinetuneConfig.steps)
    try:
        train_fn, config, total, needed = method_config(args)
        ckpt = resolve_checkpoint(args.ckpt)
        commander, stroker = load_pair(ckpt)
        if args.head:
            commander = with_end_point_head(commander, jax.random.PRNGKey(args.seed))
        size = commander.config.env.size
        train = data.load(args.train or f"{data.root() / QUICKDRAW}:train", size,
                          limit=max(args.train_pool, needed)).images
        valid = data.load(args.valid or f"{data.root() / QUICKDRAW}:valid", size,
                          limit=args.valid_limit).images
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    with MetricsLogger(args.out, total, show=("valid/rel_l2",)) as log:
        params, best = train_fn(commander, train, valid, config, log)
    about = {"method": args.method, "config": dataclasses.asdict(config), "ckpt": str(args.ckpt),
             "valid_targets": len(valid), **best,
             "command": "python -m experiments.improve_commander " + " ".join(
                 sys.argv[1:] if argv is None else argv),
             **machine_info()}
    write_actor(args.out / COMMANDER, commander.config, params, about)
    export_policy(stroker, args.out / STROKER)
    write_results(args.out, args.out / "results.json")
    print(f"wrote {args.out} (valid rel-L2 {best['valid/rel_l2']:.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
