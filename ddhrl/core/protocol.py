"""The environment protocol shared by the Commander, the Stroker and our SAC.

We reuse Brax's ``Env`` ABC and ``State`` pytree (fields ``pipeline_state, obs, reward, done,
metrics, info``) rather than defining look-alikes: then ``brax.training.agents.sac.train``
accepts our envs as they are (it checks ``isinstance(env, brax.envs.Env)``), and our SAC, which
touches only ``obs, reward, done, metrics, info``, trains Brax and MuJoCo Playground envs too.

Conventions for ddhrl envs (after MuJoCo Playground):
  * ``default_config()`` returns the env's frozen config dataclass;
  * ``done`` is 1.0 on termination OR truncation; ``info["truncation"]`` is 1.0 on truncation
    only, so a learner bootstraps through time limits but not through terminal states;
  * raw reward terms go to ``metrics``; non-finite states set ``done``.
"""

import contextlib
import io

# Brax imports MJX, which prints two lines on stdout when its optional Warp backend is absent
# (ddhrl does not use it); every ddhrl module reaches Brax and MJX through here first
# (``ddhrl.core.protocol`` imports this module), so they are imported quietly, once.
with contextlib.redirect_stdout(io.StringIO()):
    from brax.envs.base import Env, State, Wrapper

__all__ = ["Env", "State", "Wrapper"]
