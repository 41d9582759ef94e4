"""The README's picture of tiled sketches: one photo and one line drawing sketched by a
Commander at ``K = 1`` (the plain 42 px sketch) and ``K = 4`` (168 px: 4 x 4 tiles and the seam
pass, ``ddhrl.commander.tiles``), on the imaginary canvas, as one figure.

    python -m experiments.paper.tile_pictures --ckpt pretrained \\
        --out experiments/results/tiles_pictures.png

The photo (default) is matplotlib's sample ``grace_hopper.jpg`` (``mpl-data/sample_data/``,
found through the installed matplotlib; not copied into the repository): Grace Hopper's
official portrait, a US Navy photograph, in the public domain as a work of the US federal
government. It is prepared as ``python -m ddhrl.eval --targets PHOTO --tiles K --edges
--contrast P`` prepares it (``ddhrl.data.preprocess``: grey, contrast stretch, edge map,
fitted to 42K px). The line drawing (default) is one Hershey glyph of the data root's
``eval/hershey_stroke3.npz`` (``--line-limit`` targets evenly spaced through the file as
``ddhrl.data.load(limit=)`` picks them, the ``--line-index``-th of them), rendered from its
strokes at 42K px as ``experiments.paper.tiles`` renders its targets.

Writes the figure (rows: photo, line drawing; columns: the prepared target at 168 px, the
``K = 1`` sketch (its 42 px pixels enlarged), the ``K = 4`` sketch, each cell 252 px, grey PNG)
and, beside it, ``<name>.json``: the command, commit and device (``machine_info``), the
inputs and preprocessing, and each sketch's rel-L2, blurred rel-L2, chamfer (mm on the 210 mm
sheet), strokes and tiles drawn as ``tiles.evaluate`` reports them. Each sketch is scored
against its target at its own size, 42K px (``K = 1``'s against the 42 px target, not the one
pictured), so its chamfer in mm compares across ``K`` and its rel-L2 compares a finer target.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from ddhrl import data
from ddhrl.commander import tiles
from ddhrl.core import viz
from ddhrl.data import preprocess
from ddhrl.deploy import policy
from experiments.common import machine_info, write_json

LINE = "data:eval/hershey_stroke3.npz"
CELL = 252
"""Pixels a side of each picture in the figure: 42 px x 6, 168 px x 1.5."""
SAMPLE = {"source": "matplotlib's mpl-data/sample_data/grace_hopper.jpg",
          "licence": "public domain: a US Navy photograph, a work of the US federal government"}
"""The JSON's note on the default photo."""
KEYS = ("rel_l2", "rel_l2_blur", "chamfer_mm", "strokes", "tiles_drawn")


def default_photo() -> Path:
    """matplotlib's public-domain sample photo of Grace Hopper (module docstring)."""
    import matplotlib

    return Path(matplotlib.get_data_path()) / "sample_data" / "grace_hopper.jpg"


def matplotlib_version() -> str:
    import matplotlib

    return matplotlib.__version__


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.tile_pictures",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--photo", type=Path, help="default: matplotlib's grace_hopper.jpg")
    ap.add_argument("--contrast", type=float, default=2.0, help="the photo's percentile stretch")
    ap.add_argument("--edge-sigma", type=float, default=1.0)
    ap.add_argument("--edge-thresholds", default="0.1,0.3", help="LOW,HIGH")
    ap.add_argument("--line", default=LINE, help="a ddhrl.data.load spec of line drawings")
    ap.add_argument("--line-limit", type=int, default=64)
    ap.add_argument("--line-index", type=int, default=43, help="43: the glyph @")
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 4])
    ap.add_argument("--out", type=Path, default=Path("experiments/results/tiles_pictures.png"))
    return ap.parse_args(argv)


def photo_options(args) -> preprocess.Preprocess:
    """The photo's preprocessing: ``--edges`` with ``args``' contrast, sigma and thresholds."""
    low, high = (float(v) for v in args.edge_thresholds.split(","))
    return preprocess.Preprocess(contrast=args.contrast, edges=True, sigma=args.edge_sigma,
                                 low=low, high=high)


def targets(args, size: int) -> dict[str, np.ndarray]:
    """``{"photo", "line"}``: each target ``(size, size)`` ink."""
    photo = preprocess.prepare(args.photo, size, photo_options(args)).canvas
    line = data.load(args.line, size=size, limit=args.line_limit).images[args.line_index]
    return {"photo": photo, "line": line}


def cell(ink: np.ndarray) -> np.ndarray:
    """``ink`` as a ``CELL`` px picture of ink: a 42 px canvas's pixels enlarged (nearest),
    a larger one resampled (Lanczos)."""
    side = ink.shape[-1]
    resample = Image.Resampling.NEAREST if CELL % side == 0 else Image.Resampling.LANCZOS
    im = Image.fromarray(np.clip(ink, 0.0, 1.0).astype(np.float32), mode="F")
    return np.clip(np.asarray(im.resize((CELL, CELL), resample)), 0.0, 1.0)


def sketch_pictures(args) -> tuple[dict, np.ndarray, list[str]]:
    """``(rows of the JSON, the figure's cells (2, 1 + len(ks), CELL, CELL), their labels)``."""
    commander = policy.load_pair(args.ckpt).commander
    cfg = commander.config.env
    env = tiles.sketch_env(cfg)
    mm_per_px = cfg.geometry.metres_per_px * 1000
    shown = targets(args, max(args.ks) * cfg.size)
    grid = {name: [cell(target)] for name, target in shown.items()}
    labels = {name: [f"{name}: target, {max(args.ks) * cfg.size} px"] for name in shown}
    rows = []
    for k in args.ks:
        sketch = tiles.make_tiled_sketcher(env, commander.networks.actor, k)
        for name, target in targets(args, k * cfg.size).items():
            result = tiles.evaluate(sketch, commander.actor_params, target[None], k, mm_per_px,
                                    batch=1)
            scores = {key: float(result["per_target"][key][0]) for key in KEYS}
            rows.append({"target": name, "k": k, "px": k * cfg.size, **scores})
            grid[name].append(cell(result["sketches"].canvas[0]))
            labels[name].append(f"K={k}, {k * cfg.size} px: rel-L2 {scores['rel_l2']:.2f}, "
                                f"chamfer {scores['chamfer_mm']:.2f} mm")
            print(f"{name} K={k}: " + ", ".join(f"{key} {v:.3g}" for key, v in scores.items()),
                  file=sys.stderr, flush=True)
    return rows, np.stack([grid["photo"], grid["line"]]), labels["photo"] + labels["line"]


def main(argv=None) -> int:
    args = parse_args(argv)
    args.photo = args.photo or default_photo()
    rows, cells, labels = sketch_pictures(args)
    viz.save_grid(cells, args.out, scale=1, labels=labels, row_labels=["photo", "line"])
    options = photo_options(args)
    command = "python -m experiments.paper.tile_pictures " + " ".join(
        sys.argv[1:] if argv is None else argv)
    write_json(args.out.with_suffix(".json"), {
        **machine_info(), "command": command, "ckpt": args.ckpt,
        "photo": {**({"path": str(args.photo)} if args.photo != default_photo()
                     else {**SAMPLE, "matplotlib": matplotlib_version()}),
                  "preprocess": dataclasses.asdict(options)},
        "line": {"spec": args.line, "limit": args.line_limit, "index": args.line_index},
        "figure": str(args.out), "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
