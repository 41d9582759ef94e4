"""Tiled sketches against the plain one: for each ``K`` and target set, the
Commander's tiled sketch (``ddhrl.commander.tiles``) of targets rendered at ``42K`` px from
their strokes, beside its single 42 px sketch upsampled, on the imaginary canvas.

    python -m experiments.paper.tiles --ckpt pretrained --limit 64 \\
        --targets data:quickdraw/quickdraw_345cat_stroke3.npz:test data:eval/unipen_digits.npz \\
            data:eval/omniglot_stroke3.npz:test data:eval/hershey_stroke3.npz \\
        --out experiments/results/tiles.json
    python -m experiments.paper.tiles --ckpt pretrained --limit 64 --targets ... \\
        --methods greedy refine --coarse-pens tile --baseline experiments/results/tiles.json \\
        --out experiments/results/tiles_search.json

``--methods`` plays every episode of a tiled sketch (its coarse pass and its tiles) as:
``policy`` (the Commander's deterministic episode), ``greedy`` (greedy search,
``experiments.baselines.greedy``: ``--candidates`` random actions a stroke, the one of least
L2 to the episode's target kept; one random key for every episode of a target) or ``refine``
(the policy's plan refined by ``--refine-steps`` Adam steps, ``tiles.refined_player``). The
plain sketch of a method is its own 42 px sketch upsampled. ``--baseline`` adds an earlier
JSON's policy rows of the same sets, ``K`` and pens to the table (marked by its commit).

Per (set, K, coarse pen): rel-L2, blurred rel-L2 and chamfer (mm on the 210 mm sheet) of the
tiled and of the plain sketch, strokes drawn, tiles drawn, the seams' rel-L2 (band against
interior, strokes drawn on the sheet and tiles pasted) and the seconds a tiled sketch takes,
with and without the seam pass (``--seams``: ``offset`` windows on the inner tile corners).
Writes the JSON and, beside it, the table ``tiles.md`` and the sketches
``tiles_<set>_k<K>.png`` (rows: target, plain, tiled) of the first targets.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl import data
from ddhrl.commander import refine, tiles
from ddhrl.core import viz
from ddhrl.deploy import policy
from experiments.baselines import greedy
from experiments.common import machine_info, write_json

METHODS = ("policy", "greedy", "refine")
COLUMNS = [("rel_l2", "rel-L2"), ("plain_rel_l2", "plain rel-L2"),
           ("rel_l2_blur", "blurred"), ("plain_rel_l2_blur", "plain blurred"),
           ("chamfer_mm", "chamfer mm"), ("plain_chamfer_mm", "plain chamfer mm"),
           ("strokes", "strokes"), ("tiles_drawn", "tiles drawn"),
           ("seam_rel_l2", "seam"), ("interior_rel_l2", "interior"),
           ("pasted_seam_rel_l2", "seam, pasted"), ("s_per_sketch", "s / sketch")]
PICTURED = 8


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.tiles",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--targets", nargs="+", required=True, help="ddhrl.data.load specs")
    ap.add_argument("--limit", type=int, default=64)
    ap.add_argument("--ks", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--coarse-pens", nargs="+", default=list(tiles.COARSE_PENS),
                    choices=tiles.COARSE_PENS)
    ap.add_argument("--seams", nargs="+", default=list(tiles.SEAMS), choices=tiles.SEAMS,
                    help="with and without the seam pass of offset windows")
    ap.add_argument("--methods", nargs="+", default=["policy"], choices=METHODS)
    ap.add_argument("--candidates", type=int, default=64, help="greedy: actions a stroke")
    ap.add_argument("--refine-steps", type=int, default=50, help="refine: Adam steps a plan")
    ap.add_argument("--seed", type=int, default=0, help="greedy: the random key's seed")
    ap.add_argument("--baseline", type=Path, help="an earlier JSON whose policy rows to show")
    ap.add_argument("--out", type=Path, required=True)
    return ap.parse_args(argv)


def table(rows: list[dict]) -> str:
    head = ("| targets | K | method | coarse pen | seam pass | "
            + " | ".join(name for _, name in COLUMNS) + " |")
    lines = [head, "|---|---:|---|---|---|" + "---:|" * len(COLUMNS)]
    for row in rows:
        cells = ["-" if row.get(key) is None else f"{row[key]:.3g}" for key, _ in COLUMNS]
        method = row.get("method", "policy") + (f" ({row['commit']})" if "commit" in row else "")
        lines.append(f"| {row['targets']} | {row['k']} | {method} | {row['coarse_pen']} | "
                     f"{seams_of(row)} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def seams_of(row: dict) -> str:
    """A row's seam pass (rows written before it existed had none)."""
    return row.get("seams", tiles.SEAMS[0])


def greedy_player(env, candidates: int):
    """``tiles.make_tiled_sketcher``'s ``player`` of a greedy episode; its params: the key."""
    centre = jnp.full((2,), 0.5 * env.config.size, jnp.float32)

    def play(key, target):
        state, actions = greedy.greedy_episode(env, target, key, candidates)
        return state.pipeline_state.canvas, tiles.episode_strokes(env, actions, centre)

    return play


def players(args, env, commander) -> dict:
    """``method -> (player, params)`` of ``args.methods``."""
    table_ = {"policy": (None, commander.actor_params),
              "greedy": (greedy_player(env, args.candidates), jax.random.PRNGKey(args.seed)),
              "refine": (tiles.refined_player(env, commander.networks.actor,
                                              refine.RefineConfig(steps=args.refine_steps)),
                         commander.actor_params)}
    return {method: table_[method] for method in args.methods}


def baseline_rows(path: Path | None, rows: list[dict]) -> list[dict]:
    """The policy rows of ``path`` (an earlier run's JSON) for the sets, ``K``, pens and seam
    passes of ``rows``, each marked with that run's commit."""
    if path is None:
        return []
    earlier = json.loads(path.read_text())
    wanted = {(r["targets"], r["k"], r["coarse_pen"], seams_of(r)) for r in rows}
    return [{**r, "method": "policy", "commit": earlier["commit"]} for r in earlier["rows"]
            if r.get("method", "policy") == "policy"
            and (r["targets"], r["k"], r["coarse_pen"], seams_of(r)) in wanted]


def main(argv=None) -> int:
    args = parse_args(argv)
    commander = policy.load_pair(args.ckpt).commander
    cfg = commander.config.env
    env = tiles.sketch_env(cfg)
    mm_per_px = cfg.geometry.metres_per_px * 1000
    rows = []
    methods = players(args, env, commander)
    for spec in args.targets:
        name = Path(spec.split(":")[1]).stem
        for k in args.ks:
            targets = data.load(spec, size=k * cfg.size, limit=args.limit).images
            for method, (player, params) in methods.items():
                for pen, seams in itertools.product(
                        args.coarse_pens if k > 1 else args.coarse_pens[:1],
                        args.seams if k > 1 else args.seams[:1]):
                    sketch = tiles.make_tiled_sketcher(env, commander.networks.actor, k, pen,
                                                       player, seams)
                    result = tiles.evaluate(sketch, params, targets, k, mm_per_px)
                    summary = {key: (None if np.isnan(v) else v)
                               for key, v in result["summary"].items()}
                    rows.append({"targets": spec, "k": k, "method": method,
                                 "coarse_pen": pen if k > 1 else "-",
                                 "seams": seams if k > 1 else "-",
                                 "n_targets": len(targets), **summary})
                    print(f"{name} K={k} {method} {pen} seams {seams}: " + ", ".join(
                        f"{key} {rows[-1][key]:.3g}" for key, _ in COLUMNS
                        if rows[-1][key] is not None), file=sys.stderr, flush=True)
                    if (pen == tiles.DEFAULT_COARSE_PEN or k == 1) and (method == "policy"
                                                                     or k == max(args.ks)):
                        shown = result["sketches"]
                        suffix = ("" if method == "policy" else f"_{method}") + (
                            "_offset" if seams == "offset" and k > 1 else "")
                        viz.save_grid(np.stack([targets[:PICTURED], shown.plain[:PICTURED],
                                                shown.canvas[:PICTURED]]),
                                      args.out.parent / f"tiles_{name}_k{k}{suffix}.png",
                                      scale=max(1, 4 // k),
                                      row_labels=["target", "plain", "tiled"])
    command = "python -m experiments.paper.tiles " + " ".join(sys.argv[1:] if argv is None
                                                                 else argv)
    write_json(args.out, {**machine_info(), "command": command, "ckpt": args.ckpt,
                          "limit": args.limit, "methods": args.methods,
                          "candidates": args.candidates, "refine_steps": args.refine_steps,
                          "rows": rows})
    shown = sorted(rows + baseline_rows(args.baseline, rows),
                   key=lambda r: (args.targets.index(r["targets"]), r["k"],
                                  r["coarse_pen"], METHODS.index(r.get("method", "policy")),
                                  seams_of(r)))
    (args.out.parent / (args.out.stem + ".md")).write_text(
        f"# Tiled sketches ({args.out.name})\n\n`{command}`, commit "
        f"{machine_info()['commit']}, {machine_info()['device']}, {args.limit} targets of "
        "each set (evenly spaced through it), rendered from their strokes at 42K px. "
        f"The coarse pen `{tiles.DEFAULT_COARSE_PEN}` is the default (`ddhrl.commander.tiles`; "
        "`none`: the coarse pass played for the plain sketch, not drawn). Plain: the method's "
        "single 42 px sketch upsampled; seam: rel-L2 within 3 px of an inner tile border, "
        "interior: elsewhere; pasted: tiles pasted as 42 px canvases instead of drawn on the "
        "sheet; seam pass offset: (K-1)^2 more windows centred on the inner tile corners, "
        "each an episode on the residual of the coarse pass and the tiles; "
        f"greedy: {args.candidates} candidates a stroke; refine: {args.refine_steps} "
        "Adam steps a plan; a method's commit in brackets: its row is from --baseline's run. "
        "Chamfer in mm on the 210 mm sheet; s / sketch: the tiled sketching alone, after "
        "compiling.\n\n" + table(shown))
    return 0


if __name__ == "__main__":
    sys.exit(main())
