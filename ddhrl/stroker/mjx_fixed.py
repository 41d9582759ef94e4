"""MJX's step with its Newton solver unrolled to a fixed number of iterations.

``mjx.step`` runs the constraint solver in a ``lax.while_loop`` that stops early once the cost
stops improving. On a GPU each turn of that loop waits for its condition to reach the host, and
at a deployment's batch sizes those waits, not arithmetic, set the step's time: a single solver
iteration, which needs no loop, is much faster (``experiments/bench/mjx.py``'s
``iterations=1``), but lets a pen pressed past its travel sink into the paper, so the scene
keeps two (``xml/ur5e_pen.xml``). ``step`` takes the scene's ``iterations`` as straight-line
code instead: ``mjx.forward`` with a one-iteration solve, then each further Newton iteration as
another one-iteration solve warm-started from the last acceleration, then the scene's
integrator. It is the same physics as ``mjx.step`` to float
rounding, except that every arm always takes all its iterations (the loop lets converged arms
stop, which changes their acceleration by less than the solver's tolerance).

MJX has no public one-iteration solve, so this calls ``mujoco.mjx._src.solver.solve``;
``tests/test_scene.py`` checks the result against ``mjx.step`` at the pinned MJX version.
"""

from __future__ import annotations

import mujoco
from mujoco import mjx
from mujoco.mjx._src import solver as _solver

_INTEGRATE = {
    int(mujoco.mjtIntegrator.mjINT_EULER): mjx.euler,
    int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST): mjx.implicit,
}


def step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step(m, d)`` with exactly ``m.opt.iterations`` Newton iterations, no loop."""
    integrate = _INTEGRATE.get(int(m.opt.integrator))
    if integrate is None:
        raise ValueError(f"mjx_fixed.step: integrator {m.opt.integrator} is not supported "
                         "(Euler and implicitfast are)")
    if m.nsensor:
        raise ValueError("mjx_fixed.step: a model with sensors is not supported")
    one = m.replace(opt=m.opt.replace(iterations=1))
    d = mjx.forward(one, d)
    if d._impl.efc_J.size:  # no constraint rows: forward took qacc_smooth, nothing to solve
        for _ in range(m.opt.iterations - 1):
            d = _solver.solve(one, d.replace(qacc_warmstart=d.qacc))
    return integrate(m, d)
