"""Canvas rasteriser throughput: segments rendered per second against batch size.

Two workloads, each one jitted call:
  * ``step``: every canvas of the batch draws one segment (one Commander env step);
  * ``episode``: every canvas draws 50 segments in a ``lax.scan`` (one Commander episode),
    so small batches are not dominated by dispatch overhead.

    python -m experiments.bench.canvas [--batches 1,16,256,4096] [--out FILE]
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from ddhrl.core import canvas
from experiments.common import machine_info, print_table, time_call, write_json

SHAPE = (42, 42)
EPISODE = 50


def _draw_batch(canvases, p0, p1, down):
    return jax.vmap(canvas.draw_segment)(canvases, p0, p1, down)


def _episode_batch(canvases, p0, p1, down):
    def body(c, seg):
        return _draw_batch(c, *seg), None

    return jax.lax.scan(body, canvases, (p0, p1, down))[0]


def bench(batches: list[int], seed: int = 0) -> list[dict]:
    rows = []
    step, episode = jax.jit(_draw_batch), jax.jit(_episode_batch)
    for b in batches:
        k0, k1, k2 = jax.random.split(jax.random.fold_in(jax.random.key(seed), b), 3)
        p0 = jax.random.uniform(k0, (EPISODE, b, 2), maxval=42.0)
        p1 = jax.random.uniform(k1, (EPISODE, b, 2), maxval=42.0)
        down = (jax.random.uniform(k2, (EPISODE, b)) > 0.2).astype(jnp.float32)
        blank = jnp.zeros((b, *SHAPE))
        t_step = time_call(step, blank, p0[0], p1[0], down[0])
        t_episode = time_call(episode, blank, p0, p1, down)
        rows.append({
            "batch": b,
            "step_ms": 1e3 * t_step,
            "step_segments_per_s": b / t_step,
            "episode_ms": 1e3 * t_episode,
            "episode_segments_per_s": b * EPISODE / t_episode,
        })
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,4,16,64,256,1024,4096")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/bench/bench_canvas.json")
    args = ap.parse_args(argv)
    rows = bench([int(b) for b in args.batches.split(",")], args.seed)
    info = machine_info()
    print(f"canvas {SHAPE[0]}x{SHAPE[1]}  device={info['device']}  commit={info['commit']}")
    print_table(rows, list(rows[0]))
    print("wrote", write_json(args.out, {"benchmark": "canvas", **info, "rows": rows}))


if __name__ == "__main__":
    main()
