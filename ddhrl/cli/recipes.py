"""The training recipes behind the results and the shipped pairs, by name.

    python -m ddhrl.cli.recipes list
    python -m ddhrl.cli.recipes trainer NAME          # prints commander or stroker
    python -m ddhrl.cli.recipes train NAME --out RUN [--seed S] [--steps N] [--time-limit S]
        [--robot ur5e|panda] [--resume]
    python -m ddhrl.cli.recipes reproduce PAIR --out DIR [--steps-scale F | --tiny]
        [--shipped-seeds]

``train`` trains one recipe (``ddhrl.recipes.registry``) into ``RUN/<trainer>``; ``--steps``
stops it at N env steps in all instead of the recipe's, and a later ``--resume`` may extend it;
``--robot`` trains a Stroker recipe on another arm, nothing else changed.
The device scripts (``experiments/device/``) run it one time-limited chunk per call.
``reproduce`` runs every stage of a shipped pair (``ddhrl.recipes.pairs``) and leaves
``DIR/commander`` and ``DIR/stroker``, which ``--ckpt DIR`` loads; run it again after an
interruption: finished stages are skipped and an interrupted training resumes.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("recipes")

import argparse
import sys
from pathlib import Path

from ddhrl.cli import common
from ddhrl.recipes import pairs, registry
from ddhrl.sac import driver


def list_lines() -> list[str]:
    """A header, then a line per recipe and per shipped pair: name, trainer, preset, why."""
    width = max(map(len, [*registry.RECIPES, *pairs.PAIRS]))
    lines = [f"{'recipe':{width}} {'trainer':9} {'preset':8} why"]
    lines += [f"{name:{width}} {r.trainer:9} {r.preset:8} {r.why}"
              for name, r in registry.RECIPES.items()]
    lines += ["", f"{'pair':{width}} stages (reproduce PAIR)"]
    lines += [f"{name:{width}} {len(pairs.plan(name))} stages: {p.why}"
              for name, p in pairs.PAIRS.items()]
    return lines


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.cli.recipes",
                                 description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="the recipes and pairs, and why each exists")
    trainer = sub.add_parser("trainer", help="the trainer of a recipe")
    trainer.add_argument("name")
    train = sub.add_parser("train", help="train a recipe")
    train.add_argument("name")
    train.add_argument("--out", type=Path, required=True, help="run directory")
    train.add_argument("--seed", type=int, help="the recipe's seed otherwise (the preset's)")
    train.add_argument("--steps", type=int, help="env steps in all, the recipe's otherwise")
    train.add_argument("--time-limit", dest="time_limit", type=float, metavar="SECONDS")
    common.add_robot_argument(train, "a Stroker recipe on this arm (default: the recipe's)")
    train.add_argument("--resume", action="store_true")
    common.add_trace_argument(train)
    rebuild = sub.add_parser(
        "reproduce", help="rebuild a shipped pair, every stage",
        description="Run every stage of a shipped pair into DIR (DIR/commander, DIR/stroker: "
                    "--ckpt DIR loads them); again after an interruption to go on.")
    rebuild.add_argument("pair", help=", ".join(pairs.PAIRS))
    rebuild.add_argument("--out", type=Path, required=True, metavar="DIR")
    size = rebuild.add_mutually_exclusive_group()
    size.add_argument("--steps-scale", dest="steps_scale", type=float, default=1.0,
                      metavar="F", help="every training's steps times F (default 1)")
    size.add_argument("--tiny", action="store_true",
                      help="a smoke run: every stage at a few steps on builtin targets")
    rebuild.add_argument("--shipped-seeds", dest="shipped_seeds", action="store_true",
                         help="train only the seed each selection chose, no other candidate")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)

    def go() -> int:
        if args.command == "list":
            print("\n".join(list_lines()))
            return 0
        if args.command == "reproduce":
            pairs.reproduce(args.pair, args.out, steps_scale=args.steps_scale, tiny=args.tiny,
                            shipped_seeds=args.shipped_seeds)
            return 0
        recipe = registry.get(args.name)
        if args.command == "trainer":
            print(recipe.trainer)
            return 0
        if args.time_limit is not None and args.time_limit < 0:
            raise ValueError(f"--time-limit must be >= 0, got {args.time_limit}")
        options = driver.RunOptions(out=args.out, resume=args.resume, progress=False,
                                    time_limit=args.time_limit, trace=args.trace)
        config = registry.recipe_config(args.name, args.seed, args.steps, args.robot)
        result = registry.TRAINERS[recipe.trainer].run(config, options)
        common.report_times(args.name, result)
        common.report_early_stop(args.name, result, config)
        return 0

    interrupted = ("run the same command again: finished stages are skipped and an "
                   "interrupted training resumes" if args.command == "reproduce" else
                   "continue from its last checkpoint, if it saved one, with --resume")
    return common.cli("recipes", go, interrupted=interrupted)


if __name__ == "__main__":
    sys.exit(main())
