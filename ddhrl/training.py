"""What the Commander and Stroker trainers share: CLI flags, the run driver, error handling.

Each trainer defines one frozen ``*TrainConfig`` (data/env/SAC/... configs nested) and a dict
of presets; this module turns ``--preset/--steps/--envs/--seed/--set`` into a config, runs SAC with
checkpoints (``<out>/<name>/``, orbax + ``config.json``) and metrics (JSONL, CSV,
TensorBoard, progress bar), and maps every expected failure to one line on stderr and exit 2.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import math
import os
import signal
import sys
import threading
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax

from ddhrl.checkpoint import (
    ACTOR_FILE,
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    from_json_value,
    write_actor,
)
from ddhrl.data import DataError
from ddhrl.metrics import MetricsLogger
from ddhrl.protocol import Env
from ddhrl.sac import NonFiniteError, SACConfig, TrainResult, make_train

EXPECTED_ERRORS = (DataError, CheckpointError, NonFiniteError, ValueError, OSError)


class Terminated(BaseException):
    """SIGTERM arrived: a trainer stopped at a chunk end, checkpointed; any other command where
    it was. Not an ``Exception``, so that no ``except Exception`` on the way swallows it."""


@contextlib.contextmanager
def stop_on_sigterm():
    """Yields ``stopped() -> bool``, True once SIGTERM arrived: a batch system's or
    ``timeout``'s kill then ends training at the next chunk end, checkpointed, instead of
    losing everything since the last periodic save. Off the main thread (no signals there),
    ``stopped`` stays False."""
    event = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event.is_set
        return
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: event.set())
    try:
        yield event.is_set
    finally:
        signal.signal(signal.SIGTERM, previous)


@dataclasses.dataclass(frozen=True)
class RunOptions:
    """How to run (not what to train): never part of the config a checkpoint must match."""

    out: Path
    resume: bool = False
    progress: bool = True
    time_limit: float | None = None
    """Seconds after which training stops at the next chunk end, checkpointed (see
    ``ddhrl.sac.make_train``); ``--resume`` continues."""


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
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="set any config field, dotted, value as JSON or a bare word "
                         "(e.g. --set sac.encoder=ego --set sac.hidden=[256,256]); repeatable")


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


def override(config, key: str, text: str, _whole: str | None = None):
    """``config`` with the dotted field ``key`` (e.g. ``sac.encoder``) set to ``text`` read as
    JSON (a bare word is a string) and converted to the field's type; the dataclasses' own
    checks run on the result."""
    whole = _whole or key  # errors name the key as the user typed it
    head, _, rest = key.partition(".")
    names = {f.name for f in dataclasses.fields(config) if f.init}
    if head not in names:
        raise ValueError(f"--set {whole}: {type(config).__name__} has no field {head!r}")
    if rest:
        inner = getattr(config, head)
        if not dataclasses.is_dataclass(inner):
            raise ValueError(f"--set {whole}: {head!r} is not a config section")
        value = override(inner, rest, text, whole)
    else:
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        hint = typing.get_type_hints(type(config))[head]
        try:  # strict: the value must be of the field's type (an int for a float is made one)
            value = from_json_value(hint, value, strict=True)
        except (TypeError, ValueError) as error:
            raise ValueError(f"--set {whole}: {error}") from None
    try:
        return dataclasses.replace(config, **{head: value})
    except TypeError as error:  # a config's own checks met a value of the wrong kind
        raise ValueError(f"--set {whole}: {error}") from None


def run_options(args: argparse.Namespace) -> RunOptions:
    if args.time_limit is not None and args.time_limit < 0:
        raise ValueError(f"--time-limit must be >= 0, got {args.time_limit}")
    out = args.out if args.out is not None else Path("runs") / args.preset
    return RunOptions(out=out, resume=args.resume, progress=args.progress,
                      time_limit=args.time_limit)


def train_sac(
    name: str,
    config,
    env: Env,
    options: RunOptions,
    *,
    eval_env: Env | None = None,
    show: Sequence[str] = (),
    auxiliary_fn=None,
    on_eval: Callable[[Any], Callable[[int, Any], Mapping[str, float]]] | None = None,
    select: str | None = None,
) -> TrainResult:
    """SAC on ``env`` with ``config.sac`` into ``options.out / name``.

    ``config`` is saved as ``config.json`` and must match on ``--resume`` (only
    ``sac.num_timesteps`` may change, to extend a run). ``config.save_every`` (env steps),
    ``config.keep`` and ``config.save_replay`` set the checkpoint cadence. ``on_eval`` is
    ``make_train``'s: ``on_eval(sac)`` returns the ``hook(step, state)`` of each evaluation.
    ``select``: one of its metrics, lower is better; every evaluation that improves on the
    run's best so far writes its actor to ``<run>/best/`` (``config.json``, the actor and
    ``about.json`` with the step and the metric), loadable like an exported policy.
    """
    run_dir = options.out / name
    # Every refusal comes before anything is written into the run directory.
    if options.resume and not (run_dir / CONFIG_FILE).is_file():
        raise CheckpointError(f"--resume: there is no checkpoint to resume in {run_dir}")
    if (run_dir / ACTOR_FILE).is_file():
        raise CheckpointError(f"{run_dir} holds an exported policy, not a training run; choose "
                              "another --out")
    with run_lock(run_dir):
        checkpointer = _open_checkpointer(run_dir, config, options)
        start = checkpointer.latest_step() or 0
        best = BestActor(run_dir / BEST, config, select) if select else None

        def eval_hooks(sac):
            evaluate = on_eval(sac)

            def hook(step: int, state) -> Mapping[str, float]:
                metrics = evaluate(step, state)
                if best is not None:
                    best.offer(step, metrics, state.learner.actor_params)
                return metrics

            return hook

        with MetricsLogger(run_dir, config.sac.num_timesteps, start_step=start, show=show,
                           progress=options.progress) as logger:
            def restored(step: int) -> None:
                print(f"{name}: resuming {run_dir} from step {step}", file=sys.stderr)
                if step != start:
                    logger.rewind(step)

            train = make_train(
                env, config.sac, logger, eval_env=eval_env, checkpointer=checkpointer,
                save_replay=config.save_replay, auxiliary_fn=auxiliary_fn,
                on_eval=eval_hooks if on_eval is not None else None, on_restore=restored,
            )
            try:
                with stop_on_sigterm() as stopped:
                    result = train(jax.random.PRNGKey(config.seed), resume=options.resume,
                                   time_limit=options.time_limit, stop=stopped)
            finally:
                checkpointer.close()
            if stopped():
                raise Terminated(
                    f"SIGTERM: stopped at env step {int(result.state.env_steps)}, checkpointed in "
                    f"{run_dir}; resume with --resume"
                )
            return result


@contextlib.contextmanager
def run_lock(run_dir: Path):
    """Holds a lock on the folder ``run_dir`` (``flock``: the kernel drops it with the process,
    so a killed run leaves no stale lock, and it writes no file), or raises ``CheckpointError``
    at once if another process holds it: two trainers on one run would delete each other's
    checkpoints."""
    run_dir.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(run_dir, os.O_RDONLY)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise CheckpointError(f"{run_dir} is being trained by another process; wait for it "
                                  "or choose another --out") from None
        yield
    finally:
        os.close(descriptor)


def _open_checkpointer(run_dir: Path, config, options: RunOptions) -> Checkpointer:
    """The run's checkpointer, after the refusals that need it (resume without a checkpoint, a
    fresh run over one, a saved config that differs), before anything is written."""
    checkpointer = Checkpointer(
        run_dir, config, save_every=config.save_every, keep=config.keep,
        mutable=("sac.num_timesteps",),
    )
    latest = checkpointer.latest_step()
    refusal = None
    if options.resume and latest is None:
        refusal = f"--resume: there is no checkpoint to resume in {run_dir}"
    if not options.resume and latest is not None:
        refusal = (f"{run_dir} already holds checkpoints up to step {latest}; pass --resume to "
                   "continue that run, or choose another --out")
    try:
        if refusal:
            raise CheckpointError(refusal)
        if (run_dir / CONFIG_FILE).is_file():
            checkpointer.check_config()
    except CheckpointError:
        checkpointer.close()
        raise
    return checkpointer


BEST = "best"


class BestActor:
    """The best-validated actor of a run in ``dest`` (see ``train_sac``'s ``select``)."""

    def __init__(self, dest: Path, config, metric: str):
        self.dest, self.config, self.metric = dest, config, metric
        about = dest / "about.json"
        self.value = json.loads(about.read_text())["value"] if about.is_file() else None

    def offer(self, step: int, metrics: Mapping[str, float], actor_params) -> bool:
        """Keep ``actor_params`` if ``metrics[self.metric]`` beats the best so far."""
        if self.metric not in metrics:
            raise ValueError(f"select: the evaluation has no metric {self.metric!r} "
                           f"(it has {sorted(metrics)})")
        value = float(metrics[self.metric])
        if math.isnan(value) or (self.value is not None and value >= self.value):
            return False
        write_actor(self.dest, self.config, actor_params,
                    {"step": int(step), "metric": self.metric, "value": value})
        self.value = value
        return True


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
