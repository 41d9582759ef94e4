"""Helpers shared by the experiments scripts: timing jitted calls, describing the machine and
commit, writing JSON, tables of seeds' mean and spread, and training curves read from runs' logs
at equal steps."""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from ddhrl.core.metrics import JSONL_FILE, read_metrics
from ddhrl.core.provenance import git_commit


def time_call(fn, *args, min_time: float = 0.5, min_reps: int = 3) -> float:
    """Seconds per call of an already-compiled ``fn(*args)``, blocking on its outputs."""
    jax.block_until_ready(fn(*args))  # warm-up (and compile, if the caller has not)
    reps, start = 0, time.perf_counter()
    while True:
        jax.block_until_ready(fn(*args))
        reps += 1
        elapsed = time.perf_counter() - start
        if reps >= min_reps and elapsed >= min_time:
            return elapsed / reps


def machine_info() -> dict:
    dev = jax.devices()[0]
    return {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', dev.platform)}",
        "n_devices": jax.device_count(),
        "cpu_cores": os.cpu_count(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "commit": git_commit(),
    }


def write_json(path: str | Path, payload: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(payload, indent=2) + "\n")
    return path


def print_table(rows: list[dict], columns: list[str]) -> None:
    widths = [max(len(c), *(len(_fmt(r[c])) for r in rows)) for c in columns]
    print("  ".join(c.rjust(w) for c, w in zip(columns, widths, strict=True)))
    for r in rows:
        print("  ".join(_fmt(r[c]).rjust(w) for c, w in zip(columns, widths, strict=True)))


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def seed_spread(rows: list[dict], columns) -> dict:
    """Per column, the mean and the spread (min, max) over ``rows`` (a recipe's seeds)."""
    return {k: {"mean": float(np.mean([r[k] for r in rows])),
                "min": float(np.min([r[k] for r in rows])),
                "max": float(np.max([r[k] for r in rows]))} for k in columns}


def measure_groups(specs: list[str], measure, columns) -> dict[str, dict]:
    """``{NAME: {"rows": [measure(RUN), ...], "summary": seed_spread(rows, columns)}}`` for
    each ``NAME=RUN[,RUN...]`` of ``specs`` (a script's repeated ``--group``), each group's
    means printed as it is done; a malformed spec is a ``ValueError``."""
    groups = {}
    for spec in specs:
        name, sep, runs = spec.partition("=")
        if not sep or not name or not runs:
            raise ValueError(f"--group {spec!r}: expected NAME=RUN[,RUN...]")
        rows = [measure(run) for run in runs.split(",")]
        groups[name] = {"rows": rows, "summary": seed_spread(rows, columns)}
        print(name, {k: round(groups[name]["summary"][k]["mean"], 3) for k in columns},
              flush=True)
    return groups


def seed_spread_table(groups: dict[str, dict], columns, label: str, fmt: str = ".3g") -> str:
    """Markdown table of ``groups`` (name -> ``{"rows", "summary"}``, the summary from
    ``seed_spread``): a line per group, each cell "mean (min-max)"."""
    lines = [f"| {label} | seeds | " + " | ".join(columns) + " |",
             "|---|---:|" + "---:|" * len(columns)]
    for name, group in groups.items():
        cells = [f"{s['mean']:{fmt}} ({s['min']:{fmt}}-{s['max']:{fmt}})"
                 for s in (group["summary"][k] for k in columns)]
        lines.append(f"| {name} | {len(group['rows'])} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def training_log(run_dir: Path) -> list[dict]:
    """The rows of ``metrics.jsonl`` in a trainer's directory or its parent (a run's ``best/``;
    a pair's Commander improved on the canvas alone); ``[]`` for an export."""
    for log_dir in (run_dir, run_dir.parent):
        if (log_dir / JSONL_FILE).is_file():
            return read_metrics(log_dir)
    return []


def logged_curve(run_dir: Path, key: str) -> dict[int, float]:
    """Step -> the value of ``key`` logged in ``training_log(run_dir)`` (``{}`` without one); a
    resumed run's repeated steps keep the last value."""
    return {int(r["step"]): float(r[key]) for r in training_log(run_dir) if key in r}


STEP_TOLERANCE = 0.02
"""How far (a fraction of the step) a run's logged step may lie from a column's step and still
fill its cell: a resumed run's evaluations fall a chunk or two off the base row's."""


def value_near(curve: dict[int, float], step: int) -> float | None:
    """The value logged at the step of ``curve`` nearest ``step``, None if none lies within
    ``STEP_TOLERANCE`` of it."""
    near = min(curve, key=lambda s: abs(s - step), default=None)
    return None if near is None or abs(near - step) > STEP_TOLERANCE * step else curve[near]


def curve_table(curves: dict[str, list[dict[int, float]]], label: str = "recipe") -> str:
    """Markdown: a line per recipe (headed ``label``), a column per step logged by every run of
    the first recipe (the base), each cell "mean (min-max)" over the recipe's runs at their
    nearest logged steps (``value_near``), "-" where one of them logged none near that step; ""
    without curves."""
    base = next(iter(curves.values()), [])
    steps = sorted(set.intersection(*(set(c) for c in base))) if base else []
    if not steps:
        return ""
    lines = [f"| {label} | runs | " + " | ".join(f"{s / 1e6:.2f}M" for s in steps) + " |",
             "|---|---:|" + "---:|" * len(steps)]
    for name, runs in curves.items():
        cells = []
        for step in steps:
            values = [v for v in (value_near(c, step) for c in runs) if v is not None]
            cells.append(f"{np.mean(values):.3f} ({min(values):.3f}-{max(values):.3f})"
                         if len(values) == len(runs) else "-")
        lines.append(f"| {name} | {len(runs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
