"""What the command lines share: the trainers' common flags, and ``cli``, which runs a command.

``add_common_arguments`` / ``apply_common_arguments`` / ``run_options`` turn ``--preset``,
``--set``, ``--steps``, ``--envs``, ``--seed``, ``--out``, ``--resume``, ``--time-limit`` and
``--trace`` into a trainer's config and ``RunOptions`` (``ddhrl.sac.driver``). ``cli(name,
main)`` runs a command so that every expected failure is one line on stderr and exit 2, and an
interrupt one line and exit 130 (Ctrl-C) or 143 (SIGTERM). ``tiles_progress`` is the progress
bar of ``ddhrl.eval``'s and ``ddhrl.export``'s tiled sketches.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import signal
import sys
import threading
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
from tqdm import tqdm

from ddhrl.core.checkpoint import (
    CheckpointError,
)
from ddhrl.data import DataError
from ddhrl.sac import NonFiniteError, SACConfig, TrainResult
from ddhrl.sac.driver import RunOptions, Terminated, override
from ddhrl.stroker.arms import ARMS
from ddhrl.stroker.config import DEFAULT_SIM, SIMS, slow_sim_note

EXPECTED_ERRORS = (DataError, CheckpointError, NonFiniteError, ValueError, OSError)

def add_common_arguments(ap: argparse.ArgumentParser, presets: Mapping[str, Any]):
    ap.add_argument("--preset", choices=sorted(presets), default="paper")
    ap.add_argument("--steps", type=int, help="env steps in all, warm-up included")
    ap.add_argument("--envs", type=int, help="parallel envs")
    ap.add_argument("--seed", type=int, default=None, help="default: the preset's (0)")
    ap.add_argument("--out", type=Path, help="run directory (default runs/<preset>)")
    ap.add_argument("--resume", action="store_true", help="continue the run in --out")
    ap.add_argument("--no-progress", dest="progress", action="store_false")
    ap.add_argument("--time-limit", dest="time_limit", type=float, metavar="SECONDS",
                    help="stop (checkpointed) after about this long; continue with --resume")
    add_trace_argument(ap)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="set any config field, dotted, value as JSON or a bare word "
                         "(e.g. --set sac.encoder=ego --set sac.hidden=[256,256]); repeatable")

def add_trace_argument(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--trace", type=Path, metavar="DIR",
                    help="write a jax.profiler trace of the second training chunk (the first "
                         "after compilation) into DIR; python -m experiments.bench.profile "
                         "summarises it")


def add_robot_argument(ap: argparse.ArgumentParser, help: str) -> None:
    """``--robot``, an arm of ``ddhrl.stroker.arms``, as the trainers and deploying commands
    take it."""
    ap.add_argument("--robot", choices=sorted(ARMS), help=help)


def add_seam_pass_argument(ap: argparse.ArgumentParser, default: bool) -> None:
    """``--seam-pass`` / ``--no-seam-pass`` of a tiled sketch (``--tiles``), as eval and export
    take it; ``default``: whether the sketcher's default has it (for the help)."""
    ap.add_argument("--seam-pass", action=argparse.BooleanOptionalAction,
                    help="with --tiles: after the K x K tiles, (K-1) x (K-1) overlapping tile "
                         "episodes centred on the inner tile corners, on what is left to draw "
                         f"(ddhrl.commander.tiles; default {'on' if default else 'off'})")


def check_seam_pass(args: argparse.Namespace) -> None:
    """``--seam-pass`` / ``--no-seam-pass`` only with ``--tiles``."""
    if args.seam_pass is not None and args.tiles is None:
        raise ValueError("--seam-pass and --no-seam-pass go with --tiles K only")


def add_sim_arguments(ap: argparse.ArgumentParser) -> None:
    """``--sim`` and its ``--kinematic`` shorthand, as the deploying commands take them."""
    ap.add_argument("--sim", choices=SIMS,
                    help=f"simulator (default: {DEFAULT_SIM}); mjx on a CPU runs, with a "
                         f"line on stderr saying it is many times slower than mujoco")
    ap.add_argument("--kinematic", dest="sim", action="store_const", const="kinematic",
                    help="the same as --sim kinematic")


def say_if_slow(name: str, sim: str) -> None:
    """One line on stderr where ``sim`` is far slower here than another simulator would be."""
    note = slow_sim_note(sim)
    if note:
        print(f"{name}: {note}", file=sys.stderr)


def apply_common_arguments(config, args: argparse.Namespace):
    """The preset with ``--set`` overrides, then ``--steps/--envs/--seed``, applied."""
    for item in args.overrides:
        key, sep, text = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected KEY=VALUE")
        config = override(config, key, text)
    sac: SACConfig = config.sac
    if args.steps is not None:
        sac = dataclasses.replace(sac, num_timesteps=args.steps)
    if args.envs is not None:
        sac = dataclasses.replace(sac, num_envs=args.envs)
    seed = config.seed if args.seed is None else args.seed
    return dataclasses.replace(config, sac=sac, seed=seed)

def run_options(args: argparse.Namespace) -> RunOptions:
    if args.time_limit is not None and args.time_limit < 0:
        raise ValueError(f"--time-limit must be >= 0, got {args.time_limit}")
    out = args.out if args.out is not None else Path("runs") / args.preset
    return RunOptions(out=out, resume=args.resume, progress=args.progress,
                      time_limit=args.time_limit, trace=args.trace)

def report_times(name: str, result: TrainResult) -> None:
    """One line on stderr: where this process's training seconds went (``time/*``)."""
    times = {k.removeprefix("time/"): v for k, v in result.metrics.items()
             if k.startswith("time/")}
    if times:
        parts = ", ".join(f"{phase} {seconds:.1f}" for phase, seconds in times.items())
        print(f"{name}: {sum(times.values()):.1f} s in training: {parts}", file=sys.stderr)


def report_early_stop(name: str, result: TrainResult, config) -> None:
    """One line when a run stopped before its last step (``--time-limit``)."""
    step, total = int(result.state.env_steps), config.sac.num_timesteps
    if step < total:
        print(f"{name}: stopped at step {step} of {total} (time limit), checkpointed; "
              "continue with --resume")

def cli(name: str, main: Callable[[], int], *,
        interrupted: str = "continue from its last checkpoint, if it saved one, with --resume"
        ) -> int:
    """Run ``main``; expected failures become one line on stderr and exit code 2, Ctrl-C exit
    130 and SIGTERM 143, each with one line saying ``interrupted`` (what is left: a trainer's
    checkpoint, or a command's previous output, untouched)."""
    on_main_thread = threading.current_thread() is threading.main_thread()
    if on_main_thread:
        # A write past `ulimit -f` then fails with EFBIG (one line) instead of killing us.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # from quiet_until_ready's
        _redeliver_swallowed_interrupts()
    try:
        return main()
    except EXPECTED_ERRORS as err:
        print(f"{name}: {err}", file=sys.stderr)
        return 2
    except jax.errors.JaxRuntimeError as err:
        first = (str(err).splitlines() or [""])[0]
        if not first.startswith("RESOURCE_EXHAUSTED"):
            raise
        print(f"{name}: the accelerator ran out of memory ({first[:160]}); use fewer --envs or "
              "a smaller batch, or set XLA_PYTHON_CLIENT_PREALLOCATE=false where several runs "
              "share it", file=sys.stderr)
        return 2
    except Terminated as err:
        print(f"{name}: {err or f'SIGTERM: stopped; {interrupted}'}", file=sys.stderr)
        _exit_now(128 + signal.SIGTERM)
    except KeyboardInterrupt:
        print(f"{name}: interrupted; {interrupted}", file=sys.stderr)
        _exit_now(130)
    finally:
        if on_main_thread:
            signal.signal(signal.SIGTERM, previous)

def _raise_terminated(signum, frame):
    raise Terminated()

def _redeliver_swallowed_interrupts() -> None:
    """An interrupt that lands in a callback Python runs on the side (XLA's garbage-collector
    hook, a finaliser) is only reported there ("Exception ignored in ..."), and the command
    would go on as if never interrupted: such an interrupt is sent again, from a thread, so
    that it reaches the code that runs next."""
    previous = sys.unraisablehook
    if getattr(previous, "redelivers_interrupts", False):
        return

    def hook(unraisable):
        error = unraisable.exc_value
        if isinstance(error, KeyboardInterrupt | Terminated):
            signum = signal.SIGINT if isinstance(error, KeyboardInterrupt) else signal.SIGTERM
            threading.Timer(0.01, os.kill, (os.getpid(), signum)).start()
            return
        previous(unraisable)

    hook.redelivers_interrupts = True
    sys.unraisablehook = hook

def _exit_now(code: int) -> typing.NoReturn:
    """Exit without the interpreter's shutdown: after an interrupt, XLA's and MuJoCo's worker
    threads may still run, and finalising Python under them crashes (SIGSEGV). Every
    ``finally`` and context manager on the way here has run already."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


@contextlib.contextmanager
def count_progress(name: str, total: int, unit: str, what: str):
    """Command ``name``'s progress bar on stderr over ``total`` ``unit``s of ``what``, shown only
    where stderr is a terminal; yields its ``progress(done)``."""
    bar = tqdm(total=total, unit=unit, desc=f"{name} {what}", file=sys.stderr,
               dynamic_ncols=True, disable=not sys.stderr.isatty(), leave=False)
    try:
        yield bar.update
    finally:
        bar.close()


@contextlib.contextmanager
def tiles_progress(name: str, n_targets: int, k: int, windows: int):
    """Command ``name``'s progress bar on stderr over ``n_targets`` tiled sketches of ``K x K``
    tiles and the tiles they drew (the first batch's compiling included), shown only where
    stderr is a terminal; yields its ``progress(sketches, tiles_drawn)``
    (``ddhrl.commander.tiles.evaluate``'s). ``windows``: the tiles a sketch may draw, the seam
    pass's among them (``ddhrl.commander.tiles.windows``)."""
    bar = tqdm(total=n_targets, unit="sketch", desc=f"{name} {k}x{k} tiles", file=sys.stderr,
               dynamic_ncols=True, disable=not sys.stderr.isatty(), leave=False)
    drawn = [0]

    def progress(sketches: int, tiles_drawn: int) -> None:
        drawn[0] += tiles_drawn
        bar.set_postfix_str(f"{drawn[0]} of {n_targets * windows} tiles drawn", refresh=False)
        bar.update(sketches)

    try:
        yield progress
    finally:
        bar.close()
