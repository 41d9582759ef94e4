"""End-to-end demo: ``python -m ddhrl.demo [--out DIR] [--seed S] [--data DIR]``.

Stage 1 (data): writes ``builtin_targets.png``, a grid of builtin target drawings, and, when the
shared data folder is present, ``shared_data.png`` with one row of drawings per format found
there. Prints the path of every file it writes. Exits 2 with one line on bad data.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ddhrl import data, viz

DEFAULT_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
SHARED_ROWS = (
    ("stroke-3 npz", "quickdraw/quickdraw_345cat_stroke3.npz"),
    ("simplified", "quickdraw/simplified"),
    ("raw ndjson", "quickdraw/raw"),
    ("bitmap npy", "quickdraw/bitmap"),
    ("unipen 0-9", "eval/unipen_digits.npz"),
    ("unipen A-Z", "eval/unipen_uppercase.npz"),
    ("omniglot", "eval/omniglot_stroke3.npz"),
    ("hershey", "eval/hershey_stroke3.npz"),
)
"""(row label, path under the data folder) of each format shown."""


def builtin_grid(out: Path, seed: int, rows: int = 6, cols: int = 10) -> Path:
    """Grid of the first ``rows * cols`` evenly spaced builtin training targets."""
    targets = data.load("builtin", limit=rows * cols, seed=seed)
    return viz.save_grid(
        targets.images, out / "builtin_targets.png", cols=cols, labels=targets.labels
    )


def shared_data_grid(out: Path, data_dir: Path, per_row: int = 10) -> Path | None:
    """One row of ``per_row`` drawings per format present under ``data_dir``; None if none is."""
    row_labels, images, labels = [], [], []
    for name, relative in SHARED_ROWS:
        if not (data_dir / relative).exists():
            continue
        drawings = data.load(str(data_dir / relative), limit=per_row)
        blank = per_row - len(drawings)
        images.append(
            np.concatenate([drawings.images, np.zeros((blank, *drawings.images.shape[1:]))])
        )
        names = drawings.labels if drawings.labels is not None else [""] * len(drawings)
        labels += [*names, *[""] * blank]
        row_labels.append(name)
    if not images:
        return None
    return viz.save_grid(
        np.stack(images), out / "shared_data.png", labels=labels, row_labels=row_labels
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ddhrl.demo", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", type=Path, default=Path("demo"), help="output folder (demo/)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the builtin targets")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="shared data folder")
    args = parser.parse_args(argv)
    try:
        print(f"wrote {builtin_grid(args.out, args.seed)}")
        shared = shared_data_grid(args.out, args.data)
    except data.DataError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 2
    print(f"wrote {shared}" if shared else f"no shared data at {args.data}; skipped its grid")
    return 0


if __name__ == "__main__":
    sys.exit(main())
