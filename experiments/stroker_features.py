"""How accurate can the Stroker's network get with and without the kinematic features?

    python -m experiments.stroker_features [--updates 6000] [--out experiments/results/...]

No RL: the actor's MLP (256 x 256, tanh output) is trained by gradient ascent on Eq. 2's
reward straight through the kinematic stroke (forward kinematics is differentiable), from
states that carry over as in training (unsafe strokes restart from an initial pose). Its tip
error is what the network learns from the observation without exploration noise or critic
error; Eq. 2 gives no gradient for safety and little for the pen's tilt, so those two it
leaves worse than SAC does. Every 1,000 updates: 256 arms x 50 consecutive random goals,
mean and p99 tip error, angle and Euler error (``StrokerEnv`` metrics), for
``kinematic_features`` off (the paper's ``[q, goal]``) and on.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import optax

from ddhrl.sac.networks import MLP
from ddhrl.sac.wrappers import AutoResetWrapper
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import StrokerEnv
from experiments.common import git_commit, write_json

BATCH, EVAL_ARMS, EVAL_STROKES = 256, 256, 50


def measure(features: bool, updates: int, seed: int) -> list[dict]:
    # Two substeps: the reward depends on the reached state only, not on the trace.
    env = StrokerEnv(StrokerConfig(mode="kinematic", n_substeps=2, kinematic_features=features))
    # Training restarts blocks as the trainer does; the evaluation lets each arm run on.
    training = AutoResetWrapper(env, env.config.goals_per_block)
    reset, step = jax.vmap(training.reset), jax.vmap(training.step)
    mlp, optimiser = MLP((256, 256, env.action_size)), optax.adam(3e-4)

    def act(params, obs):
        return jnp.tanh(mlp.apply(params, obs))

    key = jax.random.PRNGKey(seed)
    params = mlp.init(key, jnp.zeros((1, env.observation_size)))
    opt_state = optimiser.init(params)

    def loss(params, state):
        nxt = step(state, act(params, state.obs))
        return -jnp.mean(nxt.reward), nxt

    @jax.jit
    def update(params, opt_state, state):
        (_, nxt), grads = jax.value_and_grad(loss, has_aux=True)(params, state)
        changes, opt_state = optimiser.update(grads, opt_state)
        return optax.apply_updates(params, changes), opt_state, nxt

    @jax.jit
    def evaluate(params):
        def stroke(state, _):
            nxt = jax.vmap(env.step)(state, act(params, state.obs))
            return nxt, nxt.metrics

        start = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed + 1), EVAL_ARMS))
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
        params, opt_state, state = update(params, opt_state, state)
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
    print(f"stroker_features: wrote {write_json(args.out, {'meta': meta, 'rows': rows})}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
