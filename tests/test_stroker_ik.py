"""The analytic Stroker baseline (damped Gauss-Newton IK) reaches Eq. 2's targets."""

import jax.numpy as jnp
import numpy as np

from ddhrl import robot
from ddhrl.envs.stroker import StrokerConfig, goal_position
from experiments.baselines import stroker_ik


def test_ik_reaches_kinematic_goals():
    row = stroker_ik.evaluate("kinematic", arms=8, strokes=10)
    assert row["tip_error_mm"] < 0.5, row
    assert row["euler_error_deg"] < 1.0 and row["unsafe"] == 0.0, row


def test_ik_iterations_close_in_on_a_long_stroke():
    config = StrokerConfig(mode="kinematic")
    q = jnp.asarray(robot.INITIAL_POSES[4])
    goal = jnp.array([1.0, 1.0, 0.0])  # pen down, the square's far corner: 3.5 cm away
    flange = robot.flange_pose(q)
    tip, _ = robot.pressed_tip(robot.nominal_tip(flange), robot.pen_axis(flange))
    target = goal_position(tip, goal, config)

    def miss_mm(iterations):
        action = stroker_ik.ik_action(q, goal, config, iterations)
        assert float(jnp.max(jnp.abs(action))) <= 1.0 + 1e-6
        reached = stroker_ik.scored(q + config.max_joint_delta * action, config)
        return 10.0 * float(np.hypot(*(reached[:2] - target[:2] / config.distance_unit_m)))

    one, four = miss_mm(1), miss_mm(4)
    assert four < 0.05 and four < 0.5 * one, (one, four)
