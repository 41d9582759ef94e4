"""How precisely must the Commander place its end points, and how precisely does it?

    python -m experiments.endpoint_precision [--ckpt pretrained ...] [--targets SPEC]
        [--limit 256] [--out experiments/results/improve_commander/endpoint_precision.json]

On Quick, Draw! valid targets (or ``--targets``), for each ``--ckpt`` Commander:

* ``distance``: at the policy's own states, how far (px) its pen-down end points lie from the
  same strokes corrected on the spot (``refine.refine_stroke`` with ``distill.TEACHER_REFINE``'s
  stroke settings): RMS, median, 90th percentile;
* ``jitter``: the final rel-L2 of the policy, and of the policy with every stroke corrected,
  when each pen-down end point is moved by Gaussian noise of ``sigma`` px (closed loop: later
  strokes see the jittered canvas), for the ``SIGMAS``.

Writes the JSON and the generated ``.md`` beside it.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl import data
from ddhrl.commander import distill, refine
from ddhrl.commander.env import CommanderEnv
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.core.geometry import GEOMETRY
from ddhrl.core.quality import relative_l2
from ddhrl.deploy.policy import COMMANDER, load_commander, resolve_checkpoint
from ddhrl.sac.networks import deterministic_action
from experiments.common import machine_info, write_json
from experiments.improve_commander import QUICKDRAW

SIGMAS = (0.0, 0.25, 0.5, 1.0)


def make_episode(env: CommanderEnv, actor):
    """``episode(params, target, key, sigma, correct) -> (rel-L2, squared px distances (T,),
    pen-down (T,))``: one closed-loop episode, the distances between each action's end point and
    its corrected one measured before the noise."""
    cfg, stroke = env.config, distill.TEACHER_REFINE["stroke"]

    def episode(params, target, key, sigma, correct):
        def body(state, k):
            loc, _ = actor.apply(params, state.obs[None])
            action = deterministic_action(loc)[0]
            sketch = state.pipeline_state
            fixed = refine.refine_stroke(cfg, stroke, sketch.canvas, sketch.pen, sketch.target,
                                         action)
            distance2 = jnp.sum((fixed[1:] - action[1:]) ** 2) * cfg.half_size**2
            action = jnp.where(correct, fixed, action)
            noise = sigma / cfg.half_size * jax.random.normal(k, (2,)) * (action[0] > 0)
            action = action.at[1:].set(jnp.clip(action[1:] + noise, -1.0, 1.0))
            return env.step(state, action), (distance2, action[0] > 0)

        final, (distance2, down) = jax.lax.scan(body, env.reset_to(target),
                                                jax.random.split(key, cfg.episode_length))
        return relative_l2(final.pipeline_state.canvas, target), distance2, down

    return jax.jit(jax.vmap(episode, in_axes=(None, 0, 0, None, None)))


def measure(ckpt: str, targets: np.ndarray) -> dict:
    commander = load_commander(resolve_checkpoint(ckpt) / COMMANDER)
    env = CommanderEnv(targets[:1], commander.config.env)
    episode = make_episode(env, commander.networks.actor)
    keys = jax.random.split(jax.random.PRNGKey(0), len(targets))
    row = {"ckpt": ckpt}
    for correct in (False, True):
        for sigma in SIGMAS:
            scores, distance2, down = jax.device_get(episode(
                commander.actor_params, jnp.asarray(targets), keys, sigma, correct))
            name = "corrected" if correct else "policy"
            row[f"jitter/{name}/{sigma:g}px"] = float(np.mean(scores))
            if not correct and sigma == 0.0:
                px = np.sqrt(distance2[down])
                row |= {"distance/rms_px": float(np.sqrt(np.mean(px**2))),
                        "distance/median_px": float(np.median(px)),
                        "distance/p90_px": float(np.percentile(px, 90))}
    return row


def table(rows: list[dict]) -> str:
    keys = [k for k in rows[0] if k != "ckpt"]
    lines = ["| ckpt | " + " | ".join(keys) + " |", "|---|" + "---:|" * len(keys)]
    lines += ["| " + row["ckpt"] + " | " + " | ".join(f"{row[k]:.4f}" for k in keys) + " |"
              for row in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.endpoint_precision",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", action="append", default=None)
    ap.add_argument("--targets", default=None,
                    help=f"a ddhrl.data.load spec (default: DATA/{QUICKDRAW}:valid)")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/improve_commander/endpoint_precision.json"))
    args = ap.parse_args(argv)
    try:
        targets = data.load(args.targets or f"{data.root() / QUICKDRAW}:valid",
                            GEOMETRY.canvas_px, limit=args.limit).images
        rows = [measure(ckpt, targets) for ckpt in args.ckpt or ["pretrained"]]
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    command = "python -m experiments.endpoint_precision " + " ".join(
        sys.argv[1:] if argv is None else argv)
    meta = machine_info()
    write_json(args.out, {"meta": {"command": command, "targets": args.targets or "valid",
                                   "n_targets": len(targets), **meta}, "rows": rows})
    args.out.with_suffix(".md").write_text(
        f"Generated from `{args.out.name}` beside this file (`{command}`, {meta['device']}, "
        f"commit {meta['commit']}), {len(targets)} targets. `distance/*`: "
        "px between the policy's pen-down end points and the same strokes corrected on the "
        "spot, at its own states; `jitter/NAME/S`: final rel-L2 of the policy (or of it with "
        "every stroke corrected) with N(0, S px) added to each pen-down end point.\n\n"
        + table(rows))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
