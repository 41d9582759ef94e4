"""`make bench`: every benchmark in turn, each printing its table and writing its JSON.

    make bench                                   # all, CPU-sized (--quick where a bench has it)
    make bench ARGS="--only canvas,sac"          # a subset
    make bench ARGS="--full"                     # the full sizes, for a GPU
    make bench ARGS="--out experiments/results"  # replace the committed results

Each benchmark writes ``OUT/bench_<name>.json``; ``--out`` defaults to ``runs/bench``, so that a
run never overwrites the committed results unless told to.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

OUT = Path("runs/bench")
BENCHES = {"canvas": False, "sac": True, "mjx": True, "native": True, "rollout": True,
           "kinematics": False}
"""name (the module ``experiments.bench.<name>``) -> whether it has ``--quick``."""


def bench_argv(name: str, out: Path, full: bool) -> list[str]:
    """The arguments ``experiments.bench.<name>`` runs with."""
    quick = ["--quick"] if BENCHES[name] and not full else []
    return ["--out", str(out / f"bench_{name}.json"), *quick]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(BENCHES), help="comma-separated subset")
    ap.add_argument("--full", action="store_true", help="full sizes instead of --quick")
    ap.add_argument("--out", type=Path, default=OUT, help=f"folder of the JSON (default {OUT})")
    args = ap.parse_args(argv)
    names = args.only.split(",")
    unknown = sorted(set(names) - set(BENCHES))
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; choose from {sorted(BENCHES)}")
    for name in names:
        print(f"== {name} ==", flush=True)
        importlib.import_module(f"experiments.bench.{name}").main(
            bench_argv(name, args.out, args.full))


if __name__ == "__main__":
    main()
