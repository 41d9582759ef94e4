"""Non-learned Commander baselines for the side-by-side table: random policy and greedy search
(``stroker_ik`` is the Stroker's: analytic inverse kinematics).

Each baseline is a pure ``sketch(env, target, key, ...) -> State`` that plays one full episode
of ``env`` (a ``CommanderEnv``) on one target and returns the final state, whose
``metrics["rel_l2"]`` is computed exactly as in training; ``sketch_targets`` maps it over a
target stack. ``python -m experiments.baselines.run`` prints the table.
"""

from __future__ import annotations

from collections.abc import Callable

import jax

from ddhrl.core.protocol import State

SketchFn = Callable[[jax.Array, jax.Array], State]
"""``(target (H, W), key) -> final State`` of one episode."""


def sketch_targets(
    sketch: SketchFn, targets: jax.Array, key: jax.Array, batch_size: int | None = None
) -> State:
    """Final states of ``sketch`` on every target ``(N, H, W)``, vmapped ``batch_size`` at a time.

    Jit the result (e.g. ``jax.jit(functools.partial(sketch_targets, sketch, batch_size=64))``);
    ``batch_size`` bounds memory (greedy search holds ``K`` candidate canvases per target).
    """
    keys = jax.random.split(key, targets.shape[0])
    return jax.lax.map(lambda tk: sketch(*tk), (targets, keys), batch_size=batch_size)
