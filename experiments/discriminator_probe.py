"""Does the Eq. 1 discriminator grade how close a canvas is to its target? A probe on fixed
canvases, away from the SAC loop.

    python -m experiments.discriminator_probe [--ckpt pretrained] [--loss hinge wgan]
        [--updates 3000] [--out experiments/results/discriminator_probe.json]  # and .md

Fakes: the canvases ``V_t`` (t = 0..50) of a trained Commander's episodes on Quick, Draw! train
targets, its actions taken as they are and with Gaussian noise (``NOISE``: a worse policy, as a
learning Commander is); reals ``(I, I)``, exactly as ``ddhrl.commander.discriminator.update`` trains
during Commander training. After every ``--every`` updates the online network scores the
episodes of the valid targets, and the probe reports:

* ``episode_spearman``: the rank correlation of ``d(V_t, I)`` with ``-rel_l2(V_t, I)`` along
  each episode, averaged over episodes (1: the reward's return rises exactly as the sketch
  improves);
* ``step_agreement``: the share of strokes whose Eq. 1 reward ``d(V_t) - d(V_{t-1})`` has the
  sign of the L2 decrease, over strokes that change rel-L2 by more than ``MIN_CHANGE``;
* ``final_spearman``: across episodes, the rank correlation of the return ``d(V_T) - d(V_0)``
  with ``1 - rel_l2(V_T)`` (does the reward rank finished sketches as L2 does);
* ``fake_past_margin`` / ``real_past_margin``: the share of fakes scored below -1 and of reals
  above 1: under the hinge loss those pairs give the discriminator no gradient;
* ``step_scale``: the spread (std) of the Eq. 1 stroke reward over that of the L2 decrease, on
  the same strokes: at one ``reward_scale`` the Eq. 1 reward is this many times the L2 reward's
  size, which SAC's temperature must then match;
* ``step_correlation``: their Pearson correlation on those strokes (the share of the Eq. 1
  reward's variance that grades closeness is its square).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl import data
from ddhrl.commander import discriminator
from ddhrl.commander.env import CommanderEnv
from ddhrl.core.quality import relative_l2
from ddhrl.deploy import policy
from ddhrl.sac.networks import deterministic_action
from experiments.common import machine_info, write_json

QUICKDRAW = "data:quickdraw/quickdraw_345cat_stroke3.npz"
NOISE = (0.0, 0.5)
"""Std of the Gaussian noise on the Commander's actions (policy units) of each episode."""
MIN_CHANGE = 0.002
"""Strokes changing rel-L2 by less than this are left out of ``step_agreement``."""


def episode_canvases(env: CommanderEnv, commander, targets: jax.Array, noise: float,
                     key: jax.Array) -> jax.Array:
    """``(N, T + 1, H, W)``: the canvas before every stroke and after the last."""
    actor, params = commander.networks.actor, commander.actor_params

    def one(target, key):
        def body(state, key):
            loc, _ = actor.apply(params, state.obs[None])
            action = deterministic_action(loc)[0]
            action = jnp.clip(action + noise * jax.random.normal(key, action.shape), -1.0, 1.0)
            nxt = env.step(state, action)
            return nxt, nxt.pipeline_state.canvas

        start = env.reset_to(target)
        keys = jax.random.split(key, env.config.episode_length)
        _, canvases = jax.lax.scan(body, start, keys)
        return jnp.concatenate([start.pipeline_state.canvas[None], canvases])

    return jax.jit(jax.vmap(one))(targets, jax.random.split(key, targets.shape[0]))


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x, axis=-1), axis=-1).astype(np.float64)


def spearman(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rank correlation along the last axis (ties broken by order)."""
    ra, rb = _ranks(a), _ranks(b)
    ra -= ra.mean(-1, keepdims=True)
    rb -= rb.mean(-1, keepdims=True)
    return (ra * rb).sum(-1) / np.sqrt((ra**2).sum(-1) * (rb**2).sum(-1) + 1e-12)


def grading(scores: np.ndarray, rel_l2: np.ndarray) -> dict:
    """The probe's measures from ``d`` and rel-L2 of the same ``(E, T + 1)`` canvases."""
    step_d, step_l2 = np.diff(scores, axis=1), -np.diff(rel_l2, axis=1)
    moved = np.abs(step_l2) > MIN_CHANGE
    d, l2 = step_d[moved], step_l2[moved]
    return {
        "episode_spearman": float(np.mean(spearman(scores, -rel_l2))),
        "step_agreement": float(np.mean(np.sign(d) == np.sign(l2))),
        "final_spearman": float(spearman(scores[:, -1] - scores[:, 0], 1.0 - rel_l2[:, -1])),
        "fake_past_margin": float(np.mean(scores[:, 1:] < -1.0)),
        "step_scale": float(np.std(d) / np.std(l2)),
        # A constant reward grades nothing: correlation 0, not NaN.
        "step_correlation": float(np.corrcoef(d, l2)[0, 1]) if np.std(d) > 0 else 0.0,
    }


def variant_name(config: discriminator.DiscriminatorConfig) -> str:
    """``config``'s loss, and its input blur where it has one (a row of the table)."""
    return config.loss + (f", blur {config.input_blur:g}" if config.input_blur else "")


def probe(config: discriminator.DiscriminatorConfig, train: np.ndarray,
          train_targets: np.ndarray, valid: np.ndarray, valid_targets: np.ndarray,
          updates: int, every: int, batch: int, seed: int) -> list:
    """Train a fresh discriminator of ``config`` on ``train`` canvases; its measures on
    ``valid`` after every ``every`` updates (and before the first)."""
    state = discriminator.init(config, jax.random.key(seed), train.shape[-2:])
    flat = jnp.asarray(train.reshape(-1, *train.shape[-2:]))
    owner = jnp.repeat(jnp.arange(train.shape[0]), train.shape[1])  # episode of each canvas
    train_targets, valid, valid_targets = map(jnp.asarray, (train_targets, valid, valid_targets))
    rel = np.asarray(jax.jit(jax.vmap(jax.vmap(relative_l2, in_axes=(0, None))))(
        valid, valid_targets))

    # One jitted update a call, not a scan of them: XLA's CPU convolutions inside a loop body
    # run several times slower than the same update called from Python.
    @jax.jit
    def step(state, key, flat, owner, train_targets):
        pick = jax.random.randint(key, (batch,), 0, flat.shape[0])
        return discriminator.update(config, state, flat[pick], train_targets[owner[pick]])[0]

    @jax.jit
    def scored(state, valid, valid_targets):
        shape = valid.shape
        targets = jnp.broadcast_to(valid_targets[:, None], shape).reshape(-1, *shape[-2:])
        s = discriminator.score(config, state, valid.reshape(-1, *shape[-2:]), targets)
        return s.reshape(shape[:2]), discriminator.score(config, state, valid_targets,
                                                          valid_targets)

    rows, key = [], jax.random.key(seed + 1)
    for done in range(0, updates + 1, every):
        s, real = jax.device_get(scored(state, valid, valid_targets))
        rows.append({"updates": done, **grading(s, rel),
                     "real_past_margin": float(np.mean(real > 1.0)),
                     "real_score": float(np.mean(real)), "fake_score": float(np.mean(s[:, 1:]))})
        print(variant_name(config), rows[-1], flush=True)
        if done < updates:
            key, sub = jax.random.split(key)
            for k in jax.random.split(sub, every):
                state = step(state, k, flat, owner, train_targets)
    return rows


TABLE_KEYS = ("episode_spearman", "step_agreement", "step_scale", "step_correlation",
              "final_spearman", "fake_past_margin", "real_past_margin", "fake_score", "real_score")


def table(result: dict) -> str:
    """Markdown of a probe's JSON: a line per loss and measurement."""
    meta = result["meta"]
    lines = [f"Generated by `experiments/discriminator_probe.py` (`{meta['command']}`, "
             f"{meta['device']}, commit {meta['commit']}): a fresh discriminator trained on the "
             f"canvases of the `{meta['ckpt']}` Commander's episodes on {meta['train_targets']} "
             f"Quick, Draw! train targets (action noise {', '.join(map(str, meta['noise']))}), "
             f"scored on {meta['valid_targets']} valid targets' episodes. The L2 reward scores 1 "
             "on both Spearman measures and the agreement by construction.", "",
             "| loss | updates | " + " | ".join(TABLE_KEYS) + " |",
             "|---|---:|" + "---:|" * len(TABLE_KEYS)]
    for loss, rows in result["losses"].items():
        for row in rows:
            lines.append(f"| {loss} | {row['updates']} | "
                         + " | ".join(f"{row[k]:.3f}" for k in TABLE_KEYS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.discriminator_probe",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained", help="pair or run whose Commander draws")
    ap.add_argument("--loss", nargs="+", default=["hinge", "wgan"])
    ap.add_argument("--input-blur", nargs="+", type=float, default=[0.0], metavar="SIGMA",
                    help="DiscriminatorConfig.input_blur (px): each loss is probed at each")
    ap.add_argument("--train-limit", type=int, default=512)
    ap.add_argument("--valid-limit", type=int, default=128)
    ap.add_argument("--updates", type=int, default=3000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path,
                    default=Path("experiments/results/discriminator_probe.json"))
    args = ap.parse_args(argv)
    commander = policy.load_commander(policy.resolve_checkpoint(args.ckpt) / policy.COMMANDER)
    size = commander.config.env.size
    sets = {}
    for split, limit in (("train", args.train_limit), ("valid", args.valid_limit)):
        targets = data.load(f"{QUICKDRAW}:{split}", size=size, limit=limit).images
        env = CommanderEnv(targets, commander.config.env)
        canvases = [episode_canvases(env, commander, env.targets, noise, jax.random.key(i))
                    for i, noise in enumerate(NOISE)]
        # Episodes of every noise level, target-major: episode e draws target e % N.
        sets[split] = (np.concatenate([np.asarray(c) for c in canvases]),
                       np.concatenate([np.asarray(env.targets)] * len(NOISE)))
    (train, train_targets), (valid, valid_targets) = sets["train"], sets["valid"]
    configs = [discriminator.DiscriminatorConfig(loss=loss, input_blur=blur,
                                                 reward_params="online")
               for loss in args.loss for blur in args.input_blur]
    results = {variant_name(c): probe(c, train, train_targets, valid, valid_targets,
                                      args.updates, args.every, args.batch, args.seed)
               for c in configs}
    meta = {**machine_info(), "ckpt": args.ckpt, "noise": NOISE, "min_change": MIN_CHANGE,
            "train_targets": args.train_limit, "valid_targets": args.valid_limit,
            "batch": args.batch,
            "command": " ".join(["python -m experiments.discriminator_probe",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "losses": results})
    args.out.with_suffix(".md").write_text(table({"meta": meta, "losses": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
