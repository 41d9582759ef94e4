"""The kinematics' and physics' matrix-product precision (``ddhrl.stroker.precision``).

On a GPU (``-m gpu``, on the device machine): the shipped Stroker's strokes in MJX on the GPU
are native MuJoCo's on the CPU, and deployed under the shipped Commander it reaches its goals
as closely as on the CPU, which JAX's default reduced-precision products would not. Whole
closed-loop sketches are not compared trace by trace across machines: the Commander's networks
run at the fast default, and a rounding apart in one of its actions is another stroke. On any
machine: the switch traces both ways, and on a CPU, where every float32 product is full
precision, changes nothing.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import precision, robot
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.native import NativeStrokerEnv

UR5E = robot.get("ur5e")


TIP_TOLERANCE_MM = 0.1
"""``tests/test_native.py``'s bound on MJX against native MuJoCo tip traces."""
TRACKING_TOLERANCE_MM = 0.02
"""How much farther from its goals the shipped Stroker may end a stroke on the GPU than on the
CPU, on average (a fraction of its error there)."""
CPU = jax.devices("cpu")[0]


def _on_cpu(pair: policy.Pair) -> policy.Pair:
    return policy.Pair(*(p._replace(actor_params=jax.device_put(p.actor_params, CPU))
                         for p in pair))


def strokes(env: StrokerEnv, keys, actions, device) -> np.ndarray:
    """Tip traces (strokes, arms, substeps, 3) of ``actions`` from ``env``'s resets."""
    with jax.default_device(device):
        state = jax.vmap(env.reset)(jax.device_put(keys, device))
        step = jax.jit(jax.vmap(env.step))
        traces = []
        for action in actions:
            state = step(state, jax.device_put(action, device))
            traces.append(np.asarray(state.info["tip_trace"]))
    return np.stack(traces)


@pytest.mark.gpu
@pytest.mark.skipif(jax.default_backend() != "gpu", reason="needs a GPU (run on the device "
                    f"machine); JAX's backend here is {jax.default_backend()!r}")
@pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained")
def test_the_shipped_strokers_strokes_in_mjx_on_the_gpu_are_native_mujocos():
    config = policy.load_stroker(policy.PRETRAINED / "stroker").config.env
    keys = jax.random.split(jax.random.PRNGKey(3), 8)
    # Small actions: strokes the Stroker takes, not crashes whose contacts amplify rounding.
    actions = jnp.asarray(np.random.default_rng(0).uniform(-0.3, 0.3, (3, 8, 6)), jnp.float32)
    on_gpu = strokes(StrokerEnv(config, sim="mjx"), keys, actions, jax.devices()[0])
    native = strokes(NativeStrokerEnv(config), keys, actions, CPU)
    gap_mm = 1000 * np.abs(on_gpu - native).max()
    assert gap_mm <= TIP_TOLERANCE_MM, f"tip traces {gap_mm:.3f} mm apart"


@pytest.mark.gpu
@pytest.mark.skipif(jax.default_backend() != "gpu", reason="needs a GPU (run on the device "
                    f"machine); JAX's backend here is {jax.default_backend()!r}")
@pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained")
def test_the_shipped_pair_in_mjx_on_the_gpu_tracks_its_goals_as_on_the_cpu():
    pair = policy.load_pair("pretrained")
    targets = data.load("builtin:test", size=pair.commander.config.env.size, limit=16)
    config = rollout.RolloutConfig(strokes=20)
    on_gpu = deploy.Deployer(pair, dataclasses.replace(config, sim="mjx")).evaluate(targets)
    with jax.default_device(CPU):
        native = deploy.Deployer(_on_cpu(pair), dataclasses.replace(config, sim="mujoco")
                                 ).evaluate(targets)
    gpu_mm, cpu_mm = on_gpu.metrics["pos_error_mm"], native.metrics["pos_error_mm"]
    assert gpu_mm <= cpu_mm + TRACKING_TOLERANCE_MM, (gpu_mm, cpu_mm)


@pytest.fixture
def physics_precision():
    saved = precision.PHYSICS
    yield
    precision.PHYSICS = saved
    jax.clear_caches()


@pytest.mark.parametrize("physics", [None, "highest"])
def test_the_precision_switch_is_read_when_tracing(physics, physics_precision):
    precision.PHYSICS = physics
    q = jnp.asarray(UR5E.initial_poses[:2], jnp.float32)
    text = jax.jit(jax.vmap(UR5E.flange_pose)).lower(q).as_text()
    assert ("HIGHEST" in text) == (physics == "highest")


def test_the_precision_switch_changes_nothing_on_a_cpu(physics_precision):
    q = (np.random.default_rng(0).uniform(-1, 1, (64, 6)) * UR5E.upper).astype(np.float32)
    poses = []
    for physics in (None, "highest"):
        precision.PHYSICS = physics
        jax.clear_caches()
        poses.append(np.asarray(jax.jit(jax.vmap(UR5E.flange_pose))(jax.device_put(q, CPU))))
    np.testing.assert_array_equal(poses[0], poses[1])
