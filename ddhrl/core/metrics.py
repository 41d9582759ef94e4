"""Metrics to disk (JSONL + CSV + TensorBoard) and a progress bar, for every trainer.

``MetricsLogger(out_dir, total_steps)`` is a ``progress_fn(step, metrics)``: each call
appends one JSON line to ``metrics.jsonl``, one row to ``metrics.csv`` (columns are the union
of keys seen so far; the file is rewritten when a new key appears), one scalar per key to
TensorBoard under ``tb/``, and advances a tqdm bar that shows steps/s, ETA and the
``show`` metrics. On resume, pass ``start_step`` (the restored step): rows after it
(written by the run that crashed after its last checkpoint) are dropped so the files
describe one clean run, and ``training/walltime`` continues from the last kept row; a fresh
run (``start_step=0``) starts the files afresh.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from tensorboardX import SummaryWriter
from tqdm import tqdm

JSONL_FILE = "metrics.jsonl"
CSV_FILE = "metrics.csv"
TB_DIR = "tb"
WALLTIME = "training/walltime"
"""Seconds in the training chunks; cumulative over resumes (``start_step`` > 0)."""
DEFAULT_SHOW = ("eval/episode_reward", "training/episode_reward", "training/critic_loss")


def _json_line(row: Mapping[str, float]) -> str:
    """One strict-JSON line: a non-finite value (an evaluation with nothing to measure) is
    written as null, and read back as NaN."""
    return json.dumps({k: v if math.isfinite(v) else None for k, v in row.items()}) + "\n"


def _read_rows(path: Path, up_to_step: float = math.inf) -> list[dict]:
    if not path.exists():
        return []
    rows = [{k: math.nan if v is None else v for k, v in json.loads(line).items()}
            for line in path.read_text().splitlines() if line.strip()]
    return [row for row in rows if row["step"] <= up_to_step]


def read_metrics(run_dir: str | Path) -> list[dict]:
    """The rows a ``MetricsLogger`` wrote into ``run_dir`` (one dict per log call)."""
    path = Path(run_dir) / JSONL_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {JSONL_FILE} in {run_dir}")
    return _read_rows(path)


class MetricsLogger:
    """Writes metrics under ``out_dir``; usable as ``progress_fn`` and as a context manager."""

    def __init__(
        self,
        out_dir: str | os.PathLike,
        total_steps: int | None = None,
        *,
        start_step: int = 0,
        show: Sequence[str] = DEFAULT_SHOW,
        progress: bool = True,
    ):
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._jsonl = self.out_dir / JSONL_FILE
        self._csv = self.out_dir / CSV_FILE
        self._tb = None
        self._show = tuple(show)
        self._bar = tqdm(
            total=total_steps, initial=start_step, unit="step", unit_scale=True,
            dynamic_ncols=True, disable=not progress,
        )
        self.rewind(start_step)

    def rewind(self, step: int) -> None:
        """Continue from ``step``: rows after it are dropped from every file (a resume from
        a checkpoint older than the last logged row, e.g. after an unreadable one)."""
        # A fresh run (step 0) keeps nothing: not even an earlier run's step-0 evaluation.
        self._rows = _read_rows(self._jsonl, step) if step > 0 else []
        # A resumed run's clock continues from where the kept rows left it.
        self._walltime_offset = next(
            (row[WALLTIME] for row in reversed(self._rows) if WALLTIME in row), 0.0)
        self._columns: list[str] = []
        for row in self._rows:
            self._add_columns(row)
        self._rewrite()
        if self._tb is not None:
            self._tb.close()
        self._tb = SummaryWriter(str(self.out_dir / TB_DIR), purge_step=step or None)
        self._step = step
        self._bar.n = step

    def _add_columns(self, row: Mapping) -> bool:
        new = [k for k in row if k not in self._columns]
        self._columns += new
        return bool(new)

    def _rewrite(self) -> None:
        self._jsonl.write_text("".join(_json_line(row) for row in self._rows))
        with self._csv.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=self._columns)
            writer.writeheader()
            writer.writerows(self._rows)

    def __call__(self, step: int, metrics: Mapping[str, float]) -> None:
        self.log(step, metrics)

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        row = {"step": int(step), **{k: float(v) for k, v in metrics.items()}}
        if WALLTIME in row:
            row[WALLTIME] += self._walltime_offset
        self._rows.append(row)
        with self._jsonl.open("a") as f:
            f.write(_json_line(row))
        if self._add_columns(row):
            self._rewrite()
        else:
            with self._csv.open("a", newline="") as f:
                csv.DictWriter(f, fieldnames=self._columns).writerow(row)
        for key, value in row.items():
            if key != "step" and math.isfinite(value):
                self._tb.add_scalar(key, value, int(step))
        shown = {k: f"{row[k]:.4g}" for k in self._show if k in row}
        if shown:
            self._bar.set_postfix(shown, refresh=False)
        self._bar.update(max(0, int(step) - self._step))
        self._step = int(step)

    def close(self) -> None:
        self._bar.close()
        self._tb.close()

    def __enter__(self) -> MetricsLogger:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
