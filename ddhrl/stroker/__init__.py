"""The Stroker (paper §III-D): SAC that moves an arm (a UR5e by default) holding a spring-mounted
pen so that its tip reaches each of the Commander's stroke ends, one stroke a step, rewarded by
Eq. 2.

* ``config``: its configs (env, physics, reward scales, training run) and presets.
* ``arms``: the arms, each a small spec beside its scene, and what they share (table, pen).
* ``robot``: an arm's kinematics from its MuJoCo model, in JAX, and its initial poses.
* ``ik``: the analytic (damped Gauss-Newton) inverse-kinematics step of one stroke.
* ``env``: the environment (``StrokerEnv``) and Eq. 2.
* ``native``: MuJoCo's C engine behind the same stroke, for machines without a GPU.
* ``mjx_fixed``: MJX's step with a fixed number of solver iterations, no loop.
* ``precision``: the matrix-product precision kinematics and physics are traced at.
* ``conditions``: drawing conditions, a tool on a surface.
* ``train``: its training (``run``).
"""

# MJX prints two lines on stdout when its optional Warp backend is absent; the protocol module
# imports Brax (and so MJX) quietly, and must come before any module here imports MJX.
from ddhrl.core import protocol as _protocol  # noqa: F401
