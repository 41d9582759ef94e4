"""The deployment's throughput: one batch of targets through the composed rollout, timed R times.

    python -m experiments.bench.rollout --ckpt pretrained --targets data:eval/unipen_digits.npz \
        --limit 1024 --setting 40:0.005:implicitfast:fixed --setting kinematic --repeats 5 \
        --out experiments/results/bench_rollout.json
    python -m experiments.bench.rollout --quick --out /tmp/bench_rollout.json   # CPU smoke run

Each ``--setting`` is ``kinematic`` (forward kinematics: the rollout without its physics) or
``N[:TIMESTEP[:INTEGRATOR[:LOOP[:UNROLL]]]]``, ``ddhrl.eval``'s ``--substeps``, ``--timestep``,
``--integrator`` and ``--solver-loop`` (e.g. ``40:0.005:implicitfast:fixed``; ``100``: the
Stroker's physics) and the physics steps a turn of the substep loop
(``ddhrl.stroker.config.PhysicsOptions.substep_unroll``, e.g. ``40:0.005:implicitfast:fixed:4``),
simulated by MJX where JAX has a GPU (native MuJoCo elsewhere, as ``ddhrl.eval``). For each,
the rollout is compiled once for the whole batch, then run ``--repeats`` times after one untimed
run (``ddhrl.deploy.deployer.Deployer.sketch``: the host copy of the sketches included): sketches/s
of every repeat, their median, and the sketches' rel-L2 and stops (``ddhrl.deploy.deployer``'s
measures), so that a faster setting is read next to what it costs. ``ddhrl.eval`` times a single
run, which on a GPU varies from call to call. ``XLA_FLAGS`` is recorded (set it in the environment:
it is read once, when JAX starts). The JSON is rewritten after every setting, so a run cut short
keeps what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
from pathlib import Path

import numpy as np

from ddhrl import data
from ddhrl.cli import common
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from experiments.common import machine_info, print_table, write_json

DRAWN = ("rel_l2_imaginary", "rel_l2_real", "stopped")
"""The ``ddhrl.deploy.deployer`` measures kept beside each setting's speed."""
QUICK = {"limit": 4, "repeats": 2, "strokes": 3, "settings": ("2", "kinematic")}


def parse_setting(text: str) -> rollout.RolloutConfig:
    """``kinematic`` or ``N[:TIMESTEP[:INTEGRATOR[:LOOP[:UNROLL]]]]`` as the rollout's physics."""
    if text == "kinematic":
        return rollout.RolloutConfig(sim="kinematic")
    fields = text.split(":")
    if len(fields) > 5 or not fields[0].isdigit() or (len(fields) == 5
                                                       and not fields[4].isdigit()):
        raise ValueError(f"--setting must be 'kinematic' or "
                         f"N[:TIMESTEP[:INTEGRATOR[:LOOP[:UNROLL]]]], got {text!r}")
    substeps, timestep, integrator, loop, unroll = [*fields, None, None, None, None][:5]
    try:
        timestep = float(timestep) if timestep else None
    except ValueError:
        raise ValueError(f"--setting {text!r}: the timestep {timestep!r} is not a number") from None
    physics = {"timestep": timestep, "integrator": integrator or None,
               "solver_loop": loop or None, "substep_unroll": int(unroll) if unroll else None}
    return rollout.RolloutConfig(n_substeps=int(substeps),
                                 physics={k: v for k, v in physics.items() if v is not None})


def measure(pair: policy.Pair, targets: np.ndarray, config: rollout.RolloutConfig,
            repeats: int) -> dict:
    """One setting: the seconds of every repeat of the whole batch after an untimed one (the
    first run after compiling also allocates, and on the host loads what native MuJoCo needs),
    and what it drew."""
    deployer = deploy.Deployer(pair, config)
    setting = deployer.deployment.setting()
    sim = deployer.config.sim
    deployer.sketch(targets, setting, batch=len(targets))
    seconds, sketches = [], None
    for _ in range(repeats):
        sketches, s = deployer.sketch(targets, setting, batch=len(targets))
        seconds.append(s)
    rates = [len(targets) / s for s in seconds]
    drawn = deploy.summarise(deploy.per_target_metrics(targets, sketches),
                             np.asarray(sketches.executed))
    return {
        "sim": sim,
        "sketches_per_s": rates,
        "median_sketches_per_s": statistics.median(rates),
        **{k: drawn[k] for k in DRAWN},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.rollout",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", type=Path, default=Path("pretrained"))
    common.add_robot_argument(ap, "the pair's Stroker of this arm (ddhrl.eval's --robot)")
    ap.add_argument("--targets", default="builtin:test")
    ap.add_argument("--limit", type=int, default=1024, help="targets: the batch")
    ap.add_argument("--setting", action="append", dest="settings", metavar="SETTING")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--strokes", type=int, help="Commander steps (default: its episode length)")
    ap.add_argument("--quick", action="store_true", help="a CPU smoke run: " + str(QUICK))
    ap.add_argument("--out", type=Path, default=Path("runs/bench/bench_rollout.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.limit, args.repeats, args.strokes = QUICK["limit"], QUICK["repeats"], QUICK["strokes"]
        args.settings = args.settings or list(QUICK["settings"])
    given = sys.argv[1:] if argv is None else argv
    return common.cli("bench_rollout", lambda: run(args, given),
                        interrupted="no result written")


def run(args: argparse.Namespace, given: list[str]) -> int:
    settings = args.settings or ["100"]
    if args.repeats < 1 or args.limit < 1:
        raise ValueError("--repeats and --limit must be >= 1")
    configs = [parse_setting(s) for s in settings]
    pair = policy.load_pair(args.ckpt, args.robot)
    targets = data.load(args.targets, size=pair.commander.config.env.size,
                        limit=args.limit).images
    payload = {"command": "python -m experiments.bench.rollout " + " ".join(given),
               "machine": machine_info(), "xla_flags": os.environ.get("XLA_FLAGS", ""),
               "ckpt": str(args.ckpt), "robot": args.robot, "targets": args.targets,
               "n_targets": len(targets), "repeats": args.repeats, "results": []}
    for text, config in zip(settings, configs, strict=True):
        if args.strokes:
            config = dataclasses.replace(config, strokes=args.strokes)
        row = {"setting": text, **measure(pair, targets, config, args.repeats)}
        payload["results"].append(row)
        write_json(args.out, payload)
        print(f"bench_rollout: {text}: median {row['median_sketches_per_s']:.0f} sketches/s",
              flush=True)
    print_table([{**r, "sketches_per_s": f"{min(r['sketches_per_s']):.0f}-"
                  f"{max(r['sketches_per_s']):.0f}"} for r in payload["results"]],
                ["setting", "median_sketches_per_s", "sketches_per_s", *DRAWN])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
