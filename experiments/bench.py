"""`make bench`: every benchmark in turn, each printing its table and writing its JSON.

    make bench                           # all, CPU-sized (--quick where a bench has it)
    make bench ARGS="--only canvas,sac"  # a subset
    make bench ARGS="--full"             # the full sizes, for a GPU
"""

from __future__ import annotations

import argparse
import importlib

RESULTS = "experiments/results"
# name -> (module, arguments, whether it has --quick)
BENCHES = {
    "canvas": ("experiments.bench_canvas", ["--out", f"{RESULTS}/bench_canvas.json"], False),
    "sac": ("experiments.bench_sac", ["--out", f"{RESULTS}/bench_sac.json"], True),
    "mjx": ("experiments.bench_mjx", ["--out", f"{RESULTS}/bench_mjx.json"], True),
    "native": ("experiments.bench_native", ["--out", f"{RESULTS}/bench_native.json"], True),
    "rollout": ("experiments.bench_rollout", ["--out", f"{RESULTS}/bench_rollout.json"], True),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(BENCHES), help="comma-separated subset")
    ap.add_argument("--full", action="store_true", help="full sizes instead of --quick")
    args = ap.parse_args(argv)
    names = args.only.split(",")
    unknown = sorted(set(names) - set(BENCHES))
    if unknown:
        raise SystemExit(f"bench: unknown benchmark(s) {unknown}; choose from {sorted(BENCHES)}")
    for name in names:
        module, bench_args, has_quick = BENCHES[name]
        quick = ["--quick"] if has_quick and not args.full else []
        print(f"== {name} ==", flush=True)
        importlib.import_module(module).main(bench_args + quick)


if __name__ == "__main__":
    main()
