"""Where a Stroker's tip-error tail comes from: its errors by stroke index along a sketch.

    python -m experiments.stroker_drift [--ckpt pretrained] [--sim mjx|mujoco|kinematic]
        [--arms 256] [--strokes 100] [--window 10] [--out experiments/results/stroker_drift.json]

``--ckpt`` is a Stroker run directory (``runs/X/stroker``) or a pair (``pretrained``, ``runs/X``,
whose ``stroker/`` is used). ``--arms`` arms start from random initial poses and reach
``--strokes`` consecutive random goals each, as the trainer's evaluation does
(``stroker.make_stroke_evaluator``; an unsafe stroke restarts its arm), simulated by
``--sim`` (default forward kinematics; ``mujoco``: native MuJoCo physics on the host's cores,
``mjx``: MJX, slow on a CPU). For each window of ``--window`` strokes: mean and p99 tip
error, the share of strokes off by more than half a pixel (2.5 mm), angle and pen Euler error
over safe strokes, and the unsafe share; ``all``: the same over every goal. A Stroker whose
joint state drifts into poses it handles worse shows its tail growing with the stroke index.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

from ddhrl.deploy.policy import STROKER, load_stroker, resolve_checkpoint
from ddhrl.stroker.config import SIMS, StrokerConfig
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.train import deterministic_policy, make_stroke_evaluator, summarise_strokes
from experiments.common import machine_info, write_json

HALF_PIXEL_MM = 2.5


def window_rows(per_stroke: dict[str, np.ndarray], window: int) -> list[dict]:
    """``per_stroke[k]`` is (strokes, arms); one row per ``window`` strokes: the trainer's
    evaluation summary (``summarise_strokes``) of that window, plus the half-pixel share."""
    rows = []
    for start in range(0, per_stroke["tip_error_mm"].shape[0], window):
        part = {k: v[start:start + window].reshape(-1) for k, v in per_stroke.items()}
        summary = summarise_strokes(part)
        tips = part["tip_error_mm"][part["unsafe"] < 0.5]
        rows.append({
            "strokes": f"{start}-{start + window - 1}",
            **{k.removeprefix("eval/"): v for k, v in summary.items() if k != "eval/strokes"},
            "over_half_pixel": float((tips > HALF_PIXEL_MM).mean()),
        })
    return rows


def evaluation_env(trained: StrokerConfig, sim: str) -> StrokerEnv:
    """The Stroker's scene as trained, simulated by ``sim``: a Stroker trained in forward
    kinematics is evaluated in physics all the same, and the other way round."""
    if sim != "kinematic":
        return StrokerEnv(dataclasses.replace(trained, mode="physics"), sim=sim)
    # The reward needs the reached state only, not the trace.
    return StrokerEnv(dataclasses.replace(trained, mode="kinematic", n_substeps=2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.stroker_drift")
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--sim", choices=SIMS, default="kinematic",
                    help="simulator (mujoco: native physics on the CPU; mjx: slow on a CPU)")
    ap.add_argument("--arms", type=int, default=256)
    ap.add_argument("--strokes", type=int, default=100)
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stroker_drift.json"))
    args = ap.parse_args(argv)

    ckpt = resolve_checkpoint(args.ckpt)
    policy = load_stroker(ckpt / STROKER if (ckpt / STROKER).is_dir() else ckpt)
    env = evaluation_env(policy.config.env, args.sim)
    evaluate = make_stroke_evaluator(
        env, deterministic_policy(policy.networks.actor), args.arms, args.strokes
    )
    flat = jax.device_get(evaluate(policy.actor_params, jax.random.PRNGKey(args.seed)))
    per_stroke = {k: np.asarray(v).reshape(args.strokes, args.arms) for k, v in flat.items()}
    rows = window_rows(per_stroke, args.window)
    (overall,) = window_rows(per_stroke, args.strokes)  # every goal: the headline numbers
    for row in (*rows, overall):
        print(json.dumps(row))
    meta = {**machine_info(), "ckpt": str(args.ckpt), "sim": env.sim,
            "arms": args.arms, "strokes": args.strokes, "seed": args.seed}
    result = {"meta": meta, "rows": rows, "all": overall}
    print(f"stroker_drift: wrote {write_json(args.out, result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
