"""What each Commander encoder costs: one SAC gradient step (actor and twin critic, forward and
backward) on a replay batch, and the actor's forward pass for a step of the parallel envs.
The gradient step is timed both ways ``SACConfig.fused_passes`` evaluates it (same gradients):
fused, as the recipes train on a GPU, and separate passes, as the CPU presets do (fused, the
twin critics' convolutions are one vmapped, grouped convolution, which XLA's CPU backend runs
far slower than two).

    python -m experiments.bench_encoders [--recipe ego --recipe egoraw --recipe egolearned
        --recipe egosigned --recipe egoshared --recipe cnn]
        [--out experiments/results/bench_encoders.json]

Each recipe's networks and batch sizes as it trains (``experiments/recipes.py``: the ablation's
encoders are ``ego``, the paper's ``cnn``, and ``egoraw``, ``egolearned``, ``egosigned`` and
``egoshared``, ego without the hand-made difference maps); the observations are random
canvases. Times are per call of the jitted function on this machine's default JAX device, after
compiling.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.commander.env import CommanderEnv
from ddhrl.sac.losses import Transition, make_losses
from ddhrl.sac.networks import init_params, make_networks
from experiments.common import machine_info, print_table, time_call, write_json
from experiments.recipes import RECIPES


def gradient_step_ms(config, env, key) -> float:
    """Milliseconds per jitted SAC gradient step of ``config.sac`` on a random batch."""
    shape, actions = config.env.observation_shape, env.action_size
    batch_size = config.sac.batch_size
    networks = make_networks(shape, actions, config.sac, env.features)
    actor_params, critic_params = init_params(networks, key)
    loss, _ = make_losses(networks, config.sac)
    obs = jax.random.uniform(key, (2, batch_size, *shape))
    batch = Transition(obs=obs[0], action=jnp.zeros((batch_size, actions)),
                       reward=jnp.zeros(batch_size), discount=jnp.ones(batch_size),
                       next_obs=obs[1])
    grads = jax.jit(jax.grad(loss, argnums=(0, 1), has_aux=True))
    return 1e3 * time_call(grads, critic_params, actor_params, critic_params, jnp.float32(0.1),
                           batch, key)


def bench(recipe: str, seed: int = 0) -> dict:
    config = RECIPES[recipe].config()
    if RECIPES[recipe].trainer != "commander":
        raise ValueError(f"{recipe} is not a Commander recipe")
    env = CommanderEnv(np.ones((1, *config.env.shape), np.float32), config.env)
    shape = config.env.observation_shape
    networks = make_networks(shape, env.action_size, config.sac, env.features)
    key = jax.random.PRNGKey(seed)
    actor_params, critic_params = init_params(networks, key)
    act = jax.jit(networks.actor.apply)
    step_obs = jax.random.uniform(key, (config.sac.num_envs, *shape))
    n_params = sum(x.size for x in jax.tree.leaves((actor_params, critic_params)))
    passes = {fused: dataclasses.replace(config, sac=dataclasses.replace(config.sac,
                                                                          fused_passes=fused))
              for fused in (True, False)}
    return {
        "recipe": recipe, "encoder": config.sac.encoder, "ego_surround": config.env.ego_surround,
        "parameters": int(n_params), "batch_size": config.sac.batch_size,
        "num_envs": config.sac.num_envs, "fused_passes": config.sac.fused_passes,
        "gradient_step_fused_ms": gradient_step_ms(passes[True], env, key),
        "gradient_step_separate_ms": gradient_step_ms(passes[False], env, key),
        "actor_step_ms": 1e3 * time_call(act, actor_params, step_obs),
    }


ENCODER_RECIPES = ("ego", "egoraw", "egolearned", "egosigned", "egoshared", "cnn")
"""The recipes benched by default: the ablation's encoders."""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.bench_encoders")
    ap.add_argument("--recipe", action="append",
                    help=f"Commander recipes (default: {' '.join(ENCODER_RECIPES)})")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/bench_encoders.json"))
    args = ap.parse_args(argv)
    rows = [bench(r) for r in args.recipe or ENCODER_RECIPES]
    print_table(rows, ["recipe", "encoder", "parameters", "gradient_step_fused_ms",
                       "gradient_step_separate_ms", "actor_step_ms"])
    command = " ".join(["python -m experiments.bench_encoders",
                        *(argv if argv is not None else sys.argv[1:])])
    write_json(args.out, {"meta": {**machine_info(), "command": command}, "rows": rows})
    print(f"bench_encoders: wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
