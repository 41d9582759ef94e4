"""What each Commander encoder costs: one SAC gradient step (actor and twin critic, forward and
backward) on a replay batch, and the actor's forward pass for a step of the parallel envs.

    python -m experiments.bench_encoders [--recipe ego --recipe egoraw --recipe cnn]
        [--out experiments/results/bench_encoders.json]

Each recipe's networks and batch sizes as it trains (``experiments/recipes.py``: the ablation's
encoders are ``ego``, the paper's ``cnn`` and ``egoraw``, ego without the hand-made difference
maps); the observations are random canvases. Times are per call of the jitted function on this
machine's default JAX device, after compiling.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.envs.commander import CommanderEnv
from ddhrl.sac.losses import Transition, make_losses
from ddhrl.sac.networks import init_params, make_networks
from experiments.common import machine_info, print_table, time_call, write_json
from experiments.recipes import RECIPES


def bench(recipe: str, seed: int = 0) -> dict:
    config = RECIPES[recipe].config()
    if RECIPES[recipe].trainer != "commander":
        raise ValueError(f"{recipe} is not a Commander recipe")
    env = CommanderEnv(np.ones((1, *config.env.shape), np.float32), config.env)
    shape, actions = config.env.observation_shape, env.action_size
    networks = make_networks(shape, actions, config.sac, env.features)
    key = jax.random.PRNGKey(seed)
    actor_params, critic_params = init_params(networks, key)
    loss, _ = make_losses(networks, config.sac)
    batch_size, n_envs = config.sac.batch_size, config.sac.num_envs
    obs = jax.random.uniform(key, (2, batch_size, *shape))
    batch = Transition(obs=obs[0], action=jnp.zeros((batch_size, actions)),
                       reward=jnp.zeros(batch_size), discount=jnp.ones(batch_size),
                       next_obs=obs[1])
    grads = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
    act = jax.jit(networks.actor.apply)
    step_obs = jax.random.uniform(key, (n_envs, *shape))
    n_params = sum(x.size for x in jax.tree.leaves((actor_params, critic_params)))
    return {
        "recipe": recipe, "encoder": config.sac.encoder, "ego_surround": config.env.ego_surround,
        "parameters": int(n_params), "batch_size": batch_size, "num_envs": n_envs,
        "gradient_step_ms": 1e3 * time_call(grads, critic_params, actor_params, critic_params,
                                            jnp.float32(0.1), batch, key),
        "actor_step_ms": 1e3 * time_call(act, actor_params, step_obs),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench_encoders")
    ap.add_argument("--recipe", action="append", help="Commander recipes (default: ego egoraw cnn)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/bench_encoders.json"))
    args = ap.parse_args(argv)
    rows = [bench(r) for r in args.recipe or ("ego", "egoraw", "cnn")]
    print_table(rows, ["recipe", "encoder", "parameters", "gradient_step_ms", "actor_step_ms"])
    command = " ".join(["python -m experiments.bench_encoders",
                        *(argv if argv is not None else sys.argv[1:])])
    write_json(args.out, {"meta": {**machine_info(), "command": command}, "rows": rows})
    print(f"bench_encoders: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
