"""Native MuJoCo strokes on the host's cores: the Stroker's physics without a GPU.

MJX on a CPU steps the scene orders of magnitude slower than MuJoCo's C engine, so on a
machine without a GPU the evaluation and deployment simulate strokes natively:
``NativeStrokes.execute`` runs a batch of strokes through ``mujoco.rollout`` (one ``MjData``
per thread, all of the host's cores) and hands back a batched ``StrokeResult``, exactly what
``StrokerEnv.execute`` returns under MJX; the policies and everything around the physics stay
jitted JAX (``StrokerEnv.command`` before, ``StrokerEnv.conclude`` after), and the loop over
strokes is a host loop.

Same scene, same stroke: the model is ``load_mj_model(config)`` (the XML, its solver settings,
the config's overrides, a drawing condition's ``scene`` fields), the servo targets ramp as in
``StrokerEnv._physics_stroke``, and a substep's record is the state after it. Between strokes
the arm's state is a ``NativeState`` (positions, velocities, servo targets); the solver's warm
start is not carried over (``mujoco.rollout`` does not return it); ``tests/test_native.py``
bounds how far that and float64 against MJX's float32 move the tip.

MuJoCo resets a simulation whose accelerations blow up (its ``mjWARN_BADQACC``) instead of
producing NaN as MJX does; such a stroke is detected by its clock jumping back and reported as
non-finite, so the env flags it unsafe exactly as under MJX.
"""

from __future__ import annotations

import copy
import functools
import os
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from ddhrl.stroker import conditions, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import NativeState, StrokerEnv, StrokeResult

_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS


def default_threads() -> int:
    """Threads for native strokes: the cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def stroke_result(arm: robot.Robot, qpos: jax.Array, qvel_end: jax.Array,
                  q_target: jax.Array) -> StrokeResult:
    """One stroke's ``StrokeResult`` from its positions after each substep ``qpos`` (S, n + 1),
    the final velocities and the servo targets it ended with (as
    ``StrokerEnv._physics_stroke``)."""
    n = arm.joint_count
    tips = jax.vmap(arm.scene_tip)(qpos)
    compression = qpos[-1, n]
    axis = robot.pen_axis(arm.flange_pose(qpos[-1, :n]))
    return StrokeResult(
        pipeline_state=NativeState(qpos=qpos[-1], qvel=qvel_end, ctrl=q_target),
        joints=qpos[:, :n],
        tips=tips,
        free_tip=tips[-1] - compression * axis,
        retraction=jnp.max(qpos[:, n]),
        angles=robot.pen_angles(axis),
    )


class NativeStrokes:
    """Batched native MuJoCo strokes for a ``StrokerEnv(config, sim="mujoco")``."""

    def __init__(
        self,
        env: StrokerEnv,
        scene: Mapping[str, np.ndarray] | None = None,
        threads: int | None = None,
    ):
        """``scene``: MuJoCo model fields to replace (a drawing condition's,
        ``ddhrl.stroker.conditions.scene_fields``); ``threads``: default all usable cores."""
        if env.sim != "mujoco":
            raise ValueError(f"NativeStrokes needs a StrokerEnv with sim='mujoco', got {env.sim!r}")
        self.env = env
        self.model = copy.deepcopy(env.mj_model)
        conditions.set_native_scene(
            self.model, {k: np.asarray(v) for k, v in (scene or {}).items()})
        self.threads = threads or default_threads()
        self._data = [mujoco.MjData(self.model) for _ in range(self.threads)]
        self._fractions = np.asarray(env._fractions, np.float64)
        nq, nv = self.model.nq, self.model.nv
        if mujoco.mj_stateSize(self.model, _STATE) != 1 + nq + nv:
            raise ValueError("the Stroker scene's state must be time, qpos and qvel only")
        self._qpos = slice(1, 1 + nq)
        self._qvel = slice(1 + nq, 1 + nq + nv)
        self._result = jax.jit(jax.vmap(functools.partial(stroke_result, env.robot)))

    def execute(
        self, pipeline_state: NativeState, q_target, active=None
    ) -> StrokeResult:
        """Strokes of a batch of arms in ``pipeline_state`` (leading axis B) to ``q_target``
        (B, n); arms where ``active`` (B,) is False are not simulated and stay as they are."""
        trace, qvel_end, target = self.simulate(
            pipeline_state.qpos, pipeline_state.qvel, pipeline_state.ctrl, q_target, active)
        return self._result(jnp.asarray(trace), jnp.asarray(qvel_end), jnp.asarray(target))

    def simulate(self, qpos, qvel, ctrl, q_target, active=None):
        """``execute``'s physics in NumPy: positions after each substep (B, S, n + 1), final
        velocities (B, n + 1) and the servo targets each arm ended with (B, n), float32."""
        qpos = np.asarray(qpos, np.float64)
        qvel = np.asarray(qvel, np.float64)
        ctrl = np.asarray(ctrl, np.float64)
        target = np.array(q_target, np.float64)  # a copy: held arms' targets are replaced
        n_arms, n_sub = len(qpos), len(self._fractions)
        trace = np.broadcast_to(qpos[:, None], (n_arms, n_sub, qpos.shape[1])).copy()
        qvel_end = qvel.copy()
        moving = np.arange(n_arms) if active is None else np.flatnonzero(np.asarray(active))
        held = np.setdiff1d(np.arange(n_arms), moving)
        target[held] = ctrl[held]
        if moving.size:
            start = np.concatenate([np.zeros((moving.size, 1)), qpos[moving], qvel[moving]], 1)
            ramp = self._fractions[None, :, None] * (target[moving] - ctrl[moving])[:, None]
            states, _ = mj_rollout.rollout(
                self.model, self._data[: min(self.threads, moving.size)], start,
                ctrl[moving][:, None] + ramp,
            )
            moved = states[..., self._qpos]
            # A reset after diverging accelerations restarts the clock: NaN from there on.
            clock = (np.arange(1, n_sub + 1) * self.model.opt.timestep)[None]
            diverged = np.maximum.accumulate(
                ~np.isclose(states[..., 0], clock, rtol=0, atol=0.25 * self.model.opt.timestep)
                | ~np.isfinite(moved).all(-1), axis=1,
            )
            moved[diverged] = np.nan
            trace[moving] = moved
            qvel_end[moving] = np.where(diverged[:, -1:], np.nan, states[:, -1, self._qvel])
        return (trace.astype(np.float32), qvel_end.astype(np.float32),
                target.astype(np.float32))


class NativeStrokerEnv(StrokerEnv):
    """A physics-mode ``StrokerEnv`` whose strokes are native MuJoCo called back from JAX
    (``jax.pure_callback``): ``step`` is jittable and vmappable like MJX's, so SAC trains and
    evaluates on it unchanged, at native speed on a CPU. The callback gets the whole vmapped
    batch at once and spreads it over the host's cores."""

    def __init__(self, config: StrokerConfig | None = None, threads: int | None = None):
        super().__init__(config, sim="mujoco")
        self.strokes = NativeStrokes(self, threads=threads)

    def with_scene(self, fields):
        raise NotImplementedError("a NativeStrokerEnv simulates the training scene only")

    def execute(self, pipeline_state: NativeState, q_target: jax.Array) -> StrokeResult:
        n_sub, n = len(self._fractions), self.robot.joint_count
        shapes = (jax.ShapeDtypeStruct((n_sub, n + 1), jnp.float32),
                  jax.ShapeDtypeStruct((n + 1,), jnp.float32),
                  jax.ShapeDtypeStruct((n,), jnp.float32))
        trace, qvel_end, target = jax.pure_callback(
            self._simulate_batch, shapes, pipeline_state.qpos, pipeline_state.qvel,
            pipeline_state.ctrl, q_target, vmap_method="expand_dims",
        )
        return stroke_result(self.robot, trace, qvel_end, target)

    def _simulate_batch(self, qpos, qvel, ctrl, q_target):
        # Under vmap the arrays have leading batch axes (size 1 where an argument was not
        # batched): flatten them into one batch of arms and restore them after.
        lead = np.broadcast_shapes(qpos.shape[:-1], qvel.shape[:-1], ctrl.shape[:-1],
                                   q_target.shape[:-1])
        arms = [np.broadcast_to(a, lead + a.shape[-1:]).reshape(-1, a.shape[-1])
                for a in (qpos, qvel, ctrl, q_target)]
        trace, qvel_end, target = self.strokes.simulate(*arms)
        return (trace.reshape(lead + trace.shape[1:]), qvel_end.reshape(lead + qvel_end.shape[1:]),
                target.reshape(lead + target.shape[1:]))
