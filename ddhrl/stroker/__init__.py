"""The Stroker (paper §III-D): a UR5e holding a spring-mounted pen moves its tip to each of the
Commander's stroke ends. ``config`` holds its configs and presets, ``robot`` the arm's
kinematics, ``ik`` the analytic step, ``env`` the environment and Eq. 2, ``native`` MuJoCo's C
engine behind the same stroke, ``conditions`` the drawing surfaces and tools, ``train`` its
training."""

# MJX prints two lines on stdout when its optional Warp backend is absent; the protocol module
# imports Brax (and so MJX) quietly, and must come before any module here imports MJX.
from ddhrl.core import protocol as _protocol  # noqa: F401
