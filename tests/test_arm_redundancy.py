"""experiments/paper/arm_redundancy.py: its summaries on joint trajectories whose answers are
known, and its self-motion reference on the two arms."""

import numpy as np
import pytest

from experiments.paper import arm_redundancy as ar

LOWER, UPPER = np.array([-1.0, -2.0]), np.array([1.0, 0.5])


def trajectories():
    """Two sketches of 3 strokes, 2 joints. Sketch 0 runs all strokes; sketch 1 is stopped
    after its first stroke (its later states repeat, then one made-up far state that a
    protective stop's mask must hide)."""
    joints = np.array([
        [[0.0, 0.0], [0.2, -0.5], [0.4, -1.0], [0.7, -0.2]],
        [[0.1, 0.3], [-0.3, 0.4], [-0.3, 0.4], [5.0, -9.0]],
    ])
    executed = np.array([[1, 1, 1], [1, 0, 0]], float)
    return joints, executed


def test_drift_is_last_executed_minus_start_with_its_sign():
    joints, executed = trajectories()
    s = ar.joint_summary(joints, executed, LOWER, UPPER)
    # Drifts: sketch 0 (0.7, -0.2), sketch 1 (-0.4, 0.1).
    np.testing.assert_allclose(s["drift_mean"], [(0.7 - 0.4) / 2, (-0.2 + 0.1) / 2])
    np.testing.assert_allclose(s["drift_abs_mean"], [(0.7 + 0.4) / 2, (0.2 + 0.1) / 2])
    np.testing.assert_allclose(s["drift_abs_p95"], [0.4 + 0.95 * 0.3, 0.1 + 0.95 * 0.1])
    np.testing.assert_allclose(ar.last_state(joints, executed), [[0.7, -0.2], [-0.3, 0.4]])


def test_range_and_margin_to_the_nearer_limit_of_the_states_reached():
    joints, executed = trajectories()
    s = ar.joint_summary(joints, executed, LOWER, UPPER)
    np.testing.assert_allclose(s["range_mean"], [(0.7 + 0.4) / 2, (1.0 + 0.1) / 2])
    np.testing.assert_allclose(s["range_max"], [0.7, 1.0])
    # Joint 0: sketch 0 comes within 0.3 of +1, sketch 1 within 0.7 of -1 (its -0.3).
    # Joint 1: sketch 0 within 1.0 of -2 (its -1.0) and 0.5 of +0.5 (its 0.0): 0.5; sketch 1
    # within 0.1 of +0.5 (its 0.4).
    np.testing.assert_allclose(s["margin_min"], [0.3, 0.1])
    np.testing.assert_allclose(s["margin_mean"], [(0.3 + 0.7) / 2, (0.5 + 0.1) / 2])
    np.testing.assert_allclose(s["margin_start"], [min(1.0, 0.9), min(0.5, 0.2)])
    assert s["margin_side"] == [1, 1]


def test_margin_is_negative_past_a_limit_and_names_the_lower_one():
    joints = np.array([[[0.0, 0.0], [-1.2, 0.0]]])
    s = ar.joint_summary(joints, np.ones((1, 1)), LOWER, UPPER)
    np.testing.assert_allclose(s["margin_min"], [-0.2, 0.5])
    assert s["margin_side"][0] == -1
    # Each joint's own limits: the other joint's (-2, 0.5) would leave joint 0 0.5 rad.
    other = ar.joint_summary(joints, np.ones((1, 1)), LOWER[::-1], UPPER[::-1])
    np.testing.assert_allclose(other["margin_min"][0], 0.5)


def test_window_mean_counts_only_masked_strokes():
    values = np.array([[1.0, 2.0, 3.0, 4.0], [10.0, 20.0, 30.0, 40.0]])
    mask = np.array([[1, 1, 1, 1], [1, 0, 0, 0]])
    first, last = ar.window_mean(values, mask, window=2)
    assert first == pytest.approx((1 + 2 + 10) / 3)
    assert last == pytest.approx((3 + 4) / 2)
    assert np.isnan(ar.window_mean(values, np.zeros_like(mask), window=2)[0])


@pytest.mark.parametrize("name", ["ur5e", "panda"])
def test_self_motion_reference_keeps_the_flange_and_only_the_panda_moves(name):
    from ddhrl.stroker import robot as robots

    robot = robots.get(name)
    start = robot.initial_poses[4]
    end = robot.initial_poses[0] + 0.05 * np.sign(np.arange(robot.joint_count) % 2 - 0.5)
    reference = ar.self_motion_reference(robot, end, start)
    flange = [np.asarray(robot.flange_pose(q)) for q in (end, reference)]
    np.testing.assert_allclose(flange[0], flange[1], atol=1e-5)
    elbow = ar.body_positions(robot.model, np.stack([end, reference]), ar.ELBOW[name])
    offset = np.linalg.norm(elbow[0] - elbow[1])
    if name == "ur5e":
        assert offset < 1e-6
    else:
        # Nearer the start in joint space than where it ended.
        assert np.linalg.norm(reference - start) < np.linalg.norm(end - start)
