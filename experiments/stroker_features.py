"""How accurate can the Stroker's network get with and without the kinematic features?

    python -m experiments.stroker_features [--updates 6000] [--out experiments/results/...]

No RL: the actor's MLP (256 x 256, tanh output) is trained by gradient ascent on Eq. 2's
reward straight through the kinematic stroke (forward kinematics is differentiable), from
states that carry over as in training (unsafe strokes restart from an initial pose). What it
reaches bounds what SAC can learn from the same observation, without exploration noise or
critic error. Every 1,000 updates: 256 arms x 50 consecutive random goals, mean and p99 tip
error, angle and Euler error (``StrokerEnv`` metrics), for ``kinematic_features`` off (the
paper's ``[q, goal]``) and on.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from ddhrl.envs.stroker import StrokerConfig, StrokerEnv
from experiments.common import git_commit

BATCH, EVAL_ARMS, EVAL_STROKES = 256, 256, 50


class Policy(nn.Module):
    @nn.compact
    def __call__(self, obs):
        x = obs
        for width in (256, 256):
            x = nn.relu(nn.Dense(width)(x))
        return jnp.tanh(nn.Dense(6)(x))


def measure(features: bool, updates: int, seed: int) -> list[dict]:
    # Two substeps: the reward depends on the reached state only, not on the trace.
    env = StrokerEnv(StrokerConfig(mode="kinematic", n_substeps=2, kinematic_features=features))
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)
    policy, optimiser = Policy(), optax.adam(3e-4)
    key = jax.random.PRNGKey(seed)
    params = policy.init(key, jnp.zeros((1, env.observation_size)))
    opt_state = optimiser.init(params)

    def loss(params, state):
        nxt = step(state, policy.apply(params, state.obs))
        return -jnp.mean(nxt.reward), nxt

    @jax.jit
    def update(params, opt_state, state, key):
        (value, nxt), grads = jax.value_and_grad(loss, has_aux=True)(params, state)
        changes, opt_state = optimiser.update(grads, opt_state)
        fresh = reset(jax.random.split(key, BATCH))
        done = nxt.done > 0
        nxt = jax.tree.map(
            lambda f, n: jnp.where(done.reshape(-1, *(1,) * (n.ndim - 1)), f, n), fresh, nxt
        )
        return optax.apply_updates(params, changes), opt_state, nxt, value

    @jax.jit
    def evaluate(params):
        def stroke(state, _):
            nxt = step(state, policy.apply(params, state.obs))
            return nxt, nxt.metrics

        start = reset(jax.random.split(jax.random.PRNGKey(seed + 1), EVAL_ARMS))
        return jax.lax.scan(stroke, start, None, length=EVAL_STROKES)[1]

    state, rows, t0 = reset(jax.random.split(key, BATCH)), [], time.time()
    for i in range(updates + 1):
        if i % 1000 == 0:
            m = evaluate(params)
            row = {
                "features": features, "updates": i,
                "tip_error_mm": float(m["tip_error_mm"].mean()),
                "tip_error_mm_p99": float(jnp.percentile(m["tip_error_mm"], 99)),
                "angle_error_deg": float(m["angle_error_deg"].mean()),
                "euler_error_deg": float(m["euler_error_deg"].mean()),
                "unsafe": float(m["unsafe"].mean()), "wall_s": time.time() - t0,
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
        key, sub = jax.random.split(key)
        params, opt_state, state, _ = update(params, opt_state, state, sub)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.stroker_features")
    ap.add_argument("--updates", type=int, default=6000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/stroker_features.json"))
    args = ap.parse_args(argv)
    rows = [r for features in (False, True) for r in measure(features, args.updates, args.seed)]
    meta = {"device": str(jax.devices()[0]), "commit": git_commit(), "seed": args.seed,
            "batch": BATCH, "eval": f"{EVAL_ARMS} arms x {EVAL_STROKES} strokes"}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"stroker_features: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
