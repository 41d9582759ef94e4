"""What the Stroker's forward kinematics costs: ``ddhrl.stroker.robot``'s chain against
``mjx.kinematics`` of the same scene, inside the work the training step traces.

Both compute MuJoCo's kinematics of the arm's model: the chain from the compiled model's body
offsets and hinge axes, one 4 x 4 product a link; MJX's every body, site and geom of the scene
from quaternions. Workloads, each one jitted call over ``--batch`` joint vectors near the
initial poses:

  * ``fk``: the flange pose of every arm;
  * ``jacobian``: the Jacobian and value of what Eq. 2 scores (``ddhrl.stroker.ik.scored``): one
    iteration of the IK step, which takes four and three backtracking evaluations each;
  * ``step``: one kinematic-mode env step of the shipped Stroker's action (the IK step plus a
    residual), every forward kinematics of it (IK, stroke, observation, safety) by either path.

Each row also gives the largest difference between the two paths' flange positions (m).

    python -m experiments.bench.kinematics [--robot ur5e] [--batch 256] [--out FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from ddhrl.stroker import arms, ik, robot
from ddhrl.stroker.config import PRESETS
from ddhrl.stroker.env import StrokerEnv
from experiments.common import machine_info, print_table, time_call, write_json


class MjxRobot(robot.Robot):
    """``base`` with its link frames from ``mjx.kinematics`` of its model."""

    def __init__(self, base: robot.Robot):
        self.__dict__.update(base.__dict__)
        self._mx = mjx.put_model(base.model)
        self._data0 = mjx.make_data(self._mx)
        self._bodies = np.array([base.model.joint(name).bodyid[0]
                                 for name in base.arm.joint_names])

    def link_frames(self, q: jax.Array) -> jax.Array:
        qpos = jnp.concatenate([q, jnp.zeros(1, q.dtype)])
        data = mjx.kinematics(self._mx, self._data0.replace(qpos=qpos))
        n = len(self._bodies)
        poses = jnp.tile(jnp.eye(4, dtype=q.dtype), (n + 1, 1, 1))
        poses = poses.at[1:, :3, :3].set(data.xmat[self._bodies])
        return poses.at[1:, :3, 3].set(data.xpos[self._bodies])


def workloads(arm: robot.Robot, config, env: StrokerEnv):
    """name -> a jitted function of ``(q, goal, action)`` batches."""
    scored = jax.jacfwd(lambda q: (ik.scored(q, config),) * 2, has_aux=True)

    def step(q, goal, action):
        state = env.reset(jax.random.PRNGKey(0))
        state = state.replace(pipeline_state=q, obs=env.observe(q, goal))
        return env.step(state, action).obs

    return {
        "fk": jax.jit(jax.vmap(lambda q, goal, action: arm.flange_pose(q))),
        "jacobian": jax.jit(jax.vmap(lambda q, goal, action: scored(q))),
        "step": jax.jit(jax.vmap(step)),
    }


def bench(name: str, batch: int, seed: int = 0) -> list[dict]:
    config = dataclasses.replace(PRESETS["residual"].env, mode="kinematic", robot=name)
    chain = robot.of(config)
    paths = {"chain": chain, "mjx": MjxRobot(chain)}
    rng = np.random.default_rng(seed)
    poses = chain.initial_poses[rng.integers(0, arms.INITIAL_POSE_COUNT, batch)]
    q = jnp.asarray(poses + rng.uniform(-0.1, 0.1, poses.shape), jnp.float32)
    goal = jnp.asarray(rng.uniform(0, 1, (batch, 3)), jnp.float32)
    action = jnp.asarray(rng.uniform(-1, 1, (batch, chain.joint_count)), jnp.float32)
    times, flanges = {}, {}
    for path, arm in paths.items():
        # Every forward kinematics the env and the IK step trace goes through ``arm``.
        with mock.patch.object(robot, "of", lambda _config, arm=arm: arm):
            env = StrokerEnv(config)
            env.robot = arm
            for work, fn in workloads(arm, config, env).items():
                times[path, work] = time_call(fn, q, goal, action)
            flanges[path] = np.asarray(jax.jit(jax.vmap(arm.flange_pose))(q))
    gap = float(np.abs(flanges["chain"][:, :3, 3] - flanges["mjx"][:, :3, 3]).max())
    return [{"robot": name, "batch": batch, "workload": work,
             "chain_ms": 1e3 * times["chain", work], "mjx_ms": 1e3 * times["mjx", work],
             "mjx_over_chain": times["mjx", work] / times["chain", work],
             "flange_gap_m": gap} for work in ("fk", "jacobian", "step")]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default=",".join(arms.ARMS), help="comma-separated arms")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--out", default="runs/bench/bench_kinematics.json")
    args = ap.parse_args(argv)
    rows = [row for name in args.robot.split(",") for row in bench(name, args.batch)]
    print_table(rows, ["robot", "batch", "workload", "chain_ms", "mjx_ms", "mjx_over_chain",
                       "flange_gap_m"])
    write_json(args.out, {"meta": machine_info(), "rows": rows})


if __name__ == "__main__":
    main()
