"""Train the Stroker (paper §III-D, §IV-A): SAC on an arm reaching the Commander's strokes.

    python -m ddhrl.cli.train_stroker [--preset paper|residual|tiny] [--robot ur5e|panda]
        [--mode physics|kinematic] [--steps N] [--envs N] [--seed S]
        [--out DIR (default runs/<preset>)] [--resume]

``--robot`` picks the arm (``ddhrl.stroker.arms``; default the preset's, the UR5e): any preset
trains any arm, the observation and action sized by its joints.

Writes under ``<out>/stroker/``: orbax checkpoints + ``config.json``, ``metrics.jsonl`` /
``metrics.csv`` / ``tb/``, and ``best/`` (the best-validated actor). The training itself, its
presets and evaluations are ``ddhrl.stroker.train``.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("train_stroker")

import argparse
import dataclasses
import json
import sys

from ddhrl.cli import common
from ddhrl.sac import driver
from ddhrl.stroker.config import PRESETS, StrokerTrainConfig
from ddhrl.stroker.train import run


def build_config(args: argparse.Namespace) -> StrokerTrainConfig:
    config = common.apply_common_arguments(PRESETS[args.preset], args)
    env = {"mode": args.mode, "robot": args.robot}
    return dataclasses.replace(config, env=dataclasses.replace(
        config.env, **{k: v for k, v in env.items() if v is not None}))


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    common.add_common_arguments(ap, PRESETS)
    ap.add_argument("--mode", choices=("physics", "kinematic"), help="training simulation")
    common.add_robot_argument(ap, "the arm that learns to stroke (default: the preset's)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)

    def go() -> int:
        config, options = build_config(args), common.run_options(args)
        result = run(config, options)
        common.report_times("train_stroker", result)
        common.report_early_stop("train_stroker", result, config)
        tip = result.metrics.get("eval/tip_error_mm", float("nan"))
        print(f"train_stroker: eval/tip_error_mm {tip:.3f}; run in {options.out / 'stroker'}")
        about = options.out / "stroker" / driver.BEST / "about.json"
        if about.is_file():
            best = json.loads(about.read_text())
            print(f"train_stroker: best {best['metric']} {best['value']:.3f} at step "
                  f"{best['step']}: {about.parent}")
        return 0

    return common.cli("train_stroker", go)


if __name__ == "__main__":
    sys.exit(main())
