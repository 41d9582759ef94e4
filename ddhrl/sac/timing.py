"""Where a training process's seconds go: a timer per phase, with compilation apart.

JAX compiles lazily, inside whichever call first meets a new shape, so a phase's wall time
mixes its own work with compilation. ``PhaseTimer`` takes the compile seconds JAX reports
(``jax.monitoring``'s tracing, lowering and XLA-compile durations) out of the phase they fell
in and books them as ``compile``. The result is one number a phase, reported as
``time/<phase>`` metrics, which add up to the time measured.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

from jax import monitoring

PHASES = ("startup", "compile", "train", "eval", "log", "checkpoint")
"""``startup``: initial state or restore, and the replay prefill; ``train``: the training
chunks; ``eval``: evaluations and their hooks; ``log``: the progress function (metrics files,
TensorBoard, sketch grids); ``checkpoint``: saves; ``compile``: what JAX spent compiling in
any of them."""

_COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})
_compile_seconds = 0.0
_lock = threading.Lock()


def _on_duration(event: str, seconds: float, **_) -> None:
    global _compile_seconds
    if event in _COMPILE_EVENTS:
        with _lock:
            _compile_seconds += seconds


monitoring.register_event_duration_secs_listener(_on_duration)


def compile_seconds() -> float:
    """Seconds this process has spent tracing, lowering and compiling for XLA so far."""
    return _compile_seconds


class PhaseTimer:
    """Cumulative seconds a phase (``PHASES``), compile seconds booked apart."""

    def __init__(self):
        self.seconds = dict.fromkeys(PHASES, 0.0)

    @contextlib.contextmanager
    def phase(self, name: str) -> Iterator[None]:
        if name not in PHASES or name == "compile":
            raise ValueError(f"unknown phase {name!r}; choose from "
                             f"{', '.join(p for p in PHASES if p != 'compile')}")
        compiled, start = compile_seconds(), time.perf_counter()
        try:
            yield
        finally:
            spent = time.perf_counter() - start
            compiling = min(spent, compile_seconds() - compiled)
            self.seconds["compile"] += compiling
            self.seconds[name] += spent - compiling

    def metrics(self) -> dict[str, float]:
        return {f"time/{name}": seconds for name, seconds in self.seconds.items()}
