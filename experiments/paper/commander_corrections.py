"""Where Commanders place strokes badly: each pen-down stroke of a Commander's own episodes
against the end point a few gradient steps on that stroke's ink would give it, by length.

    python -m experiments.paper.commander_corrections --group NAME=CKPT[,CKPT...] [--group ...]
        [--targets data:quickdraw/quickdraw_345cat_stroke3.npz:valid] [--limit 256]
        [--out experiments/results/commander_corrections.json]

For each CKPT (a pair or run folder with ``commander/``, or a shipped pair's name), one
deterministic closed-loop episode per target; at every pen-down stroke, on the canvas the policy
drew up to it, ``ddhrl.commander.refine.refine_stroke`` moves the stroke's end point to lower
the loss of that stroke's ink (the correction the shipped pair's supervised head was fitted to;
20 Adam steps of 0.1, ``head.HeadFitConfig``'s). Reported, binned by the policy's stroke length
in pixels (``BINS_PX``): the mean correction along the stroke (positive: the stroke should have
been longer) and across it, and the share of strokes the correction moved by more than half a
pixel; the episode's rel-L2 and the strokes it drew. A Commander whose strokes are
systematically too short or too long shows a signed along-correction; one that is only
imprecise shows corrections of both signs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.commander.env import CommanderEnv, paper_action
from ddhrl.core import canvas
from ddhrl.core.provenance import command_line
from ddhrl.deploy import policy
from ddhrl.sac.networks import deterministic_action
from experiments.common import machine_info, measure_groups, seed_spread_table, write_json

BINS_PX = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 7.5)
CORRECTION = refine.RefineConfig(steps=20, learning_rate=0.1)
QD_VALID = "data:quickdraw/quickdraw_345cat_stroke3.npz:valid"


def _bin_names() -> list[str]:
    return [f"{lo:g}-{hi:g}px" for lo, hi in zip(BINS_PX[:-1], BINS_PX[1:], strict=True)]


def columns() -> tuple[str, ...]:
    return ("rel_l2", "pen_down", "pen_up", "length_px",
            *(f"along_{name}" for name in _bin_names()), "across_px", "moved")


def make_probe(env: CommanderEnv, actor):
    """``probe(params, targets) -> per stroke (pen, policy end, corrected end, down), final
    rel-L2``, jitted over targets."""
    cfg = env.config

    def one(params, target):
        def body(state, _):
            loc, _ = actor.apply(params, state.obs[None])
            action = deterministic_action(loc)[0]
            sketch = state.pipeline_state
            corrected = refine.refine_stroke(cfg, CORRECTION, sketch.canvas, sketch.pen,
                                             sketch.target, action)

            def end(a):
                return canvas.stroke_end(sketch.pen, paper_action(a), cfg.half_size,
                                         cfg.shape)[0]

            return env.step(state, action), (sketch.pen, end(action), end(corrected),
                                             action[0] > 0)

        final, strokes = jax.lax.scan(body, env.reset_to(target), length=cfg.episode_length)
        return strokes, final.metrics["rel_l2"]

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


def corrections(ckpt: str, targets_spec: str, limit: int) -> dict:
    """``ckpt``'s strokes against their corrections (module docstring)."""
    commander = policy.load_commander(policy.resolve_checkpoint(ckpt) / policy.COMMANDER)
    targets = data.load(targets_spec, size=commander.config.env.size, limit=limit).images
    env = CommanderEnv(targets, commander.config.env)
    probe = make_probe(env, commander.networks.actor)
    (pen, end, corrected, down), rel_l2 = jax.device_get(
        probe(commander.actor_params, jnp.asarray(targets)))
    pen, end, corrected = (np.asarray(a).reshape(-1, 2) for a in (pen, end, corrected))
    down = np.asarray(down).reshape(-1)
    stroke = end - pen
    length = np.linalg.norm(stroke, axis=1)
    direction = stroke / np.maximum(length, 1e-9)[:, None]
    shift = corrected - end
    along = (shift * direction).sum(1)
    across = np.abs(shift[:, 0] * direction[:, 1] - shift[:, 1] * direction[:, 0])
    drawn = down & (length > 1e-3)
    row = {"run": ckpt, "rel_l2": float(np.mean(rel_l2)),
           "pen_down": float(down.sum() / len(targets)),
           "pen_up": float((~down).sum() / len(targets)),
           "length_px": float(length[drawn].mean()),
           "across_px": float(across[drawn].mean()),
           "moved": float((np.linalg.norm(shift, axis=1)[drawn] > 0.5).mean())}
    for name, lo, hi in zip(_bin_names(), BINS_PX[:-1], BINS_PX[1:], strict=True):
        m = drawn & (length >= lo) & (length < hi)
        row[f"along_{name}"] = float(along[m].mean()) if m.any() else float("nan")
        row[f"n_{name}"] = int(m.sum())
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.commander_corrections",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--group", action="append", required=True, metavar="NAME=CKPT[,CKPT...]")
    ap.add_argument("--targets", default=QD_VALID)
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--what", default="", help="what the Commanders were (kept in the JSON)")
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/commander_corrections.json"))
    args = ap.parse_args(argv)
    try:
        groups = measure_groups(
            args.group, lambda ckpt: corrections(ckpt, args.targets, args.limit), columns())
    except (OSError, ValueError) as error:
        print(f"commander_corrections: {error}", file=sys.stderr)
        return 2
    meta = {**machine_info(), "targets": args.targets, "limit": args.limit,
            "bins_px": BINS_PX, "what": args.what,
            "correction": {"steps": CORRECTION.steps, "learning_rate": CORRECTION.learning_rate},
            "command": command_line("experiments.paper.commander_corrections",
                                    sys.argv[1:] if argv is None else argv)}
    write_json(args.out, {"meta": meta, "groups": groups})
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/paper/commander_corrections.py` from `{args.out.name}` "
        f"({args.limit} targets of `{args.targets}`, imaginary canvas, deterministic policy; "
        f"commit {meta['commit']}). Mean over runs (min-max). rel_l2: the episodes'; pen_down / "
        "pen_up: strokes an episode; length_px: a pen-down stroke's mean length; along_<bin>: "
        "the correction of a pen-down stroke's end point along it (px; positive: it should have "
        "been longer), by the stroke's length; across_px: the mean correction across it; "
        "moved: the share of pen-down strokes the correction moved by more than half a pixel.\n\n"
        + seed_spread_table(groups, columns(), "group"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
