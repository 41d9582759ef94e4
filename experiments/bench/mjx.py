"""Stroker simulation throughput: MJX physics and env steps/s vs batch size, next to native MuJoCo.

    python -m experiments.bench.mjx --out experiments/results/bench_mjx.json
    python -m experiments.bench.mjx --quick --out /tmp/bench_mjx.json      # CPU smoke run

For each number of envs and substeps it measures, in one process:
  * physics: ``n_substeps`` of ``mjx.step`` under ``lax.scan``, vmapped over the envs
    (physics steps/s = envs x substeps / time);
  * stroker_physics: one jitted, vmapped ``StrokerEnv.step`` in physics mode (one stroke of
    ``n_substeps``: Stroker steps/s, and the physics steps/s inside it);
  * stroker_kinematic: the same env step in kinematic mode;
  * native: ``mujoco.rollout`` of the same model, the same envs and substeps, on all CPU cores.
Then, at the largest batch and first substeps, the physics measurement again for each
``--variant`` (solver settings overriding the XML's, see ``PhysicsOptions``), to find what
limits MJX. Results are rewritten to ``--out`` (default runs/bench/bench_mjx.json)
after every measurement, so a run cut short keeps what it measured. A variant that fails
(e.g. ``impl=warp`` without warp installed) records its one-line error and the run goes on.

Each table row compiles three functions (tens of seconds each on a GPU), each variant one. To
stay inside a time limit, split a sweep over calls (``--envs 16384 --no-variants``, then
``--envs 16384 --variant ...``) and pass the same ``--compile-cache DIR`` so later calls on the
same machine reuse the compiled code. On a GPU, MJX's own benchmark also sets
``XLA_FLAGS=--xla_gpu_triton_gemm_any=True``; set it in the environment to compare.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import jax
import mujoco
import numpy as np
from mujoco import mjx, rollout

from ddhrl.stroker.config import PhysicsOptions, StrokerConfig
from ddhrl.stroker.env import StrokerEnv, load_mj_model
from experiments.common import machine_info, print_table, time_call, write_json

FULL = {"envs": "1024,4096,16384", "substeps": "25,100", "repeats": 3}
QUICK = {"envs": "4,16", "substeps": "5", "repeats": 2}
DEFAULT_VARIANTS = (
    "iterations=100,ls_iterations=50",  # MuJoCo's defaults: what a naive model runs
    "iterations=1",
    "solver_loop=fixed",
    "ls_iterations=1",
    "solver=cg",
    "integrator=implicitfast",
    "tip_condim=1",
    "joint_limits=false",
    "contact=false",
    "impl=warp",
)
QUICK_VARIANTS = ("iterations=1", "solver_loop=fixed")


def parse_ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def parse_bool(text: str) -> bool:
    if text.lower() not in ("true", "false"):
        raise ValueError(f"expected true or false, got {text!r}")
    return text.lower() == "true"


# PhysicsOptions' field annotations are strings ("int | None"): the first name is the type.
_VALUE_PARSERS = {"bool": parse_bool, "int": int, "float": float, "str": str}
_OPTION_PARSERS = {
    f.name: _VALUE_PARSERS[f.type.split("|")[0].strip()] for f in dataclasses.fields(PhysicsOptions)
}


def parse_variant(text: str) -> dict[str, object]:
    """``"solver=cg,iterations=4"`` -> validated PhysicsOptions overrides."""
    overrides: dict[str, object] = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or key not in _OPTION_PARSERS:
            raise argparse.ArgumentTypeError(
                f"bad item {item!r}: expected KEY=VALUE with KEY in {sorted(_OPTION_PARSERS)}"
            )
        try:
            overrides[key] = _OPTION_PARSERS[key](value)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{key}: {e}") from None
    try:
        PhysicsOptions(**overrides)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return overrides


def compile_and_time(fn, *args, repeats: int) -> tuple[float, float]:
    """``(seconds of the first call, compilation included; seconds per later call)``."""
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - start, time_call(fn, *args, min_reps=repeats)


def start_states(env: StrokerEnv, n_envs: int, seed: int):
    """Reset states at random initial poses and joint targets 0.05 rad away, so the arms move."""
    keys = jax.random.split(jax.random.key(seed), n_envs + 1)
    state = jax.jit(jax.vmap(env.reset))(keys[1:])
    actions = jax.random.uniform(keys[0], (n_envs, env.action_size), minval=-0.5, maxval=0.5)
    return state, actions


def bench_physics(config: StrokerConfig, n_envs: int, substeps: int, seed: int, repeats: int):
    env = StrokerEnv(dataclasses.replace(config, mode="physics", n_substeps=substeps))
    state, actions = start_states(env, n_envs, seed)
    targets = state.obs[:, :6] + config.max_joint_delta * actions

    @jax.jit
    def run(data, targets):
        def substep(d, _):
            return jax.vmap(mjx.step, in_axes=(None, 0))(env.mjx_model, d), None

        return jax.lax.scan(substep, data.replace(ctrl=targets), None, length=substeps)[0]

    compile_s, run_s = compile_and_time(run, state.pipeline_state, targets, repeats=repeats)
    return {"physics_steps_per_s": n_envs * substeps / run_s, "physics_compile_s": compile_s}


def bench_stroker(config: StrokerConfig, n_envs: int, substeps: int, seed: int, repeats: int):
    env = StrokerEnv(dataclasses.replace(config, n_substeps=substeps))
    state, actions = start_states(env, n_envs, seed)
    step = jax.jit(jax.vmap(env.step))
    compile_s, run_s = compile_and_time(step, state, actions, repeats=repeats)
    prefix = f"stroker_{config.mode}"
    row = {f"{prefix}_steps_per_s": n_envs / run_s, f"{prefix}_compile_s": compile_s}
    if config.mode == "physics":
        row[f"{prefix}_physics_steps_per_s"] = n_envs * substeps / run_s
    return row


def bench_native(config: StrokerConfig, n_envs: int, substeps: int, seed: int, threads: int):
    """``mujoco.rollout`` on ``threads`` threads: the same model, start poses and targets."""
    env = StrokerEnv(dataclasses.replace(config, mode="kinematic"))
    state, actions = start_states(env, n_envs, seed)
    model = load_mj_model(config)
    data = mujoco.MjData(model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty((n_envs, mujoco.mj_stateSize(model, spec)))
    for i, q in enumerate(np.asarray(state.obs[:, :6], np.float64)):
        mujoco.mj_resetData(model, data)
        data.qpos[:6] = q
        mujoco.mj_getState(model, data, initial[i], spec)
    targets = np.asarray(state.obs[:, :6] + config.max_joint_delta * actions, np.float64)
    control = np.repeat(targets[:, None, :], substeps, axis=1)
    datas = [mujoco.MjData(model) for _ in range(threads)]
    with rollout.Rollout(nthread=threads) as runner:
        runner.rollout(model, datas, initial[:1], control[:1])  # spin up the pool
        start = time.perf_counter()
        runner.rollout(model, datas, initial, control)
        run_s = time.perf_counter() - start
    return {"native_steps_per_s": n_envs * substeps / run_s, "native_threads": threads}


def metadata(args, baseline: PhysicsOptions) -> dict:
    return {
        **machine_info(),
        "mujoco": mujoco.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "quick": args.quick,
        "repeats": args.repeats,
        "seed": args.seed,
        "baseline_options": dataclasses.asdict(baseline),
    }


def log(message: str, started: float) -> None:
    print(f"[{time.perf_counter() - started:7.1f} s] {message}", flush=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--out", type=Path, default=Path("runs/bench/bench_mjx.json"), help="JSON file"
    )
    parser.add_argument("--quick", action="store_true", help="tiny sizes for a CPU smoke run")
    parser.add_argument("--envs", type=parse_ints, help=f"default {FULL['envs']}")
    parser.add_argument("--substeps", type=parse_ints, help=f"default {FULL['substeps']}")
    parser.add_argument("--repeats", type=int, help="least timed calls per measurement (>= 0.5 s)")
    parser.add_argument(
        "--options",
        type=parse_variant,
        default={},
        help="baseline overrides of the XML, e.g. 'solver=cg,iterations=4'",
    )
    parser.add_argument(
        "--variant",
        type=parse_variant,
        action="append",
        help="overrides to measure against the baseline (repeatable); default: a sweep of "
        + "; ".join(DEFAULT_VARIANTS),
    )
    parser.add_argument("--no-variants", action="store_true", help="skip the variant sweep")
    parser.add_argument("--threads", type=int, default=os.cpu_count(), help="native threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--compile-cache", type=Path, help="persistent JAX compilation cache")
    args = parser.parse_args(argv)
    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", str(args.compile_cache))

    preset = QUICK if args.quick else FULL
    envs = args.envs or parse_ints(preset["envs"])
    substeps = args.substeps or parse_ints(preset["substeps"])
    args.repeats = args.repeats or preset["repeats"]
    if args.repeats < 1 or args.threads < 1:
        parser.error("--repeats and --threads must be >= 1")
    if args.no_variants:
        variants = []
    else:
        defaults = QUICK_VARIANTS if args.quick else DEFAULT_VARIANTS
        variants = args.variant or [parse_variant(v) for v in defaults]

    baseline = PhysicsOptions(**args.options)
    physics_config = StrokerConfig(mode="physics", physics=baseline)
    kinematic_config = dataclasses.replace(physics_config, mode="kinematic")
    results = {"meta": metadata(args, baseline), "table": [], "variants": []}
    started = time.perf_counter()
    log(f"{results['meta']['device']}, envs {envs}, substeps {substeps}", started)

    for n_envs in envs:
        for n_sub in substeps:
            row = {"n_envs": n_envs, "substeps": n_sub}
            row |= bench_physics(physics_config, n_envs, n_sub, args.seed, args.repeats)
            row |= bench_stroker(physics_config, n_envs, n_sub, args.seed, args.repeats)
            row |= bench_stroker(kinematic_config, n_envs, n_sub, args.seed, args.repeats)
            row |= bench_native(physics_config, n_envs, n_sub, args.seed, args.threads)
            results["table"].append(row)
            write_json(args.out, results)
            log(
                f"envs {n_envs:6d} substeps {n_sub:4d}: physics "
                f"{row['physics_steps_per_s']:12,.0f} /s | stroker(physics) "
                f"{row['stroker_physics_steps_per_s']:10,.0f} /s | stroker(kinematic) "
                f"{row['stroker_kinematic_steps_per_s']:12,.0f} /s | native "
                f"{row['native_steps_per_s']:12,.0f} /s",
                started,
            )

    n_envs, n_sub = max(envs), substeps[0]
    for overrides in variants:
        name = ",".join(f"{k}={v}" for k, v in overrides.items())
        options = dataclasses.replace(baseline, **overrides)
        entry = {"variant": name, "n_envs": n_envs, "substeps": n_sub}
        try:
            config = dataclasses.replace(physics_config, physics=options)
            entry |= bench_physics(config, n_envs, n_sub, args.seed, args.repeats)
            message = f"{entry['physics_steps_per_s']:12,.0f} physics steps/s"
        except Exception as e:  # one failing variant must not end the sweep
            entry["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            message = entry["error"]
        results["variants"].append(entry)
        write_json(args.out, results)
        log(f"variant {name} (envs {n_envs}, substeps {n_sub}): {message}", started)

    columns = [
        "n_envs",
        "substeps",
        "physics_steps_per_s",
        "stroker_physics_steps_per_s",
        "stroker_kinematic_steps_per_s",
        "native_steps_per_s",
    ]
    print_table(results["table"], columns)
    log(f"wrote {args.out}", started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
