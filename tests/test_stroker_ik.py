"""The analytic Stroker baseline (damped Gauss-Newton IK) reaches Eq. 2's targets."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.stroker import ik, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import StrokerEnv, goal_position
from experiments.baselines import stroker_ik
from experiments.paper import strokers

UR5E = robot.get("ur5e")



@pytest.mark.parametrize("name", ["ur5e", "panda"])
def test_ik_reaches_kinematic_goals(name):
    row = stroker_ik.evaluate("kinematic", arms=8, strokes=10, robot=name)
    assert row["tip_error_mm"] < 0.5, row
    assert row["euler_error_deg"] < 1.0 and row["unsafe"] == 0.0, row


@pytest.mark.slow
def test_ik_iterations_close_in_on_a_long_stroke():
    config = StrokerConfig(mode="kinematic")
    q = jnp.asarray(UR5E.initial_poses[4])
    goal = jnp.array([1.0, 1.0, 0.0])  # pen down, the square's far corner: 3.5 cm away
    flange = UR5E.flange_pose(q)
    tip, _ = robot.pressed_tip(UR5E.nominal_tip(flange), robot.pen_axis(flange))
    target = goal_position(tip, goal, config)

    def miss_mm(iterations):
        action = stroker_ik.ik_action(q, goal, config, iterations)
        assert float(jnp.max(jnp.abs(action))) <= 1.0 + 1e-6
        reached = ik.scored(q + config.max_joint_delta * action, config)
        return 10.0 * float(np.hypot(*(reached[:2] - target[:2] / config.distance_unit_m)))

    one, four = miss_mm(1), miss_mm(4)
    assert four < 0.05 and four < 0.5 * one, (one, four)


def test_ik_moves_the_other_joints_when_the_box_stops_one():
    # Pen down from hovering, at the square's far left corner, with a box that stops the
    # shoulder and the elbow: holding them and solving over the rest reaches the goal, where
    # clipping each step leaves it short.
    config = StrokerConfig(mode="kinematic", max_joint_delta=0.05)
    q = jnp.asarray(UR5E.initial_poses[4])
    goal = jnp.array([0.0, 1.0, 1.0])
    flange = UR5E.flange_pose(q)
    tip, _ = robot.pressed_tip(UR5E.nominal_tip(flange), robot.pen_axis(flange))
    target = goal_position(tip, goal, config)
    want = ik.wanted(target, config)

    def clipped_gauss_newton():
        dq = jnp.zeros(6)
        for _ in range(ik.ITERATIONS):
            jac = jax.jacfwd(ik.scored)(q + dq, config)
            error = want - ik.scored(q + dq, config)
            step = jac.T @ jnp.linalg.solve(jac @ jac.T + ik.DAMPING * jnp.eye(5), error)
            dq = jnp.clip(dq + step, -config.max_joint_delta, config.max_joint_delta)
        return dq

    dq = ik.ik_dq(q, target, config)
    assert float(jnp.max(jnp.abs(dq))) <= config.max_joint_delta + 1e-7
    cost = lambda d: float(jnp.sum((want - ik.scored(q + d, config)) ** 2))  # noqa: E731
    assert cost(dq) < 0.01 < 0.1 * cost(clipped_gauss_newton()), (cost(dq),
                                                                 cost(clipped_gauss_newton()))


@pytest.mark.slow  # a minute of native physics and deployment: an experiment's plumbing
def test_the_ik_step_alone_loads_as_a_stroker():
    ik_stroker = strokers.load_stroker(strokers.IK)
    env = StrokerEnv(dataclasses.replace(ik_stroker.config.env, n_substeps=2))
    assert env.config.action == "ik_residual" and env.config.residual_scale == 0.0
    state = env.reset(jax.random.PRNGKey(0))
    # Whatever the shipped actor outputs is scaled away.
    loc, _ = ik_stroker.networks.actor.apply(ik_stroker.actor_params, state.obs[None])
    acted = env.command(state, jnp.tanh(loc[0])).q_target
    np.testing.assert_allclose(acted, env.command(state, jnp.zeros(6)).q_target)
