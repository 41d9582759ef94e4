"""Summarise a ``jax.profiler`` trace: where a traced stretch's time went, thread by thread.

    python -m ddhrl.cli.recipes train ego --out runs/prof --steps 600000 --trace runs/prof/trace
    python -m experiments.bench.profile runs/prof/trace --top 12 --out profile_ego.json

A trace (``--trace`` on the trainers: their second training chunk, the first after
compilation) holds, per process (``/host:CPU``, ``/device:GPU:0``...) and thread (the Python
thread, XLA's client threads, a GPU's streams and its "XLA Ops" line...), complete events with
a start and a duration. For each thread this reports its events' count and total duration,
that total's share of the traced span (a GPU stream's share is how busy the GPU kept it;
a count of thousands of short kernels is launch-bound work), and its ``--top`` events by total
duration. Events nest (a Python call holds the XLA calls it made), so shares within a thread
may add up to more than 100%; compare threads, not sums. The JSON keeps the trace's path and
the machine; ``--out`` is rewritten whole.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import sys
from pathlib import Path

from experiments.common import machine_info, write_json


def trace_files(trace_dir: Path) -> list[Path]:
    """The newest profiling session's ``*.trace.json.gz`` files under ``trace_dir`` (one per
    host)."""
    sessions = sorted(p for p in trace_dir.glob("plugins/profile/*") if p.is_dir())
    if not sessions:
        raise FileNotFoundError(f"{trace_dir}: no jax.profiler trace (plugins/profile/*/)")
    files = sorted(sessions[-1].glob("*.trace.json.gz"))
    if not files:
        raise FileNotFoundError(f"{sessions[-1]}: no *.trace.json.gz in the trace session")
    return files


def summarise(events: list[dict], top: int = 10) -> dict:
    """The per-thread summary of a trace's ``traceEvents`` (Chrome trace format)."""
    processes, threads = {}, {}
    for e in events:
        if e.get("ph") == "M" and e.get("name") == "process_name":
            processes[e["pid"]] = e["args"]["name"]
        elif e.get("ph") == "M" and e.get("name") == "thread_name":
            threads[(e["pid"], e["tid"])] = e["args"]["name"]
    complete = [e for e in events if e.get("ph") == "X" and "dur" in e]
    if not complete:
        raise ValueError("the trace holds no complete events")
    start = min(e["ts"] for e in complete)
    span_us = max(e["ts"] + e["dur"] for e in complete) - start
    by_thread: dict = collections.defaultdict(lambda: collections.defaultdict(lambda: [0, 0.0]))
    for e in complete:
        entry = by_thread[(e["pid"], e["tid"])][e["name"]]
        entry[0] += 1
        entry[1] += e["dur"]
    rows = []
    for (pid, tid), names in by_thread.items():
        total = sum(d for _, d in names.values())
        ranked = sorted(names.items(), key=lambda item: -item[1][1])[:top]
        rows.append({
            "process": processes.get(pid, str(pid)), "thread": threads.get((pid, tid), str(tid)),
            "events": sum(n for n, _ in names.values()), "total_ms": total / 1e3,
            "share_of_span": total / span_us if span_us else 0.0,
            "top": [{"name": name, "count": n, "total_ms": d / 1e3,
                     "share_of_span": d / span_us if span_us else 0.0}
                    for name, (n, d) in ranked],
        })
    rows.sort(key=lambda r: -r["total_ms"])
    return {"span_ms": span_us / 1e3, "threads": rows}


def read_events(path: Path) -> list[dict]:
    with gzip.open(path, "rt") as f:
        trace = json.load(f)
    return trace["traceEvents"] if isinstance(trace, dict) else trace


def table(summary: dict, top_threads: int = 6) -> list[str]:
    lines = [f"traced span {summary['span_ms']:.1f} ms", "",
             "| process | thread | events | total ms | share of span | top events (ms) |",
             "|---|---|---:|---:|---:|---|"]
    for row in summary["threads"][:top_threads]:
        tops = "; ".join(f"{t['name'][:40]} {t['total_ms']:.1f}" for t in row["top"][:3])
        lines.append(f"| {row['process']} | {row['thread'][:40]} | {row['events']} | "
                     f"{row['total_ms']:.1f} | {row['share_of_span']:.0%} | {tops} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench.profile",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("trace_dir", type=Path, help="the folder given to --trace")
    ap.add_argument("--top", type=int, default=10, help="events kept a thread (default 10)")
    ap.add_argument("--out", type=Path, help="write the summary here as JSON")
    args = ap.parse_args(argv)
    try:
        files = trace_files(args.trace_dir)
        summaries = {str(f): summarise(read_events(f), args.top) for f in files}
    except (OSError, ValueError, KeyError) as e:
        print(f"profile: {e}", file=sys.stderr)
        return 2
    for path, summary in summaries.items():
        print(path)
        print("\n".join(table(summary)))
    if args.out is not None:
        write_json(args.out, {"machine": machine_info(), "traces": summaries,
                              "command": "python -m experiments.bench.profile "
                                         + " ".join(argv if argv is not None else sys.argv[1:])})
    return 0


if __name__ == "__main__":
    sys.exit(main())
