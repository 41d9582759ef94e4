"""The Stroker env: goal geometry, Eq. 2 reward, blocks of 100 goals, unsafe resets, physics."""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import AutoResetWrapper

from ddhrl.core.checkpoint import from_jsonable, to_jsonable
from ddhrl.core.geometry import DRAWING_HALF_SIZE, Geometry
from ddhrl.stroker import arms, ik, robot
from ddhrl.stroker.config import PRESETS, PhysicsOptions, StrokerConfig, StrokerTrainConfig
from ddhrl.stroker.env import (
    StrokerEnv,
    combine_reward,
    goal_position,
    mode_disagreement,
    reward_terms,
    stroke_both_modes,
)

UR5E = robot.get("ur5e")

N_SUBSTEPS = 8
CONFIG = StrokerConfig(n_substeps=N_SUBSTEPS)
PREFERRED = jnp.asarray(UR5E.arm.preferred_pen_angles, jnp.float32)


@pytest.fixture(scope="module")
def env():
    return StrokerEnv(CONFIG)


@pytest.fixture(scope="module")
def reset(env):
    return jax.jit(jax.vmap(env.reset))


@pytest.fixture(scope="module")
def step(env):
    return jax.jit(jax.vmap(env.step))


def tip_height_gradient(q):
    return jax.grad(lambda q: UR5E.nominal_tip(UR5E.flange_pose(q))[2])(q)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"mode": "dynamic"}, "mode"),
        ({"n_substeps": 0}, "n_substeps"),
        ({"target_ramp": 1.5}, "target_ramp"),
        ({"geometry": Geometry(canvas_px=21, metres_per_px=0.01)}, "not this build's"),
        ({"goals_per_block": 0}, "goals_per_block"),
        ({"press_depth": arms.PEN_TRAVEL}, "press_depth"),
    ],
)
def test_config_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        StrokerConfig(**kwargs)


def test_physics_options_reject_unknown_solver():
    with pytest.raises(ValueError, match="solver"):
        PhysicsOptions(solver="pgs")


def test_goal_position_follows_the_commander_square():
    start = jnp.array([*UR5E.drawing_centre, arms.LIFT], jnp.float32)
    step_m = CONFIG.half_size_px * CONFIG.metres_per_px
    right_down = goal_position(start, jnp.array([1.0, 1.0, 0.5]), CONFIG)
    down = jnp.array([step_m, 0, -arms.LIFT - CONFIG.press_depth])
    np.testing.assert_allclose(right_down, start + down, atol=1e-6)
    # dy = 1 is the square's top: up on the canvas, away from the robot (world +y).
    top_lifted = goal_position(start, jnp.array([0.0, 0.5, 1.0]), CONFIG)
    np.testing.assert_allclose(top_lifted, start + jnp.array([0, step_m, 0]), atol=1e-6)
    # Like the Commander's stroke, the target is clipped to the drawing area.
    edge = start.at[0].set(UR5E.drawing_centre[0] + DRAWING_HALF_SIZE)
    clipped = goal_position(edge, jnp.array([1.0, 1.0, 0.0]), CONFIG)
    np.testing.assert_allclose(clipped[0], edge[0], atol=1e-6)
    np.testing.assert_allclose(clipped[1], edge[1] - step_m, atol=1e-6)


def test_perfect_reach_earns_the_maximum_reward():
    start = jnp.array([0.01, 0.45, arms.LIFT])
    goal = start + jnp.array([0.02, -0.01, -arms.LIFT])
    terms = reward_terms(goal, start, goal, PREFERRED, CONFIG)
    np.testing.assert_allclose([terms[k] for k in terms], [0.0, 1.0, 0.0, 0.0], atol=1e-6)
    # Distance and orientation only cost, the cosine is at most 1: 5 is the best reward.
    np.testing.assert_allclose(combine_reward(terms, CONFIG.reward_scales), 5.0, atol=1e-5)


def test_pressing_deeper_than_asked_costs_reward(env, reset, step):
    """The pen tip stays on the paper however hard the arm presses; the reward reads the
    tip's free height instead, so pressing 6 mm past ``press_depth`` costs Eq. 2's z term."""
    state = reset(jax.random.split(jax.random.key(3), 2))
    q0 = state.obs[0, :6]
    grad = tip_height_gradient(q0)
    free_z0 = UR5E.nominal_tip(UR5E.flange_pose(q0))[2]

    def press(depth):  # joint move that lowers the free tip to ``depth`` below the surface
        dq = (arms.SURFACE_Z - depth - free_z0) * grad / jnp.sum(grad**2)
        return dq / CONFIG.max_joint_delta

    actions = jnp.stack([press(CONFIG.press_depth), press(CONFIG.press_depth + 0.006)])
    assert float(jnp.max(jnp.abs(actions))) < 1.0
    goal = jnp.array([1.0, 0.5, 0.5])  # pen down where it is
    state = state.replace(obs=state.obs.at[:, :6].set(q0).at[:, 6:].set(goal),
                          pipeline_state=jnp.broadcast_to(q0, (2, 6)))
    nxt = step(state, actions)
    np.testing.assert_array_equal(nxt.metrics["unsafe"], [0, 0])
    np.testing.assert_allclose(nxt.info["tip_trace"][:, -1, 2], arms.SURFACE_Z, atol=1e-6)
    np.testing.assert_array_equal(nxt.info["tip_contact"][:, -1], [1, 1])
    distance = nxt.metrics["reward/distance"]
    # Both tips rest on the paper with ~1.5 mm of xy error (linearised moves); a surface-clamped
    # height would score them alike, the free height adds 6 mm of z (sqrt(5) * 0.6 alone).
    assert float(distance[1] - distance[0]) > 0.5, distance
    assert float(nxt.reward[0]) > float(nxt.reward[1])


def test_reward_terms_weigh_errors_as_eq2_in_centimetres():
    start = jnp.zeros(3)
    goal = jnp.array([0.02, 0.0, 0.0])
    one_mm_x = reward_terms(goal, start, goal + jnp.array([0.001, 0, 0]), PREFERRED, CONFIG)
    np.testing.assert_allclose(one_mm_x["distance"], 0.1, rtol=1e-5)
    one_mm_z = reward_terms(goal, start, goal + jnp.array([0, 0, 0.001]), PREFERRED, CONFIG)
    np.testing.assert_allclose(one_mm_z["distance"], 0.1 * np.sqrt(5.0), rtol=1e-5)
    backwards = reward_terms(goal, start, -goal, PREFERRED, CONFIG)
    np.testing.assert_allclose(backwards["direction"], -1.0, atol=1e-6)
    tilted = reward_terms(goal, start, goal, PREFERRED + jnp.array([0.03, 0.04]), CONFIG)
    np.testing.assert_allclose(tilted["orientation"], 0.05, rtol=1e-5)
    # Eq. 2's orientation weight: 0.05 rad of tilt costs 0.05.
    np.testing.assert_allclose(combine_reward(tilted, CONFIG.reward_scales), 5.0 - 0.05, rtol=1e-5)
    reward = combine_reward(one_mm_x, CONFIG.reward_scales)
    np.testing.assert_allclose(reward, -10 * 0.1 + 5.0, rtol=1e-5)


def test_the_tilt_band_costs_nothing_inside_and_is_off_by_default():
    start, goal = jnp.zeros(3), jnp.array([0.02, 0.0, 0.0])
    banded = dataclasses.replace(
        CONFIG, tilt_tolerance_deg=10.0,
        reward_scales=dataclasses.replace(CONFIG.reward_scales, tilt_excess=-20.0),
    )
    inside = PREFERRED + jnp.radians(jnp.array([6.0, 0.0]))
    outside = PREFERRED + jnp.radians(jnp.array([30.0, 0.0]))
    for angles, excess in ((inside, 0.0), (outside, np.radians(20.0))):
        terms = reward_terms(goal, start, goal, angles, banded)
        np.testing.assert_allclose(terms["tilt_excess"], excess, atol=1e-6)
        # Eq. 2 as written (the default scales) ignores the band; the banded reward adds it.
        plain = combine_reward(terms, CONFIG.reward_scales)
        np.testing.assert_allclose(plain, 5.0 - terms["orientation"], rtol=1e-5)
        np.testing.assert_allclose(combine_reward(terms, banded.reward_scales),
                                   plain - 20.0 * excess, rtol=1e-5, atol=1e-6)


def test_reset_and_step_shapes(env, reset, step):
    state = reset(jax.random.split(jax.random.key(0), 3))
    assert state.obs.shape == (3, env.observation_size) == (3, 9)
    assert np.all((state.obs[:, 6:] >= 0) & (state.obs[:, 6:] <= 1))
    nxt = step(state, jnp.zeros((3, env.action_size)))
    assert nxt.reward.shape == nxt.done.shape == (3,)
    assert nxt.info["tip_trace"].shape == (3, N_SUBSTEPS, 3)
    assert nxt.info["tip_contact"].shape == (3, N_SUBSTEPS)
    assert nxt.info["joint_trace"].shape == (3, N_SUBSTEPS, 6)
    np.testing.assert_allclose(nxt.info["joint_trace"][:, -1], env.joint_angles(nxt.pipeline_state))
    assert set(nxt.metrics) == set(state.metrics)
    assert jax.tree.structure(nxt) == jax.tree.structure(state)


def test_kinematic_features_locate_the_pen_the_target_and_the_wrist(step):
    env = StrokerEnv(dataclasses.replace(CONFIG, kinematic_features=True))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(3), 4))
    assert state.obs.shape == (4, env.observation_size) == (4, 24)
    q, goal, features = state.obs[:, :6], state.obs[:, 6:9], np.asarray(state.obs[:, 9:])
    # The initial poses hover over the drawing area.
    centre = np.array([*UR5E.drawing_centre, arms.SURFACE_Z])
    tip = centre + DRAWING_HALF_SIZE * features[:, :3]
    pen = jax.vmap(env.pen_tip)(state.pipeline_state)
    flanges = jax.vmap(UR5E.flange_pose)(q)
    free = jax.vmap(UR5E.nominal_tip)(flanges)
    # The tip as the reward scores it: the pen's xy, the free tip's height.
    np.testing.assert_allclose(tip[:, :2], pen[:, :2], atol=1e-6)
    np.testing.assert_allclose(tip[:, 2], free[:, 2], atol=1e-6)
    assert np.all(np.abs(features[:, :2]) < 1)
    target = tip + CONFIG.half_size_px * CONFIG.metres_per_px * features[:, 3:6]
    expected = jax.vmap(lambda t, g: goal_position(t, g, CONFIG))(pen, goal)
    np.testing.assert_allclose(target, expected, atol=1e-6)
    np.testing.assert_allclose(features[:, 6:].reshape(4, 3, 3), flanges[:, :3, :3], atol=1e-6)
    # The next observation is the reached state's, for the next goal; the paper's env agrees
    # on the stroke itself.
    nxt = jax.jit(jax.vmap(env.step))(state, jnp.full((4, 6), 0.3))
    plain = step(state.replace(obs=state.obs[:, :9]), jnp.full((4, 6), 0.3))
    np.testing.assert_allclose(nxt.obs[:, :9], plain.obs, atol=1e-6)
    np.testing.assert_allclose(nxt.reward, plain.reward, atol=1e-5)
    reached_tip = nxt.obs[:, 9:12] * DRAWING_HALF_SIZE + centre
    np.testing.assert_allclose(reached_tip[:, :2], plain.info["tip_trace"][:, -1, :2], atol=1e-6)
    # A pen pushed into the paper shows how deep: the pressed tip rests on the surface, the
    # observed height is the free tip's, ~5 mm below it here.
    q_pressed = jnp.asarray(UR5E.initial_poses[0]).at[1].add(0.05)
    pressed = env.init_pipeline(q_pressed)
    height = env.observe(pressed, goal[0])[11] * DRAWING_HALF_SIZE
    assert abs(float(env.pen_tip(pressed)[2]) - arms.SURFACE_Z) < 1e-6
    assert -0.007 < float(height) < -0.004


def test_reset_samples_the_initial_poses(reset):
    state = reset(jax.random.split(jax.random.key(1), 64))
    q = np.asarray(state.obs[:, :6])
    dist = np.abs(q[:, None, :] - UR5E.initial_poses[None]).max(-1)
    assert np.all(dist.min(1) < 1e-6)
    assert len(set(dist.argmin(1))) >= 7


def test_zero_action_hovering_goal_is_reached(reset, step):
    state = reset(jax.random.split(jax.random.key(2), 3))
    # Pen up, no displacement: the target is where the tip already hovers.
    state = state.replace(obs=state.obs.at[:, 6:].set(jnp.array([0.0, 0.5, 0.5])))
    nxt = step(state, jnp.zeros((3, 6)))
    assert np.all(nxt.metrics["tip_error_mm"] < 0.3)
    assert np.all(nxt.metrics["euler_error_deg"] < 0.05)
    assert np.all(nxt.metrics["unsafe"] == 0) and np.all(nxt.done == 0)
    np.testing.assert_allclose(nxt.obs[:, :6], state.obs[:, :6])


def test_trace_follows_forward_kinematics_to_the_reached_tip(reset, step):
    state = reset(jax.random.split(jax.random.key(3), 3))
    action = 0.3 * jax.random.uniform(jax.random.key(4), (3, 6), minval=-1, maxval=1)
    nxt = step(state, action)
    for i in range(3):
        q1 = nxt.obs[i, :6]
        np.testing.assert_allclose(q1, state.obs[i, :6] + CONFIG.max_joint_delta * action[i])
        flange = UR5E.flange_pose(q1)
        tip, _ = robot.pressed_tip(UR5E.nominal_tip(flange), robot.pen_axis(flange))
        np.testing.assert_allclose(nxt.info["tip_trace"][i, -1], tip, atol=1e-6)
        start = UR5E.nominal_tip(UR5E.flange_pose(state.obs[i, :6]))
        np.testing.assert_allclose(nxt.info["stroke_start"][i], start, atol=1e-6)
        steps = np.linalg.norm(np.diff(nxt.info["tip_trace"][i], axis=0), axis=-1)
        assert steps.max() < 0.02  # a continuous path, not a jump


def test_blocks_end_after_100_goals_and_autoreset_restarts_them(env):
    wrapped = AutoResetWrapper(env)
    first = wrapped.reset(jax.random.key(5))
    # Back and forth about the base and the pen axis: the arm moves every stroke, the tip
    # keeps its height, and the block runs its full length.
    swing = jnp.array([0.5, 0, 0, 0, 0, 0.5])
    actions = swing * (-1.0) ** jnp.arange(CONFIG.goals_per_block)[:, None]

    def body(state, action):
        state = wrapped.step(state, action)
        record = (state.done, state.info["truncation"], state.info["goal_index"], state.obs[:6])
        return state, record

    last, (done, truncation, goal_index, q) = jax.jit(lambda s, a: jax.lax.scan(body, s, a))(
        first, actions
    )
    assert np.all(done[:-1] == 0) and done[-1] == 1 and truncation[-1] == 1
    np.testing.assert_array_equal(goal_index, np.r_[np.arange(1, 100), 0])
    assert np.abs(q[50] - first.obs[:6]).max() > 0.04
    np.testing.assert_allclose(last.pipeline_state, first.pipeline_state)
    np.testing.assert_allclose(last.obs, first.obs)


def test_unsafe_strokes_end_the_block_and_are_counted(reset, step):
    state = reset(jax.random.split(jax.random.key(6), 3))
    q = state.pipeline_state
    # 0: wrist 3 (spins the pen about its axis) 0.05 rad short of its 2 pi limit, pushed
    #    0.1 rad further;
    # 1: the tip driven 4 cm down (1.5 cm lift + 1.5 cm pen travel + more);
    # 2: a non-finite joint state.
    q = q.at[0, 5].set(2 * np.pi - 0.05)
    grad = tip_height_gradient(q[1])
    dive = -0.04 * grad / jnp.sum(grad**2) / CONFIG.max_joint_delta
    assert np.all(np.abs(dive) <= 1)
    q = q.at[2, 0].set(jnp.nan)
    actions = jnp.zeros((3, 6)).at[0, 5].set(1.0).at[1].set(dive)
    state = state.replace(pipeline_state=q, info={**state.info, "goal_index": jnp.array([7, 7, 7])})
    nxt = step(state, actions)
    np.testing.assert_array_equal(nxt.metrics["unsafe/joint_limit"], [1, 0, 0])
    np.testing.assert_array_equal(nxt.metrics["unsafe/table"], [0, 1, 0])
    np.testing.assert_array_equal(nxt.metrics["unsafe/nonfinite"], [0, 0, 1])
    np.testing.assert_array_equal(nxt.metrics["unsafe"], [1, 1, 1])
    np.testing.assert_array_equal(nxt.done, [1, 1, 1])
    np.testing.assert_array_equal(nxt.info["truncation"], [0, 0, 0])
    np.testing.assert_array_equal(nxt.info["goal_index"], [0, 0, 0])
    assert nxt.reward[2] == CONFIG.nonfinite_reward
    assert np.all(np.isfinite(nxt.obs))


@pytest.mark.slow
def test_physics_stroke_presses_the_pen_and_agrees_with_kinematics():
    """MJX, 2 envs x 60 substeps: one stroke presses the pen 5 mm onto the paper, one makes a
    small random move; the kinematic mode must end within 0.5 mm and 1 mrad of the physics."""
    config = StrokerConfig(mode="physics", n_substeps=60)
    physics = StrokerEnv(config)
    kinematic = StrokerEnv(dataclasses.replace(config, mode="kinematic"))
    state = jax.jit(jax.vmap(physics.reset))(jax.random.split(jax.random.key(7), 2))
    q0 = state.pipeline_state.qpos[:, :6]
    grad = tip_height_gradient(q0[0])
    press = -0.02 * grad / jnp.sum(grad**2) / config.max_joint_delta
    small = 0.2 * jax.random.uniform(jax.random.key(8), (6,), minval=-1, maxval=1)
    actions = jnp.stack([press, small])
    state = state.replace(obs=state.obs.at[0, 6].set(1.0))  # pen-down goal

    both = jax.jit(functools.partial(stroke_both_modes, physics, kinematic))
    phys, kin = both(state, actions)

    np.testing.assert_array_equal(phys.metrics["unsafe"], [0, 0])
    reached = phys.info["tip_trace"][0, -1]
    assert abs(float(reached[2]) - arms.SURFACE_Z) < 5e-4
    assert phys.info["tip_contact"][0, -1] == 1
    assert 0.003 < float(phys.pipeline_state.qpos[0, 6]) < arms.PEN_TRAVEL
    diffs = mode_disagreement(phys, kin)
    np.testing.assert_array_equal(diffs["safe"], [1, 1])
    assert np.all(diffs["tip"] < 5e-4), diffs["tip"]
    assert np.all(diffs["joint"] < 1e-3), diffs["joint"]
    # The encoders' trace ends at the reached joints, and the tip the robot estimates from it
    # (deployment's sync) is the MuJoCo site's, pressed pen included.
    trace = phys.info["joint_trace"]
    np.testing.assert_allclose(trace[:, -1], phys.pipeline_state.qpos[:, :6], atol=1e-6)
    estimated = jax.vmap(UR5E.kinematic_tip)(trace[:, -1])[0]
    np.testing.assert_allclose(estimated, phys.info["tip_trace"][:, -1], atol=5e-4)


@pytest.mark.slow
def test_unrolling_the_substep_loop_simulates_the_same_stroke():
    """MJX, 8 substeps, looped one at a time and 4 to a turn of the loop: the same tips, joints
    and pen travel (unrolled, XLA may fuse the float operations differently)."""
    config = StrokerConfig(mode="physics", n_substeps=8)
    looped, unrolled = (StrokerEnv(dataclasses.replace(
        config, physics=PhysicsOptions(substep_unroll=k))) for k in (1, 4))
    q0 = jnp.asarray(UR5E.initial_poses[4], jnp.float32)
    q1 = q0 + 0.05 * jax.random.uniform(jax.random.key(3), (6,), minval=-1, maxval=1)
    a, b = (jax.jit(env.execute)(env.init_pipeline(q0), q1) for env in (looped, unrolled))
    assert float(jnp.max(jnp.abs(a.joints[-1] - q0))) > 1e-3  # the arm moved
    np.testing.assert_allclose(a.tips, b.tips, atol=1e-6)
    np.testing.assert_allclose(a.joints, b.joints, atol=1e-6)
    np.testing.assert_allclose(a.retraction, b.retraction, atol=1e-6)


RESIDUAL = dataclasses.replace(CONFIG, action="ik_residual", residual_scale=0.25)


def test_the_paper_joint_deltas_stay_the_default_action():
    assert CONFIG.action == "joint_delta"
    with pytest.raises(ValueError, match="action"):
        StrokerConfig(action="torque")
    with pytest.raises(ValueError, match="residual_scale"):
        StrokerConfig(residual_scale=1.5)


def test_a_zero_residual_commands_the_ik_step(reset):
    env = StrokerEnv(RESIDUAL)
    state = reset(jax.random.split(jax.random.key(5), 4))
    command = jax.jit(jax.vmap(env.command))(state, jnp.zeros((4, 6)))
    q0 = state.obs[:, :6]
    expected = jax.jit(jax.vmap(lambda q, goal: q + ik.ik_dq(q, goal, RESIDUAL)))(
        q0, command.goal_tip)
    np.testing.assert_allclose(command.q_target, expected, atol=1e-6)
    # The IK step moves the arm (the goals are random) and reaches its target in kinematics.
    assert np.all(np.abs(np.asarray(command.q_target - q0)).max(-1) > 1e-3)
    nxt = jax.jit(jax.vmap(env.step))(state, jnp.zeros((4, 6)))
    assert np.all(nxt.metrics["tip_error_mm"] < 0.5), nxt.metrics["tip_error_mm"]


def test_the_residual_is_bounded_and_the_sum_stays_in_the_box(reset):
    # A small box and far goals (the square's corners, pen down) saturate the IK step; a full
    # residual must not exceed the box however it points, and moves the target by at most its
    # share of the box.
    config = dataclasses.replace(RESIDUAL, max_joint_delta=0.02)
    env = StrokerEnv(config)
    state = reset(jax.random.split(jax.random.key(6), 16))
    corners = jax.random.bernoulli(jax.random.key(7), 0.5, (16, 2)).astype(jnp.float32)
    state = state.replace(obs=state.obs.at[:, 6:8].set(corners).at[:, 8].set(1.0))
    box = config.max_joint_delta
    command = jax.jit(jax.vmap(env.command))
    ik_only = command(state, jnp.zeros((16, 6))).q_target
    for sign in (-1.0, 1.0):
        q_target = command(state, jnp.full((16, 6), 3.0 * sign)).q_target
        change = np.asarray(q_target - state.obs[:, :6])
        assert np.all(np.abs(change) <= box + 1e-6)
        assert np.all(np.abs(np.asarray(q_target - ik_only)) <= config.residual_scale * box
                      + 1e-6)
    assert np.any(np.isclose(np.abs(np.asarray(ik_only - state.obs[:, :6])), box))


def test_a_saved_config_round_trips_and_old_ones_load_as_joint_deltas():
    preset = PRESETS["residual"]
    assert preset.env.action == "ik_residual" and preset.env.mode == "physics"
    saved = json.loads(json.dumps(to_jsonable(preset)))
    assert from_jsonable(StrokerTrainConfig, saved) == preset
    new = ("action", "residual_scale", "ik_iterations", "target_profile")
    old = {**saved, "env": {k: v for k, v in saved["env"].items() if k not in new}}
    # Resuming fills fields added since a run was saved (deployment refuses them instead).
    resumed = from_jsonable(StrokerTrainConfig, old, fill_defaults=True)
    assert resumed.env.action == "joint_delta" and resumed.env.target_profile == "linear"
    with pytest.raises(ValueError, match="lacks fields .*env.action"):
        from_jsonable(StrokerTrainConfig, old)
