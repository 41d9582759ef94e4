"""The policy alone, for distilled Commanders (``experiments.distill``) against the one they
started from: every ``ddhrl.quality`` measure on each target set, mean and spread over seeds.

    python -m experiments.distill_eval --group distilled=runs/distill_s0,runs/distill_s1 \
        --group start=pretrained --targets SPEC... --limit 256 --out RESULTS.json

Writes ``RESULTS.json`` (one row per run and target set, the command, machine and commit) and
the generated ``RESULTS.md`` beside it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ddhrl import data, policy, quality
from ddhrl.checkpoint import CheckpointError
from ddhrl.commander import make_sketcher
from ddhrl.envs.commander import CommanderEnv
from experiments.common import machine_info, seed_spread, seed_spread_table, write_json

COLUMNS = tuple(quality.KEYS)


def evaluate(run: str, targets: np.ndarray) -> dict[str, float]:
    """Means of ``ddhrl.quality``'s measures of ``run``'s Commander, one deterministic
    episode per target."""
    commander = policy.load_commander(policy.resolve_checkpoint(run) / policy.COMMANDER)
    env = CommanderEnv(targets, commander.config.env)
    _, scores = make_sketcher(env, commander.networks.actor)(commander.actor_params,
                                                             jnp.asarray(targets))
    return {k: float(np.mean(scores[k])) for k in COLUMNS}


def report(payload: dict) -> str:
    """Markdown: per target set, a line per group, "mean (min-max)" over its runs."""
    parts = [f"Generated from `{payload['out_name']}` beside this file by "
             f"`python -m experiments.distill_eval` ({payload['device']}, commit "
             f"{payload['commit']}). The policy alone on {payload['limit']} targets "
             "of each set (evenly spaced through it), one deterministic episode each.", ""]
    for spec in payload["targets"]:
        groups = {}
        for name in payload["groups"]:
            rows = [r for r in payload["rows"] if r["group"] == name and r["targets"] == spec]
            groups[name] = {"rows": rows, "summary": seed_spread(rows, COLUMNS)}
        parts += [f"### {spec}", "", seed_spread_table(groups, COLUMNS, "policy", ".3f")]
    return "\n".join(parts + [f"    {payload['command']}", ""])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--group", action="append", required=True, metavar="NAME=RUN,RUN",
                    help="a row: runs (pairs --ckpt takes) whose Commanders are its seeds")
    ap.add_argument("--targets", nargs="+", required=True, help="ddhrl.data specs")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    try:
        if not all("=" in g for g in args.group):
            raise ValueError("each --group is NAME=RUN[,RUN...]")
        groups = {name: runs.split(",") for name, runs in
                  (g.split("=", 1) for g in args.group)}
        sets = {spec: data.load(spec, limit=args.limit).images for spec in args.targets}
        rows = [{"group": name, "run": run, "targets": spec, **evaluate(run, images)}
                for name, runs in groups.items() for run in runs
                for spec, images in sets.items()]
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    command = "python -m experiments.distill_eval " + " ".join(
        sys.argv[1:] if argv is None else argv)
    payload = {**machine_info(), "command": command, "limit": args.limit,
               "targets": list(sets), "groups": list(groups), "rows": rows,
               "out_name": args.out.name}
    write_json(args.out, payload)
    args.out.with_suffix(".md").write_text(report(payload))
    print(report(payload))
    return 0


if __name__ == "__main__":
    sys.exit(main())
