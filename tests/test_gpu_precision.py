"""The kinematics' and physics' matrix-product precision (``ddhrl.precision``).

On a GPU (``-m gpu``, on the device machine): the shipped pair deployed in MJX draws the tip
traces that native MuJoCo draws on the CPU, which JAX's default reduced-precision products
would not. On any machine: the switch traces both ways, and on a CPU, where every float32
product is full precision, changes nothing.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data, deploy, policy, precision, robot, rollout

TIP_TOLERANCE_MM = 0.1
"""``tests/test_native.py``'s bound on MJX against native MuJoCo tip traces."""
CPU = jax.devices("cpu")[0]


def _on_cpu(pair: policy.Pair) -> policy.Pair:
    return policy.Pair(*(p._replace(actor_params=jax.device_put(p.actor_params, CPU))
                         for p in pair))


def sketches(sim: str, config: rollout.RolloutConfig, limit: int) -> rollout.Sketches:
    """The shipped pair's sketches of ``limit`` builtin test targets: MJX on the default
    device, or native MuJoCo with everything else on the CPU."""
    pair = policy.load_pair("pretrained")
    targets = data.load("builtin:test", size=pair.commander.config.env.size, limit=limit)
    config = dataclasses.replace(config, sim=sim)
    if sim == "mjx":
        return deploy.Deployer(pair, config).evaluate(targets, batch=limit).sketches
    with jax.default_device(CPU):
        return deploy.Deployer(_on_cpu(pair), config).evaluate(targets, batch=limit).sketches


@pytest.mark.gpu
@pytest.mark.skipif(jax.default_backend() != "gpu", reason="needs a GPU (run on the device "
                    f"machine); JAX's backend here is {jax.default_backend()!r}")
@pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained")
def test_the_shipped_pair_in_mjx_on_the_gpu_draws_native_mujocos_tip_traces():
    config = rollout.RolloutConfig(strokes=8)
    on_gpu, native = sketches("mjx", config, 4), sketches("mujoco", config, 4)
    np.testing.assert_array_equal(on_gpu.executed, native.executed)
    gap_mm = 1000 * np.linalg.norm(on_gpu.tip_trace - native.tip_trace, axis=-1)
    assert gap_mm.max() <= TIP_TOLERANCE_MM, f"tip traces {gap_mm.max():.3f} mm apart"
    np.testing.assert_allclose(on_gpu.rel_l2_real, native.rel_l2_real, atol=0.01)


@pytest.fixture
def physics_precision():
    saved = precision.PHYSICS
    yield
    precision.PHYSICS = saved
    jax.clear_caches()


@pytest.mark.parametrize("physics", [None, "highest"])
def test_the_precision_switch_is_read_when_tracing(physics, physics_precision):
    precision.PHYSICS = physics
    q = jnp.asarray(robot.INITIAL_POSES[:2], jnp.float32)
    text = jax.jit(jax.vmap(robot.flange_pose)).lower(q).as_text()
    assert ("HIGHEST" in text) == (physics == "highest")


def test_the_precision_switch_changes_nothing_on_a_cpu(physics_precision):
    q = (np.random.default_rng(0).uniform(-1, 1, (64, 6)) * robot.JOINT_LIMITS).astype(np.float32)
    poses = []
    for physics in (None, "highest"):
        precision.PHYSICS = physics
        jax.clear_caches()
        poses.append(np.asarray(jax.jit(jax.vmap(robot.flange_pose))(jax.device_put(q, CPU))))
    np.testing.assert_array_equal(poses[0], poses[1])
