"""Benchmark: our SAC against ``brax.training.agents.sac.train`` on the point mass.

Both run in this process, one after the other, on the same env (ddhrl.sac.pointmass) with
the same hyperparameters: networks (MLP widths, ReLU, lecun-uniform), batch, learning rates
(alpha's fixed at Brax's 3e-4), tau, discount, target entropy (Brax's -|A|/2), initial alpha,
envs, updates per step, warm-up, replay size, episode length, evaluation size and cadence
(our chunks end exactly where Brax's epochs end). Reported per implementation:

  * ``sps``: median over consecutive progress reports (after the first) of env steps per
    second, evaluations included; robust to the odd recompilation (Brax recompiles during
    its first epochs; those count in ``wall_s``);
  * ``train_sps_median``: median of the per-chunk 'training/sps' (evaluations excluded);
  * ``wall_s``: the whole ``train`` call, compilation and evaluations included;
  * ``time_to_target_s``: from the start of ``train`` to the first evaluation whose mean
    return reaches ``--target-return`` (null if never);
  * ``time_to_common_s``: the same for the lowest final return of all implementations run,
    a return every one of them reached;
  * the evaluation curve.

"ddhrl" is our default (``fused_passes=True``, for GPUs), "ddhrl-separate" the same with
``fused_passes=False`` (less arithmetic, for CPUs); see ddhrl.sac.losses.

Differences that remain by design (ours is the second of each): Brax masks truncated
transitions out of the critic loss, we bootstrap them; Brax's auto-reset replays each env
slot's first initial state, we resample; Brax evaluates once more at step 0.

Usage:
  python -m experiments.bench.sac --device-label "1x H100" \
      --out experiments/results/bench_sac.json
  python -m experiments.bench.sac --quick   (tiny sizes, for a CPU smoke run)
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import platform
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P
from tqdm import tqdm

from ddhrl.sac import SACConfig, make_train
from ddhrl.sac.pointmass import PointMass
from experiments.common import git_commit, write_json


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Hyperparameters shared by both implementations."""

    num_timesteps: int = 500_000
    num_envs: int = 128
    batch_size: int = 256
    updates_per_step: int = 8
    hidden: tuple[int, ...] = (128, 128)
    learning_rate: float = 3e-4
    gamma: float = 0.95
    episode_length: int = 50
    min_replay_size: int = 8192
    replay_size: int = 500_000
    num_evals: int = 11  # Brax's count: the step-0 evaluation + 10 after training epochs
    num_eval_envs: int = 128


QUICK = BenchConfig(
    num_timesteps=9216, num_envs=16, batch_size=64, updates_per_step=2, hidden=(32, 32),
    min_replay_size=1024, replay_size=9216, num_evals=6, num_eval_envs=16,
)
ALPHA_LR = 3e-4  # fixed inside brax.training.agents.sac.train


def _device_put_replicated(tree, devices):
    sharding = NamedSharding(Mesh(np.array(devices), ("replica",)), P("replica"))
    return jax.tree.map(
        lambda x: jax.device_put(jnp.stack([jnp.asarray(x)] * len(devices)), sharding), tree
    )


@contextlib.contextmanager
def brax_compat() -> Iterator[None]:
    """Lets brax 0.14.2's SAC run on jax >= 0.10, which removed ``jax.device_put_replicated``
    (google/brax#671): provides it, stacked per device, for the duration of the block."""
    if hasattr(jax, "device_put_replicated"):
        yield
        return
    with mock.patch.object(jax, "device_put_replicated", _device_put_replicated, create=True):
        yield


def epoch_env_steps(bench: BenchConfig) -> tuple[int, int]:
    """(warm-up env steps, env steps per training epoch) exactly as Brax's train computes."""
    prefill = -(-bench.min_replay_size // bench.num_envs) * bench.num_envs
    epochs = max(bench.num_evals - 1, 1)
    per_epoch = -(-(bench.num_timesteps - prefill) // (epochs * bench.num_envs)) * bench.num_envs
    return prefill, per_epoch


def sac_config(bench: BenchConfig) -> SACConfig:
    _, per_epoch = epoch_env_steps(bench)
    return SACConfig(
        num_timesteps=bench.num_timesteps,
        num_envs=bench.num_envs,
        episode_length=bench.episode_length,
        replay_size=bench.replay_size,
        min_replay_size=bench.min_replay_size,
        batch_size=bench.batch_size,
        updates_per_step=bench.updates_per_step,
        gamma=bench.gamma,
        tau=0.005,
        actor_lr=bench.learning_rate,
        critic_lr=bench.learning_rate,
        alpha_lr=ALPHA_LR,
        init_alpha=1.0,
        target_entropy=-0.5 * PointMass().action_size,
        reward_scale=1.0,
        hidden=bench.hidden,
        log_every=per_epoch,
        eval_every=per_epoch,
        num_eval_envs=bench.num_eval_envs,
    )


class Recorder:
    """progress_fn that timestamps every report relative to ``start`` and shows a bar."""

    def __init__(self, name: str, total_steps: int) -> None:
        self.start = time.perf_counter()
        self.reports: list[dict] = []
        self.bar = tqdm(total=total_steps, desc=name, unit="step", unit_scale=True,
                        file=sys.stderr)

    def __call__(self, step: int, metrics) -> None:
        self.bar.update(int(step) - self.bar.n)
        if "eval/episode_reward" in metrics:
            self.bar.set_postfix(eval_return=f"{float(metrics['eval/episode_reward']):.2f}")
        self.reports.append({
            "t": time.perf_counter() - self.start,
            "step": int(step),
            "eval_return": float(metrics["eval/episode_reward"])
            if "eval/episode_reward" in metrics else None,
            "train_sps": float(metrics["training/sps"]) if "training/sps" in metrics else None,
        })


def first_time_reaching(eval_curve, target: float) -> float | None:
    return next((t for _, value, t in eval_curve if value >= target), None)


def summarise(recorder: Recorder, wall: float, target: float) -> dict:
    recorder.bar.close()
    reports = [r for r in recorder.reports if r["step"] > 0]  # Brax's step-0 eval aside
    pairs = zip(reports, reports[1:], strict=False)
    intervals = [(b["step"] - a["step"]) / (b["t"] - a["t"]) for a, b in pairs]
    train_sps = [r["train_sps"] for r in reports[1:] if r["train_sps"] is not None]
    evals = [r for r in recorder.reports if r["eval_return"] is not None]
    eval_curve = [(r["step"], r["eval_return"], r["t"]) for r in evals]
    return {
        "sps": statistics.median(intervals) if intervals else None,
        "train_sps_median": statistics.median(train_sps) if train_sps else None,
        "wall_s": wall,
        "time_to_target_s": first_time_reaching(eval_curve, target),
        "final_eval_return": evals[-1]["eval_return"],
        "final_step": reports[-1]["step"],
        "eval_curve": eval_curve,
    }


def run_brax(bench: BenchConfig, seed: int, target: float) -> dict:
    from brax.training.agents.sac import networks as brax_networks
    from brax.training.agents.sac import train as brax_sac

    recorder = Recorder("brax", bench.num_timesteps)
    with brax_compat():
        brax_sac.train(
            environment=PointMass(),
            num_timesteps=bench.num_timesteps,
            episode_length=bench.episode_length,
            num_envs=bench.num_envs,
            num_eval_envs=bench.num_eval_envs,
            learning_rate=bench.learning_rate,
            discounting=bench.gamma,
            seed=seed,
            batch_size=bench.batch_size,
            num_evals=bench.num_evals,
            tau=0.005,
            reward_scaling=1.0,
            min_replay_size=bench.min_replay_size,
            max_replay_size=bench.replay_size,
            grad_updates_per_step=bench.updates_per_step,
            deterministic_eval=True,
            network_factory=functools.partial(
                brax_networks.make_sac_networks, hidden_layer_sizes=bench.hidden
            ),
            progress_fn=recorder,
        )
    return summarise(recorder, time.perf_counter() - recorder.start, target)


def run_ours(bench: BenchConfig, seed: int, target: float, fused_passes: bool = True) -> dict:
    config = dataclasses.replace(sac_config(bench), fused_passes=fused_passes)
    recorder = Recorder("ddhrl" if fused_passes else "ddhrl-separate", bench.num_timesteps)
    make_train(PointMass(), config, recorder)(jax.random.PRNGKey(seed))
    return summarise(recorder, time.perf_counter() - recorder.start, target)


RUNNERS = {
    "brax": run_brax,
    "ddhrl": run_ours,
    "ddhrl-separate": functools.partial(run_ours, fused_passes=False),
}


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(results: dict) -> str:
    rows = [
        ("env steps/s (steady)", "sps", ",.0f"),
        ("train steps/s (median)", "train_sps_median", ",.0f"),
        ("wall-clock total [s]", "wall_s", ".1f"),
        ("time to target [s]", "time_to_target_s", ".1f"),
        ("time to common return [s]", "time_to_common_s", ".1f"),
        ("final eval return", "final_eval_return", ".2f"),
    ]
    names = list(results)
    lines = [f"{'':26}" + "".join(f"{name:>16}" for name in names)]
    for label, key, spec in rows:
        lines.append(f"{label:26}" + "".join(f"{_fmt(results[n][key], spec):>16}" for n in names))
    return "\n".join(lines)


def make_report(results: dict, bench: BenchConfig, args: argparse.Namespace, device) -> dict:
    common = min(r["final_eval_return"] for r in results.values())
    for r in results.values():
        r["time_to_common_s"] = first_time_reaching(r["eval_curve"], common)
    report = {
        "device_label": args.device_label or device.device_kind,
        "device": str(device),
        "num_devices": len(jax.devices()),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "commit": git_commit(),
        "seed": args.seed,
        "target_return": args.target_return,
        "common_return": common,
        "bench_config": dataclasses.asdict(bench),
        "results": results,
    }
    if "brax" in results:
        report["speedup_sps"] = {
            name: r["sps"] / results["brax"]["sps"] for name, r in results.items() if name != "brax"
        }
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device-label", default=None,
                        help="what ran this, e.g. '1x H100' (default: jax's device kind)")
    parser.add_argument("--out", type=Path, default=None, help="write the results JSON here")
    parser.add_argument("--quick", action="store_true", help="tiny sizes for a CPU smoke run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--target-return", type=float, default=-13.0,
                        help="eval return for time-to-target "
                        "(point mass: about -52 standing still)")
    parser.add_argument("--num-timesteps", type=int, default=None)
    parser.add_argument("--only", choices=tuple(RUNNERS), nargs="+", default=tuple(RUNNERS),
                        help="implementations to run (default: all; ddhrl-separate is ours with "
                        "fused_passes=False)")
    args = parser.parse_args(argv)
    bench = QUICK if args.quick else BenchConfig()
    if args.num_timesteps is not None:
        bench = dataclasses.replace(bench, num_timesteps=args.num_timesteps,
                                    replay_size=max(args.num_timesteps, bench.min_replay_size))
    try:
        sac_config(bench)
    except ValueError as error:
        print(f"bench_sac: {error}", file=sys.stderr)
        return 2

    device = jax.devices()[0]
    results = {}
    for name in args.only:
        results[name] = RUNNERS[name](bench, args.seed, args.target_return)
        # rewritten after every implementation, so a run cut short keeps what it measured
        report = make_report(results, bench, args, device)
        if args.out is not None:
            write_json(args.out, report)
    print(table(results))
    if "speedup_sps" in report:
        speedups = ", ".join(f"{n} {v:.2f}x" for n, v in report["speedup_sps"].items())
        print(f"env steps/s vs brax: {speedups}   device: {report['device_label']}"
              f"   commit: {report['commit']}")
    if args.out is not None:
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
