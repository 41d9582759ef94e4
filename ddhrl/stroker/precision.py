"""The matrix-product precision that the arm's kinematics and physics need.

On a GPU, JAX's default precision lets float32 matrix products run on reduced-precision
(TF32-class) tensor cores, which keep about three significant digits of each factor. Chained
through the arm's six links, the Gauss-Newton solve of the IK step (``ddhrl.stroker.ik``) and
MJX's kinematics and constraint solver, that is a sizeable share of the Stroker's
sub-millimetre accuracy. The networks (SAC, the discriminator) and the rasteriser stay at the
fast default: they learn through noise far larger than that rounding.

``physics_precision()`` wraps the narrowest code that needs full float32 products: forward
kinematics (``ddhrl.stroker.robot.Robot.link_frames``), the IK step, the MJX stroke and the
Stroker's reward terms (their xy cosine is read through an arccos, where rounding near 1 is
degrees). It must be active while JAX traces that code (a ``with`` in the function's body is), and
``PHYSICS`` is read each time it is entered, so ``precision.PHYSICS = None`` before jitting
gives the default back (the precision audit, ``experiments/paper/precision_audit.py``, compares
the two). On a CPU every float32 product is full precision already: the context changes nothing.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable

import jax

PHYSICS: str | None = "highest"
"""``jax.default_matmul_precision`` of kinematics and physics; None: JAX's (global) default."""


def physics_precision() -> contextlib.AbstractContextManager:
    """A context in which JAX traces matrix products at ``PHYSICS`` precision."""
    if PHYSICS is None:
        return contextlib.nullcontext()
    return jax.default_matmul_precision(PHYSICS)


def at_physics_precision(fn: Callable) -> Callable:
    """Decorator: ``fn`` runs (and so traces) inside ``physics_precision()``, entered at each
    call, so a change of ``PHYSICS`` reaches the next trace."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with physics_precision():
            return fn(*args, **kwargs)

    return wrapped
