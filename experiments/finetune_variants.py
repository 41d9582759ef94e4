"""Where fine-tuning the Commander through the canvas stops, and whether a variant goes further.

    python -m experiments.finetune_variants [--seeds 0,1,2] [--steps 600] [--scratch-steps 2000]
        [--only NAME,...] [--out experiments/results/improve_commander/finetune_variants.json]

``ddhrl.commander.finetune`` takes the shipped policy's rel-L2 on Quick, Draw! valid a few percent
down and then stalls. Each variant changes one thing of it, from the ego pair's Commander
(``checkpoints/ego``, the MLP policy shipped before the end-point head):

* ``base``: ``FinetuneConfig()`` as shipped;
* ``sharp``: the loss's blurred term off (``blur_weight=0``): the sharp rel-L2 alone, the
  measure the goal is on;
* ``through_obs``: the gradient also flows through each stroke's effect on the later
  observations (``observation_gradient``);
* ``wide``: the actor's two hidden layers widened from 128 to ``WIDE`` units first, without
  changing its function (the new units' outgoing weights are zero; Net2Net), so that capacity
  is not what stops it;
* ``scratch``: the same architecture from a random initialisation, at a 10x learning rate and
  ``--scratch-steps`` steps: gradient through the canvas as the training algorithm, no SAC.

Per variant and seed: the best valid rel-L2 (and its blurred rel-L2 and chamfer), as
``ddhrl.commander.finetune`` keeps it, and the curve; per variant the mean and spread over seeds.
Writes the JSON and the generated ``.md`` beside it. Training targets: the Quick, Draw! train split;
selection on its valid split, never on test.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from ddhrl import data
from ddhrl.commander import finetune
from ddhrl.commander.env import CommanderEnv
from ddhrl.commander.train import BestOnValidation
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.deploy.policy import (
    COMMANDER,
    EGO,
    Policy,
    commander_networks,
    load_commander,
    resolve_checkpoint,
)
from ddhrl.sac.networks import init_params
from experiments.common import machine_info, seed_spread, seed_spread_table, write_json
from experiments.improve_commander import QUICKDRAW

WIDE = 512
VARIANTS = ("base", "sharp", "through_obs", "wide", "scratch")
COLUMNS = ["valid/rel_l2", "valid/rel_l2_blur", "valid/chamfer_px", "seconds"]


def widen_mlp(params, width: int, key: jax.Array):
    """Flax ``MLP`` parameters (``dense_0`` ... ``dense_L``) with every hidden layer widened to
    ``width`` units and the same function: the new units' incoming weights are lecun-uniform,
    their outgoing weights to the old units and to the output zero (so their gradients are
    not)."""
    names = sorted(params, key=lambda n: int(n.split("_")[1]))
    out, keys = {}, jax.random.split(key, len(names))
    for i, name in enumerate(names):
        kernel, bias = params[name]["kernel"], params[name]["bias"]
        fan_in = kernel.shape[0] if i == 0 else width
        fan_out = width if i < len(names) - 1 else kernel.shape[1]
        if fan_out < kernel.shape[1] or fan_in < kernel.shape[0]:
            raise ValueError(f"widen_mlp: width {width} is narrower than {name} {kernel.shape}")
        limit = jnp.sqrt(3.0 / fan_in)
        grown = jnp.zeros((fan_in, fan_out)).at[:, kernel.shape[1]:].set(jax.random.uniform(
            keys[i], (fan_in, fan_out - kernel.shape[1]), minval=-limit, maxval=limit))
        out[name] = {"kernel": grown.at[:kernel.shape[0], :kernel.shape[1]].set(kernel),
                     "bias": jnp.zeros(fan_out).at[:bias.shape[0]].set(bias)}
    return out


def starting_policy(variant: str, shipped: Policy, seed: int) -> Policy:
    """The policy ``variant`` fine-tunes: the shipped one, widened, or re-initialised."""
    if variant not in ("wide", "scratch"):
        return shipped
    sac = shipped.config.sac
    if variant == "wide":
        sac = dataclasses.replace(sac, hidden=(WIDE,) * len(sac.hidden))
    config = dataclasses.replace(shipped.config, sac=sac)
    networks = commander_networks(config)
    key = jax.random.PRNGKey(seed)
    if variant == "wide":
        mlp = widen_mlp(shipped.actor_params["params"]["MLP_0"], WIDE, key)
        params = {"params": {**shipped.actor_params["params"], "MLP_0": mlp}}
    else:
        params = init_params(networks, key)[0]
    return Policy(config, networks, params)


def variant_config(variant: str, steps: int, scratch_steps: int, seed: int):
    base = finetune.FinetuneConfig(steps=steps, seed=seed)
    return {"base": base, "wide": base,
            "sharp": dataclasses.replace(base, blur_weight=0.0),
            "through_obs": dataclasses.replace(base, observation_gradient=True),
            "scratch": dataclasses.replace(base, steps=scratch_steps, eval_every=250,
                                           learning_rate=10 * base.learning_rate)}[variant]


def run_variant(variant, shipped, train, valid, config) -> dict:
    curve = []
    start = time.perf_counter()
    policy = starting_policy(variant, shipped, config.seed)
    _, best = finetune.finetune(policy, train, valid, config,
                                lambda step, m: curve.append({"step": step, **m}))
    return {"seed": config.seed, **best, "seconds": time.perf_counter() - start,
            "config": dataclasses.asdict(config), "curve": curve}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.finetune_variants",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default=str(EGO))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=finetune.FinetuneConfig.steps)
    ap.add_argument("--scratch-steps", type=int, default=2000)
    ap.add_argument("--train-pool", type=int, default=8192)
    ap.add_argument("--valid-limit", type=int, default=256)
    ap.add_argument("--only", default=",".join(VARIANTS))
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/improve_commander/finetune_variants.json"))
    args = ap.parse_args(argv)
    try:
        variants = args.only.split(",")
        unknown = set(variants) - set(VARIANTS)
        if unknown:
            raise ValueError(f"unknown variants {sorted(unknown)}; choose from {VARIANTS}")
        seeds = [int(s) for s in args.seeds.split(",")]
        shipped = load_commander(resolve_checkpoint(args.ckpt) / COMMANDER)
        size = shipped.config.env.size
        train = data.load(f"{data.root() / QUICKDRAW}:train", size, limit=args.train_pool).images
        valid = data.load(f"{data.root() / QUICKDRAW}:valid", size,
                          limit=args.valid_limit).images
    except (ValueError, OSError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    start = BestOnValidation(CommanderEnv(valid[:1], shipped.config.env), shipped.networks.actor,
                             valid, shipped.actor_params).measures
    groups = {}
    for variant in variants:
        rows = []
        for seed in seeds:
            config = variant_config(variant, args.steps, args.scratch_steps, seed)
            rows.append(run_variant(variant, shipped, train, valid, config))
            print(f"{variant} seed {seed}: valid rel-L2 {rows[-1]['valid/rel_l2']:.4f} "
                  f"({rows[-1]['seconds']:.0f} s)", flush=True)
        groups[variant] = {"rows": rows, "summary": seed_spread(rows, COLUMNS)}
    command = "python -m experiments.finetune_variants " + " ".join(
        sys.argv[1:] if argv is None else argv)
    meta = {"command": command, "ckpt": args.ckpt, "valid_targets": len(valid), "wide": WIDE,
            "shipped": start, **machine_info()}
    write_json(args.out, {"meta": meta, "groups": groups})
    table = seed_spread_table(groups, COLUMNS, "variant", fmt=".4g")
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/finetune_variants.py` from `{args.out.name}` "
        f"(`{command}`, {meta['device']}, commit {meta['commit']}): the best validation "
        f"measures of the Commander fine-tuned through the canvas, {len(valid)} Quick, Draw! "
        f"valid targets, mean over seeds (min-max); the shipped policy scores "
        f"{start['valid/rel_l2']:.4f} rel-L2, {start['valid/rel_l2_blur']:.4f} blurred, "
        f"{start['valid/chamfer_px']:.4f} px chamfer.\n\n" + table)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
