"""A training run of either trainer: SAC with checkpoints, metrics and the best actor kept.

``train_sac`` trains on an env under one frozen ``*TrainConfig`` (data/env/SAC/... configs
nested) into ``<out>/<name>/``: orbax checkpoints and ``config.json``, which ``--resume`` must
match; metrics (JSONL, CSV, TensorBoard, progress bar); with ``select``, the best-validated
actor in ``<run>/best/``. Beside it: ``RunOptions`` (how to run, never part of the config),
``override`` (one dotted ``--set`` field), ``run_lock`` (one trainer per run directory) and
``stop_on_sigterm``. The flags and the one-line errors are ``ddhrl.cli.common``'s.
"""

from __future__ import annotations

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

from ddhrl.core.checkpoint import (
    ACTOR_FILE,
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    from_json_value,
    write_actor,
)
from ddhrl.core.metrics import MetricsLogger
from ddhrl.core.protocol import Env
from ddhrl.sac import TrainResult, make_train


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
    trace: Path | None = None
    """A ``jax.profiler`` trace of the run's second chunk (its first without compilation)
    into this folder (``experiments.bench.profile`` summarises it)."""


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
                                   time_limit=options.time_limit, stop=stopped,
                                   trace_dir=options.trace)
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


