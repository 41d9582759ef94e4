"""`make bench`: every benchmark in turn, each printing its table and writing its JSON.

    make bench                      # all, CPU-sized defaults
    make bench ARGS="--only canvas" # one of them
"""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "canvas": ("experiments.bench_canvas", []),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(BENCHES), help="comma-separated subset")
    args = ap.parse_args(argv)
    for name in args.only.split(","):
        if name not in BENCHES:
            raise SystemExit(f"bench: unknown benchmark {name!r}; choose from {sorted(BENCHES)}")
        module, bench_args = BENCHES[name]
        print(f"== {name} ==")
        importlib.import_module(module).main(bench_args)


if __name__ == "__main__":
    main()
