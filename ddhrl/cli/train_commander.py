"""Train the Commander (paper §III-C, §IV-A): SAC on the imaginary canvas with the SN-GAN reward.

    python -m ddhrl.cli.train_commander [--preset paper|ego|tiny] [--data SPEC] [--eval-data SPEC]
        [--steps N] [--envs N] [--seed S] [--out DIR (default runs/<preset>)]
        [--reward discriminator|l2] [--reward-params polyak|online] [--resume]

Writes under ``<out>/commander/``: orbax checkpoints (full SAC state with the discriminator,
plus ``config.json``), ``metrics.jsonl`` / ``metrics.csv`` / ``tb/``, and at every evaluation
``sketches_<step>.png`` (rows: target | sketch) on held-out targets. The training itself, its
presets and evaluation are ``ddhrl.commander.train``.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("train_commander")

import argparse
import dataclasses
import sys
import textwrap

from ddhrl.cli import common
from ddhrl.commander.config import PRESETS, REWARDS, CommanderTrainConfig
from ddhrl.commander.train import run

PRESET_NOTES = {
    "paper": "the paper's recipe: the SN-GAN reward, a CNN, Quick, Draw! targets (GPU-sized)",
    "ego": "the shipped Commander's recipe: the L2 reward and the ego encoder (GPU-sized)",
    "tiny": "a check that training runs, minutes on a CPU: too short to learn to sketch, its "
            "sketches end worse than a blank page (eval/rel_l2 above 1, a blank page's)",
}
"""What each preset is for, in ``--help`` and the trainer's final line."""


def final_line(preset: str, rel_l2: float, run_dir) -> str:
    """The trainer's last line: the run's evaluation and where it is, and for ``tiny`` what
    to expect of it."""
    line = f"train_commander: eval/rel_l2 {rel_l2:.4f}; run in {run_dir}"
    return line + (f" ({PRESET_NOTES['tiny']})" if preset == "tiny" else "")


def build_config(args: argparse.Namespace) -> CommanderTrainConfig:
    config = common.apply_common_arguments(PRESETS[args.preset], args)
    overrides = {k: getattr(args, k) for k in ("data", "eval_data", "reward") if getattr(args, k)}
    if args.reward_params is not None:
        overrides["discriminator"] = dataclasses.replace(
            config.discriminator, reward_params=args.reward_params
        )
    return dataclasses.replace(config, **overrides)


def parse_args(argv=None) -> argparse.Namespace:
    presets = "\n".join(textwrap.fill(f"{name}: {PRESET_NOTES[name]}", 78, initial_indent="  ",
                                       subsequent_indent="    ") for name in sorted(PRESETS))
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=f"presets (--preset):\n{presets}")
    common.add_common_arguments(ap, PRESETS)
    ap.add_argument("--data", help="training targets (ddhrl.data.load spec)")
    ap.add_argument("--eval-data", dest="eval_data", help="held-out targets")
    ap.add_argument("--reward", choices=REWARDS)
    ap.add_argument("--reward-params", dest="reward_params", choices=("polyak", "online"))
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)

    def go() -> int:
        config, options = build_config(args), common.run_options(args)
        result = run(config, options)
        common.report_times("train_commander", result)
        common.report_early_stop("train_commander", result, config)
        rel = result.metrics.get("eval/rel_l2", float("nan"))
        print(final_line(args.preset, rel, options.out / "commander"))
        return 0

    return common.cli("train_commander", go)


if __name__ == "__main__":
    sys.exit(main())
