"""ddhrl: deep decoupled hierarchical RL for a robotic sketching agent."""

import contextlib
import io

# MJX prints two lines on stdout at import when its optional Warp backend is absent (ddhrl
# does not use it); importing it here first, quietly, keeps them out of every command's output.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx  # noqa: F401
