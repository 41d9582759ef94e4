"""Helpers shared by the experiments scripts: timing jitted calls, describing the machine and
commit, writing JSON, and tables of seeds' mean and spread."""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jax
import numpy as np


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


def git_commit() -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes); ``DDHRL_COMMIT`` overrides
    it, for copies of the tree whose ``.git`` is stale or absent (the GPU ``device``)."""
    if os.environ.get("DDHRL_COMMIT"):
        return os.environ["DDHRL_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True,
            cwd=Path(__file__).resolve().parent,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
            text=True, cwd=Path(__file__).resolve().parent,
        ).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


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
