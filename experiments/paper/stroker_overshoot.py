"""Where Strokers miss, by stroke length: short strokes overshoot along their direction, which
Eq. 2's direction term pays for under the policy's own exploration noise.

    python -m experiments.paper.stroker_overshoot --group NAME=RUN[,RUN...] [--group ...]
        [--arms 256] [--strokes 40] [--out experiments/results/stroker_overshoot.json]

For each RUN (as ``experiments.paper.strokers.load_stroker`` reads it) on the test goals of
``stroker_compare`` (``--arms`` arms x ``--strokes`` random goals, ``strokers.TEST_GOAL_SEED``,
native MuJoCo), safe strokes whose xy target is not clipped by the canvas's edge, binned by the
xy length of the asked stroke (``BINS_MM``): the mean tip error, the mean overshoot (the
reached tip minus the goal, along the stroke's direction: positive is beyond the goal) and the
mean perpendicular miss; and the tip's spread under the policy's exploration noise (the trained
tanh-Gaussian's, through the arm's kinematics at the stroke's start: ``tip_noise_mm``, the
root-mean-square distance of a sampled stroke's end from the deterministic one's).

Then, for Eq. 2 as the env scores it (``ddhrl.stroker.env.reward_terms`` with the run's
``RewardScales``), the overshoot that maximises the expected reward of a stroke of each bin's
length when the reached tip scatters in xy with that noise (``optimal_overshoot``): if the
cosine term's weight makes overshooting short strokes pay, a trained policy's mean overshoots
by about that much, whatever its precision.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.core.provenance import command_line
from ddhrl.sac.networks import sample_action
from ddhrl.stroker.env import combine_reward, joint_change, reward_terms
from ddhrl.stroker.train import deterministic_policy, make_stroke_evaluator
from experiments.common import machine_info, measure_groups, seed_spread_table, write_json
from experiments.paper.strokers import TEST_GOAL_SEED, evaluation_env, load_stroker, stroke_record

BINS_MM = (0.0, 4.0, 8.0, 12.0, 20.0, 40.0)
NOISE_SAMPLES = 32


def _bin_names() -> list[str]:
    return [f"{lo:g}-{hi:g}mm" for lo, hi in zip(BINS_MM[:-1], BINS_MM[1:], strict=True)]


def columns() -> tuple[str, ...]:
    """The table's columns: per bin the tip error and the overshoot; then the noise."""
    return (*(f"{kind}_{name}" for name in _bin_names() for kind in ("error", "overshoot")),
            "perp_miss_mm", "tip_noise_mm")


def misses(run: str, arms: int, strokes: int, key: int = TEST_GOAL_SEED) -> dict:
    """``run``'s misses by stroke length on the test goals (module docstring)."""
    stroker = load_stroker(run)
    env = evaluation_env(stroker.config.env, "mujoco")
    cfg = env.config
    actor = stroker.networks.actor

    def record(before, after):
        return {**stroke_record(env, before, after), "obs": before.obs}

    evaluate = make_stroke_evaluator(env, deterministic_policy(actor), arms, strokes, record)
    out = jax.device_get(evaluate(stroker.actor_params, jax.random.PRNGKey(key)))
    half_mm = 1000.0 * cfg.half_size_px * cfg.metres_per_px
    asked_mm = np.linalg.norm(2.0 * np.asarray(out["asked"])[:, 1:] - 1.0, axis=1) * half_mm
    goal_xy = 1000.0 * (np.asarray(out["goal"]) - np.asarray(out["start"]))[:, :2]
    length = np.linalg.norm(goal_xy, axis=1)
    # A target the canvas's edge clipped asks less than the goal says: left out.
    keep = np.asarray(out["safe"]) & (asked_mm - length < 0.5) & (length > 1e-3)
    miss = 1000.0 * (np.asarray(out["reached"]) - np.asarray(out["goal"]))
    direction = goal_xy / np.maximum(length, 1e-9)[:, None]
    along = (miss[:, :2] * direction).sum(1)
    perp = np.abs(miss[:, 0] * direction[:, 1] - miss[:, 1] * direction[:, 0])
    error = np.linalg.norm(miss, axis=1)
    row = {"run": run, "strokes": int(keep.sum()),
           "perp_miss_mm": float(perp[keep].mean()),
           "tip_noise_mm": tip_noise(env, actor, stroker.actor_params, out["obs"][keep],
                                     out["q"][keep], out["goal"][keep])}
    for name, lo, hi in zip(_bin_names(), BINS_MM[:-1], BINS_MM[1:], strict=True):
        m = keep & (length >= lo) & (length < hi)
        row[f"error_{name}"] = float(error[m].mean()) if m.any() else float("nan")
        row[f"overshoot_{name}"] = float(along[m].mean()) if m.any() else float("nan")
        row[f"n_{name}"] = int(m.sum())
    row["optimal_overshoot"] = {
        name: optimal_overshoot(cfg, 0.5 * (lo + hi), row["tip_noise_mm"])
        for name, lo, hi in zip(_bin_names(), BINS_MM[:-1], BINS_MM[1:], strict=True)}
    return row


def tip_noise(env, actor, params, obs: np.ndarray, q: np.ndarray, goal: np.ndarray,
              limit: int = 2048) -> float:
    """RMS xy distance (mm) between a stroke's end under sampled actions and under the mean
    action, through the arm's kinematics, over the first ``limit`` strokes."""
    obs, q, goal = (jnp.asarray(a[:limit]) for a in (obs, q, goal))
    loc, scale = actor.apply(params, obs)

    def tip(q0, goal_tip, action):
        q1 = q0 + joint_change(q0, goal_tip, action, env.config)
        return env.robot.kinematic_tip(q1)[0][:2]

    mean_tip = jax.vmap(tip)(q, goal, jnp.tanh(loc))
    keys = jax.random.split(jax.random.PRNGKey(0), NOISE_SAMPLES)
    sampled = jax.vmap(lambda k: jax.vmap(tip)(q, goal, sample_action(loc, scale, k)[0]))(keys)
    return float(1000.0 * jnp.sqrt(jnp.mean(jnp.sum((sampled - mean_tip) ** 2, -1))))


def optimal_overshoot(cfg, length_mm: float, noise_mm: float, samples: int = 4096) -> float:
    """The overshoot (mm, along the stroke) that maximises Eq. 2's expected reward for an xy
    stroke of ``length_mm`` when the reached tip scatters isotropically in xy with an RMS
    distance of ``noise_mm`` (each axis ``noise_mm / sqrt 2``), the pen's angles on target."""
    sigma = 1e-3 * noise_mm / np.sqrt(2.0)
    scatter = sigma * jax.random.normal(jax.random.PRNGKey(1), (samples, 2))
    start = jnp.zeros(3)
    goal = jnp.array([1e-3 * length_mm, 0.0, 0.0])
    angles = jnp.asarray(cfg.pen_angles)

    def expected(overshoot_mm):
        reached = goal.at[0].add(1e-3 * overshoot_mm)
        rewards = jax.vmap(lambda s: combine_reward(
            reward_terms(goal, start, reached.at[:2].add(s), angles, cfg), cfg.reward_scales)
        )(scatter)
        return jnp.mean(rewards)

    grid = np.linspace(-2.0, 4.0, 121)
    values = np.asarray(jax.vmap(expected)(jnp.asarray(grid)))
    return float(grid[int(np.argmax(values))])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.stroker_overshoot",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--group", action="append", required=True, metavar="NAME=RUN[,RUN...]")
    ap.add_argument("--arms", type=int, default=256)
    ap.add_argument("--strokes", type=int, default=40)
    ap.add_argument("--what", default="", help="what the runs were (kept in the JSON)")
    ap.add_argument("--out", type=Path, default=Path("experiments/results/stroker_overshoot.json"))
    args = ap.parse_args(argv)
    try:
        groups = measure_groups(args.group, lambda run: misses(run, args.arms, args.strokes),
                                columns())
    except (OSError, ValueError) as error:
        print(f"stroker_overshoot: {error}", file=sys.stderr)
        return 2
    meta = {**machine_info(), "arms": args.arms, "strokes": args.strokes,
            "goal_seed": TEST_GOAL_SEED, "sim": "mujoco", "bins_mm": BINS_MM,
            "what": args.what,
            "command": command_line("experiments.paper.stroker_overshoot",
                                    sys.argv[1:] if argv is None else argv)}
    write_json(args.out, {"meta": meta, "groups": groups})
    def optimum(group: dict, bin_: str) -> float:
        return float(np.mean([row["optimal_overshoot"][bin_] for row in group["rows"]]))

    optimal = "; ".join(f"{name}: " + ", ".join(f"{bin_} {optimum(g, bin_):+.2f}"
                                                for bin_ in _bin_names())
                        for name, g in groups.items())
    args.out.with_suffix(".md").write_text(
        f"Generated by `experiments/paper/stroker_overshoot.py` from `{args.out.name}` (native "
        f"MuJoCo, {args.arms} arms x {args.strokes} test goals, strokes the canvas's edge did "
        f"not clip; commit {meta['commit']}). Mean over seeds (min-max), mm. error_<bin>: tip "
        "error of strokes whose asked xy length is in the bin; overshoot_<bin>: the reached "
        "tip beyond the goal along the stroke (positive: too far); perp_miss_mm: the mean miss "
        "across it; tip_noise_mm: the RMS scatter of a stroke's end under the policy's "
        "exploration noise.\n\n" + seed_spread_table(groups, columns(), "group")
        + "\n\nThe overshoot that maximises Eq. 2's expected reward (this run's scales) for a "
        "stroke of each bin's mid length under that scatter, mean over seeds: " + optimal
        + ".\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
