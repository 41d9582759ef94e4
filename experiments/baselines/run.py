"""Commander baselines table: rel-L2, blurred rel-L2, chamfer distance (``ddhrl.core.quality``) and
time per sketch of random and greedy search.

    python -m experiments.baselines.run --targets builtin --limit 100 --out results.json
        [--ckpt RUN_OR_pretrained [--refine N]] [--floor]

Each method sketches every target once (jitted, vmapped ``--batch-size`` targets at a time);
the time per sketch is one compiled call over all targets divided by their number. With
``--ckpt`` a trained Commander (deterministic policy, imaginary canvas) is a row too, and every
method plays that Commander's env settings (e.g. its pen start); ``--refine N`` adds the
Commander's plans refined by N gradient steps (``ddhrl.commander.refine``, as ``ddhrl.eval
--refine``); ``--floor`` adds the floor (``experiments.baselines.floor``).
"""

from __future__ import annotations

import argparse
import functools
import sys
import time

import jax
import numpy as np

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.commander.config import default_config
from ddhrl.commander.env import CommanderEnv, play_episode
from ddhrl.core import quality
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.deploy import policy
from experiments.baselines import SketchFn, sketch_targets
from experiments.baselines.floor import floor_sketch, play_actions
from experiments.baselines.greedy import greedy_sketch
from experiments.baselines.random_policy import random_sketch
from experiments.common import machine_info, print_table, write_json

COLUMNS = ["method", "rel_l2", "rel_l2_std", "rel_l2_blur", "chamfer_px", "ms_per_sketch",
           "targets"]


def load_targets(spec: str, limit: int, size: int) -> np.ndarray:
    """``limit`` target images ``(N, size, size)`` of the ``ddhrl.data`` spec (spread over it)."""
    return data.load(spec, size=size, limit=limit).images


def methods(env: CommanderEnv, candidates: list[int]) -> dict[str, SketchFn]:
    table = {"random": functools.partial(random_sketch, env)}
    for k in candidates:
        table[f"greedy-{k}"] = functools.partial(greedy_sketch, env, num_candidates=k)
    return table


def refined_sketch(env: CommanderEnv, commander, config: refine.RefineConfig, target, key):
    """The Commander's plan on ``target``, refined, replayed through ``env``."""
    del key
    _, actions = play_episode(env, commander.networks.actor, commander.actor_params, target)
    pen = env.reset_to(target).pipeline_state.pen
    return play_actions(env, target, refine.refine_plan(env.config, config, target, pen, actions))


def evaluate(
    env: CommanderEnv, candidates: list[int], seed: int, batch_size: int, commander=None,
    refine_steps: int = 0, floor: bool = False,
) -> list[dict]:
    """One row per method: the means of ``quality.KEYS`` over ``env.targets``, the std of
    rel-L2 and the time per sketch."""
    targets, key = env.targets, jax.random.key(seed)
    n = int(targets.shape[0])
    rows = []
    table = methods(env, candidates)
    if commander is not None:
        table["commander"] = lambda target, key: play_episode(
            env, commander.networks.actor, commander.actor_params, target)[0]
    if commander is not None and refine_steps:
        table[f"commander+refine-{refine_steps}"] = functools.partial(
            refined_sketch, env, commander, refine.RefineConfig(steps=refine_steps))
    if floor:
        table["floor"] = functools.partial(floor_sketch, env, commander=commander)
    for name, sketch in table.items():
        run = functools.partial(sketch_targets, sketch, batch_size=min(batch_size, n))
        compiled = jax.jit(run).lower(targets, key).compile()
        start = time.perf_counter()
        final = jax.block_until_ready(compiled(targets, key))
        elapsed = time.perf_counter() - start
        scores = jax.device_get(quality.sketch_quality(final.pipeline_state.canvas, targets))
        rows.append({
            "method": name,
            **{k: float(v.mean()) for k, v in scores.items()},
            "rel_l2_std": float(scores["rel_l2"].std()),
            "ms_per_sketch": 1000.0 * elapsed / n,
            "targets": n,
        })
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", required=True, help="ddhrl.data spec of the target images")
    ap.add_argument("--limit", type=int, default=100,
                    help="use N targets, evenly spaced through the data set")
    ap.add_argument("--out", default=None, help="write rows + machine info to this JSON file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--candidates", type=int, nargs="+", default=[64, 256],
                    help="greedy search sizes K")
    ap.add_argument("--batch-size", type=int, default=32, help="targets vmapped at a time")
    ap.add_argument("--ckpt", help="a trained Commander's run dir (with commander/) or pretrained")
    ap.add_argument("--refine", type=int, default=0, metavar="N",
                    help="with --ckpt: also the Commander's plans refined by N gradient steps")
    ap.add_argument("--floor", action="store_true",
                    help="also the floor: the best refined start (greedy, the Commander)")
    args = ap.parse_args(argv)
    if args.limit < 1 or args.batch_size < 1 or min(args.candidates) < 1:
        print("baselines: --limit, --batch-size and --candidates must be >= 1", file=sys.stderr)
        return 2
    if args.refine < 0 or (args.refine and not args.ckpt):
        print("baselines: --refine needs --ckpt and N >= 0", file=sys.stderr)
        return 2
    commander = None
    config = default_config()
    if args.ckpt:
        try:
            commander = policy.load_commander(policy.resolve_checkpoint(args.ckpt) / "commander")
        except CheckpointError as err:
            print(f"baselines: {err}", file=sys.stderr)
            return 2
        config = commander.config.env
    try:
        env = CommanderEnv(load_targets(args.targets, args.limit, config.size), config)
    except (ValueError, OSError) as err:  # DataError is a ValueError
        print(f"baselines: bad --targets {args.targets!r}: {err}", file=sys.stderr)
        return 2
    rows = evaluate(env, args.candidates, args.seed, args.batch_size, commander, args.refine,
                    args.floor)
    print_table(rows, COLUMNS)
    if args.out:
        info = machine_info()
        command = ["python -m experiments.baselines.run", *(sys.argv[1:] if argv is None else argv)]
        write_json(args.out, {**info, "command": " ".join(command), "targets": args.targets,
                              "limit": args.limit, "seed": args.seed, "ckpt": args.ckpt,
                              "refine": args.refine, "rows": rows})
        print(f"wrote {args.out} ({info['device']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
