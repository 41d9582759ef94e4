"""Fit a Commander's policy to its own refined plans (``ddhrl.distill``) and export the pair.

    python -m experiments.distill --ckpt pretrained --seed 0 --out runs/distill_s0
    python -m experiments.baselines.run --ckpt runs/distill_s0 --targets SPEC ...

Writes ``OUT/commander`` (the best-validated actor, its run's config and ``about.json``: the
distillation config, its validation measures, command, machine and commit), ``OUT/stroker``
(the checkpoint's, so ``OUT`` is a pair ``--ckpt`` takes) and the metrics
(``metrics.jsonl``, ``metrics.csv``, ``tb/``) and ``results.json`` / ``results.md``: the
curve, for ``experiments/results/``. Training targets come from the Quick, Draw!
train split, validation targets from its valid split (never the test split).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from ddhrl import data, distill, refine
from ddhrl.checkpoint import CheckpointError, write_actor
from ddhrl.metrics import MetricsLogger, read_metrics
from ddhrl.policy import COMMANDER, STROKER, export_policy, load_pair, resolve_checkpoint
from experiments.common import machine_info, write_json

QUICKDRAW = "quickdraw/quickdraw_345cat_stroke3.npz"


CURVE = (("clone/loss", "fit loss"), ("valid/rel_l2", "valid rel-L2"),
         ("valid/rel_l2_blur", "valid blurred rel-L2"), ("valid/chamfer_px", "valid chamfer px"),
         ("demos/policy_rel_l2", "round's plans rel-L2"),
         ("demos/refined_rel_l2", "refined rel-L2"))


def write_results(run: Path, dest: Path) -> Path:
    """``dest`` (JSON: the run's ``about.json`` and its metrics rows) and the generated
    ``dest.md`` beside it: the run's curve, a line per logged step."""
    about = json.loads((run / COMMANDER / "about.json").read_text())
    rows = read_metrics(run)
    write_json(dest, {**about, "rows": rows})
    lines = [f"Generated from `{dest.name}` beside this file (`{about['command']}`, "
             f"{about['device']}, commit {about['commit']}): the policy alone on "
             f"{about['valid_targets']} validation targets, and each round's demonstrations. "
             f"Kept: the best valid rel-L2, {about['valid/rel_l2']:.4f}.", "",
             "| step | " + " | ".join(name for _, name in CURVE) + " |",
             "|---:|" + "---:|" * len(CURVE)]
    merged: dict[int, dict] = {}  # a step's validation and the next round's demonstrations
    for row in rows:
        merged.setdefault(row["step"], {}).update(row)
    for row in merged.values():
        cells = [f"{row[k]:.4f}" if k in row else "" for k, _ in CURVE]
        lines.append(f"| {row['step']} | " + " | ".join(cells) + " |")
    dest.with_suffix(".md").write_text("\n".join(lines) + "\n")
    return dest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    defaults = distill.DistillConfig()
    ap.add_argument("--ckpt", default="pretrained", help="the pair whose Commander starts")
    ap.add_argument("--train", default=None,
                    help=f"training targets (default: DATA/{QUICKDRAW}:train)")
    ap.add_argument("--valid", default=None,
                    help=f"validation targets (default: DATA/{QUICKDRAW}:valid)")
    ap.add_argument("--train-pool", type=int, default=8192,
                    help="training targets loaded (evenly spaced); each seed draws its own")
    ap.add_argument("--valid-limit", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=defaults.rounds)
    ap.add_argument("--targets-per-round", type=int, default=defaults.targets_per_round)
    ap.add_argument("--steps-per-round", type=int, default=defaults.steps_per_round)
    ap.add_argument("--batch-size", type=int, default=defaults.batch_size)
    ap.add_argument("--learning-rate", type=float, default=defaults.learning_rate)
    ap.add_argument("--eval-every", type=int, default=defaults.eval_every)
    ap.add_argument("--refine", type=int, default=defaults.refine.steps,
                    help="gradient steps that refine each demonstration")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        config = distill.DistillConfig(
            rounds=args.rounds, targets_per_round=args.targets_per_round,
            steps_per_round=args.steps_per_round, batch_size=args.batch_size,
            learning_rate=args.learning_rate, eval_every=args.eval_every,
            refine=refine.RefineConfig(steps=args.refine), seed=args.seed)
        ckpt = resolve_checkpoint(args.ckpt)
        commander, stroker = load_pair(ckpt)
        size = commander.config.env.size
        train = data.load(args.train or f"{data.root() / QUICKDRAW}:train", size,
                          limit=max(args.train_pool, config.rounds * config.targets_per_round)
                          ).images
        valid = data.load(args.valid or f"{data.root() / QUICKDRAW}:valid", size,
                          limit=args.valid_limit).images
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    total = config.rounds * config.steps_per_round
    with MetricsLogger(args.out, total, show=("valid/rel_l2", "clone/loss")) as log:
        params, best = distill.distill(commander, train, valid, config, log)
    about = {"distill": dataclasses.asdict(config), "ckpt": str(args.ckpt),
             "valid_targets": len(valid), **best,
             "command": "python -m experiments.distill " + " ".join(argv or sys.argv[1:]),
             **machine_info()}
    write_actor(args.out / COMMANDER, commander.config, params, about)
    export_policy(stroker, args.out / STROKER)
    write_results(args.out, args.out / "results.json")
    print(f"wrote {args.out} (valid rel-L2 {best['valid/rel_l2']:.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
