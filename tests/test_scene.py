"""The Stroker scenes (xml/ur5e_pen.xml, xml/panda_pen.xml) against their arms' published numbers,
and ddhrl.stroker.robot's kinematics against MuJoCo's and MJX's of each scene."""

import functools
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ddhrl.core.geometry import DRAWING_HALF_SIZE
from ddhrl.stroker import arms, conditions, ik, mjx_fixed, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import _ramp_fractions, goal_position

UR5E, PANDA = robot.get("ur5e"), robot.get("panda")
ARMS = list(arms.ARMS)

# Universal Robots' published DH parameters for the UR5e: the oracle its scene is checked on.
DH_D = np.array([0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996])
DH_A = np.array([0.0, -0.425, -0.3922, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])
# Franka's modified (Craig) DH parameters for the Panda (Franka Control Interface docs): row i
# holds a_{i-1}, d_i, alpha_{i-1}; the flange sits d = 0.107 along frame 7's z axis.
CRAIG_A = np.array([0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088])
CRAIG_D = np.array([0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0])
CRAIG_ALPHA = np.array([0.0, -np.pi / 2, np.pi / 2, np.pi / 2, -np.pi / 2, np.pi / 2, np.pi / 2])
CRAIG_FLANGE_D = 0.107


def dh_frames(q):
    """World poses (6, 4, 4) of DH frames 1..6 (frame 6: the flange), float64, from UR's table:
    link i is ``Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)``."""
    frames, pose = [], np.eye(4)
    for theta, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        pose = pose @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                                [0, sa, ca, d], [0, 0, 0, 1]])
        frames.append(pose)
    return np.stack(frames)


def craig_frames(q):
    """World poses (8, 4, 4) of Craig frames 1..7 and the flange, float64, from Franka's table:
    link i is ``Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(q_i) Tz(d_i)``."""
    def rot_x(a):
        return np.array([[1, 0, 0, 0], [0, np.cos(a), -np.sin(a), 0],
                         [0, np.sin(a), np.cos(a), 0], [0, 0, 0, 1]])

    def rot_z(a):
        return np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0],
                         [0, 0, 1, 0], [0, 0, 0, 1]])

    def move(x=0.0, z=0.0):
        pose = np.eye(4)
        pose[0, 3], pose[2, 3] = x, z
        return pose

    frames, pose = [], np.eye(4)
    for theta, a, d, alpha in zip(q, CRAIG_A, CRAIG_D, CRAIG_ALPHA, strict=True):
        pose = pose @ rot_x(alpha) @ move(x=a) @ rot_z(theta) @ move(z=d)
        frames.append(pose)
    frames.append(pose @ move(z=CRAIG_FLANGE_D))
    return np.stack(frames)


@pytest.fixture(scope="module")
def model():
    return UR5E.model


def forward(model, q, pen=0.0):
    data = mujoco.MjData(model)
    data.qpos[: len(q)] = q
    data.qpos[len(q)] = pen
    mujoco.mj_forward(model, data)
    return data


@pytest.mark.parametrize("name", ARMS)
def test_every_scene_loads_in_mujoco_and_mjx_with_its_arm_s_joints_and_servos(name):
    arm = robot.get(name)
    model, n = arm.model, arm.joint_count
    assert (model.nq, model.nv, model.nu) == (n + 1, n + 1, n)
    assert tuple(model.joint(i).name for i in range(n)) == arm.arm.joint_names
    assert tuple(model.actuator(i).name for i in range(n)) == arm.arm.joint_names
    assert model.actuator_trnid[:, 0].tolist() == list(range(n))
    np.testing.assert_allclose(model.jnt_range[:n], np.stack([arm.lower, arm.upper], 1), atol=1e-6)
    np.testing.assert_allclose(model.actuator_ctrlrange, model.jnt_range[:n])
    mx = mjx.put_model(model)
    data = mjx.make_data(mx)
    assert data.qpos.shape == (n + 1,)


def test_forward_kinematics_matches_published_dh(model):
    rng = np.random.default_rng(0)
    configs = [np.zeros(6), UR5E.initial_poses[4]] + [
        rng.uniform(-np.pi, np.pi, 6) for _ in range(4)
    ]
    for q in configs:
        data, dh = forward(model, q), dh_frames(q)
        np.testing.assert_allclose(data.site("flange").xpos, dh[-1, :3, 3], atol=1e-6)
        np.testing.assert_allclose(data.site("flange").xmat.reshape(3, 3), dh[-1, :3, :3],
                                   atol=1e-6)
        tip = dh[-1, :3, 3] + UR5E.arm.tip_offset * dh[-1, :3, 2]
        np.testing.assert_allclose(data.site("pen_tip").xpos, tip, atol=1e-6)
        # The safety points are DH frames 1..6 and the fingertips 0.15 m out from the flange.
        points = np.asarray(UR5E.safety_points(UR5E.link_frames(jnp.asarray(q, jnp.float32))))
        fingertips = dh[-1, :3, 3] + 0.15 * dh[-1, :3, 2]
        np.testing.assert_allclose(points, np.concatenate([dh[:, :3, 3], fingertips[None]]),
                                   atol=1e-6)


def test_dh_zero_pose_is_the_stretched_ur5e():
    # Worked by hand from UR's table: at q = 0 the arm lies along -x (a2 + a3), the wrist
    # offsets d4 and d6 point along -y, d5 hangs down, and the flange faces -y.
    d1, a2, a3, d4, d5, d6 = 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996
    flange = np.asarray(UR5E.flange_pose(jnp.zeros(6)))
    np.testing.assert_allclose(flange[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-6)
    np.testing.assert_allclose(flange[:3, 2], [0.0, -1.0, 0.0], atol=1e-6)


def test_panda_forward_kinematics_matches_franka_s_craig_dh():
    model = PANDA.model
    rng = np.random.default_rng(0)
    configs = [np.zeros(7), PANDA.initial_poses[4]] + [
        rng.uniform(PANDA.lower, PANDA.upper) for _ in range(6)]
    for q in configs:
        data, craig = forward(model, q), craig_frames(q)
        np.testing.assert_allclose(data.site("flange").xpos, craig[-1, :3, 3], atol=1e-6)
        np.testing.assert_allclose(data.site("flange").xmat.reshape(3, 3), craig[-1, :3, :3],
                                   atol=1e-6)
        for i in range(7):  # body i is Craig frame i
            np.testing.assert_allclose(data.body(f"link{i + 1}").xpos, craig[i, :3, 3], atol=1e-6)
            np.testing.assert_allclose(data.body(f"link{i + 1}").xmat.reshape(3, 3),
                                       craig[i, :3, :3], atol=1e-6)
        tip = craig[-1, :3, 3] + PANDA.arm.tip_offset * craig[-1, :3, 2]
        np.testing.assert_allclose(data.site("pen_tip").xpos, tip, atol=1e-6)
        chain = np.asarray(PANDA.flange_pose(jnp.asarray(q, jnp.float32)))
        np.testing.assert_allclose(chain, craig[-1], atol=1e-6)


def test_craig_zero_pose_is_the_upright_panda():
    # Worked by hand from Franka's table: at q = 0 the arm stands straight up, the elbow and
    # wrist offsets a4 + a5 cancel, a7 points along +x, and the flange faces down.
    flange = np.asarray(PANDA.flange_pose(jnp.zeros(7)))
    np.testing.assert_allclose(flange[:3, 3], [0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107],
                               atol=1e-6)
    np.testing.assert_allclose(flange[:3, 2], [0.0, 0.0, -1.0], atol=1e-6)


@pytest.mark.parametrize("name", ARMS)
def test_the_kinematics_are_mujoco_s_and_mjx_s_of_the_scene(name):
    """``ddhrl.stroker.robot``'s chain (the fast path the env traces) against native MuJoCo's
    and MJX's kinematics of the same model, at random joint angles: flange, pen tip and every
    safety point to 1e-6 m."""
    arm = robot.get(name)
    model, n = arm.model, arm.joint_count
    q = np.random.default_rng(1).uniform(arm.lower, arm.upper, (16, n))
    mx = mjx.put_model(model)

    # Compiled as usual: at the fast tests' lowest XLA optimisation level (tests/conftest.py) one
    # call of the Panda's MJX kinematics takes a minute on a CPU.
    @functools.partial(jax.jit, compiler_options={"xla_backend_optimization_level": 2})
    def mjx_sites(q):
        qpos = jnp.concatenate([q, jnp.zeros(1)])
        data = mjx.kinematics(mx, mjx.make_data(mx).replace(qpos=qpos))
        return data.site_xpos, data.site_xmat, data.xpos

    flange, tip = model.site(arm.arm.flange_site).id, model.site(arm.arm.tip_site).id
    sites = {model.site(i).name for i in range(model.nsite)}
    for x in q:
        data = forward(model, x)
        chain = np.asarray(arm.flange_pose(jnp.asarray(x, jnp.float32)))
        points = np.asarray(arm.safety_points(arm.link_frames(jnp.asarray(x, jnp.float32))))
        for xpos, xmat, bodies in ((data.site_xpos, data.site_xmat, data.xpos),
                                   mjx_sites(jnp.asarray(x, jnp.float32))):
            xpos, xmat = np.asarray(xpos), np.asarray(xmat).reshape(-1, 3, 3)
            np.testing.assert_allclose(chain[:3, 3], xpos[flange], atol=1e-6)
            np.testing.assert_allclose(chain[:3, :3], xmat[flange], atol=1e-6)
            np.testing.assert_allclose(np.asarray(arm.nominal_tip(jnp.asarray(chain))),
                                       xpos[tip], atol=1e-6)
            expected = [xpos[model.site(p).id] if p in sites else np.asarray(bodies)[
                model.body(p).id] for p, _ in arm.arm.safety]
            np.testing.assert_allclose(points, np.array(expected), atol=1e-6)


def test_links_have_ur5e_masses_and_actuators_its_torques(model):
    links = ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link"]
    masses = [model.body(name).mass[0] for name in links]
    np.testing.assert_allclose(masses, [3.761, 8.058, 2.846, 1.37, 1.3])
    # wrist_3 carries the 2F-85 (0.925 kg) and the pen case (0.015 kg).
    np.testing.assert_allclose(model.body("wrist_3_link").mass[0], 0.365 + 0.925 + 0.015)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], [150, 150, 150, 28, 28, 28])


def test_panda_links_have_gaz_et_al_s_masses_and_actuators_franka_s_torques():
    model = PANDA.model
    masses = [model.body(f"link{i}").mass[0] for i in range(1, 8)]
    np.testing.assert_allclose(masses, [4.970684, 0.646926, 3.228604, 3.587895, 1.225946,
                                        1.666555, 0.735522])
    np.testing.assert_allclose(model.body("link4").ipos, [-0.05317, 0.104419, 0.027454])
    np.testing.assert_allclose(model.body("pen_holder").mass[0], 0.15 + 0.015)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], [87] * 4 + [12] * 3)


@pytest.mark.parametrize("name", ARMS)
def test_the_servos_are_critically_damped_at_20_hz_at_the_drawing_poses(name):
    """kp = I w^2 and kv = 2 I w (w = 2 pi 20 Hz) with I each joint's reflected inertia, armature
    included, the mean over the initial poses: within 5% (the scenes round them)."""
    arm = robot.get(name)
    model, n = arm.model, arm.joint_count
    inertia = []
    for q in arm.initial_poses:
        data, full = forward(model, q), np.zeros((model.nv, model.nv))
        mujoco.mj_fullM(model, data, full)
        inertia.append(np.diag(full)[:n])
    inertia, w = np.mean(inertia, 0), 2 * np.pi * 20
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], inertia * w**2, rtol=0.05)
    np.testing.assert_allclose(-model.actuator_biasprm[:, 2], 2 * inertia * w, rtol=0.05)


@pytest.mark.parametrize("name", ARMS)
def test_a_stroke_settles_in_time_under_the_torque_limits(name):
    """From every initial pose, the IK step to each edge of the Commander's square (pen up) and
    down onto the paper, the targets ramped as the shipped Stroker's: every joint ends within
    0.1 mrad of its target, every servo inside its torque limit throughout."""
    config = StrokerConfig(robot=name, target_profile="smooth")
    arm = robot.of(config)
    model, n = arm.model, arm.joint_count
    fractions = np.asarray(_ramp_fractions(config))
    goals = jnp.array([[0, 0, 0.5], [0, 1, 0.5], [0, 0.5, 0], [0, 0.5, 1], [1, 0.5, 0.5]])

    @jax.jit
    def steps(q):
        tip = arm.kinematic_tip(q)[0]
        return jax.vmap(lambda goal: ik.ik_dq(q, goal_position(tip, goal, config), config))(goals)

    for q0 in arm.initial_poses:
        for dq in np.asarray(steps(jnp.asarray(q0, jnp.float32)), np.float64):
            data = forward(model, q0)
            data.ctrl[:] = q0
            for fraction in fractions:
                data.ctrl[:] = q0 + fraction * dq
                mujoco.mj_step(model, data)
                assert np.all(np.abs(data.actuator_force) < model.actuator_forcerange[:, 1])
            np.testing.assert_allclose(data.qpos[:n], q0 + dq, atol=1e-4)


@pytest.mark.parametrize("name", ARMS)
def test_only_the_pen_tip_collides_with_the_surface(name):
    model = robot.get(name).model

    def collides(a, b):
        return bool(
            model.geom_contype[a] & model.geom_conaffinity[b]
            or model.geom_contype[b] & model.geom_conaffinity[a]
        )

    pairs = {
        frozenset((model.geom(a).name, model.geom(b).name))
        for a, b in itertools.combinations(range(model.ngeom), 2)
        if collides(a, b)
    }
    assert pairs == {frozenset(("pen_tip", "surface"))}


@pytest.mark.parametrize("name", ARMS)
def test_paper_is_the_drawing_area(name):
    arm = robot.get(name)
    paper = arm.model.geom("paper")
    np.testing.assert_allclose(paper.pos[:2], arm.drawing_centre)
    np.testing.assert_allclose(paper.size[:2], DRAWING_HALF_SIZE)
    np.testing.assert_allclose(paper.pos[2] + paper.size[2], arms.SURFACE_Z)


@pytest.mark.parametrize("name, index", list(itertools.product(ARMS, range(9))))
def test_initial_poses_hover_over_the_drawing_area(name, index):
    arm = robot.get(name)
    q = arm.initial_poses[index]
    row, col = divmod(index, 3)
    expected_xy = arm.drawing_centre + arms.INITIAL_POSE_GRID * np.array([col - 1, row - 1])
    frames = arm.link_frames(jnp.asarray(q, jnp.float32))
    flange = arm.flange_pose(jnp.asarray(q, jnp.float32))
    tip = np.asarray(arm.nominal_tip(flange))
    np.testing.assert_allclose(tip[:2], expected_xy, atol=2e-6)
    np.testing.assert_allclose(tip[2], arms.SURFACE_Z + arms.LIFT, atol=2e-6)
    angles = np.asarray(robot.pen_angles(robot.pen_axis(flange)))
    np.testing.assert_allclose(angles, arm.arm.preferred_pen_angles, atol=1e-5)
    np.testing.assert_allclose(flange[1, 0], 0.0, atol=1e-5)  # the flange's x along the page's
    assert np.all((q > arm.lower) & (q < arm.upper))
    heights = np.asarray(arm.safety_points(frames))[:, 2] - arms.SURFACE_Z
    assert np.all(heights > arm.safety_radii)
    data = forward(arm.model, q)
    assert data.ncon == 0


def test_the_ur5e_s_solved_initial_poses_are_those_it_had_typed_in():
    """The nine poses are solved from the spec when the arm is loaded; before arms had specs
    they were typed in, found by the same inverse kinematics and rounded to 1e-4 rad."""
    typed = np.array([
        [-1.7555, -1.6002, 2.4851, -2.7132, -1.5232, -0.1785],
        [-1.9602, -1.6238, 2.5014, -2.6913, -1.4724, -0.3773],
        [-2.1490, -1.6129, 2.4828, -2.6614, -1.4289, -0.5625],
        [-1.7236, -1.4372, 2.3082, -2.7007, -1.5314, -0.1477],
        [-1.8928, -1.4526, 2.3230, -2.6901, -1.4888, -0.3118],
        [-2.0530, -1.4445, 2.3073, -2.6666, -1.4505, -0.4681],
        [-1.7013, -1.2962, 2.1207, -2.6550, -1.5371, -0.1261],
        [-1.8456, -1.3076, 2.1344, -2.6499, -1.5005, -0.2659],
        [-1.9844, -1.3008, 2.1204, -2.6310, -1.4666, -0.4010],
    ])
    np.testing.assert_allclose(UR5E.initial_poses, typed, atol=1e-4)


def test_the_panda_s_redundant_joint_keeps_near_its_seed():
    """Seven joints for six constraints: the poses are the ones nearest the seed pose, so the
    central one keeps the seed's joints 1, 3, 5 and 7 (the page is symmetric about the arm)."""
    seed = np.asarray(PANDA.arm.seed_pose)
    np.testing.assert_allclose(PANDA.initial_poses[4][[0, 2, 4, 6]], seed[[0, 2, 4, 6]],
                               atol=1e-6)


@pytest.mark.parametrize("name", ARMS)
def test_pressed_pen_rests_on_the_surface_as_the_kinematic_model_says(name):
    """Native MuJoCo: hold the arm with the relaxed tip 5 mm below the paper; the spring gives."""
    arm = robot.get(name)
    model, n = arm.model, arm.joint_count
    q = jnp.asarray(arm.initial_poses[4], jnp.float32)
    # Lower the tip 2 cm (1.5 cm lift + 5 mm press) by one Gauss-Newton step on the tip height.
    tip_z = lambda q: arm.nominal_tip(arm.flange_pose(q))[2]  # noqa: E731
    grad = jax.grad(tip_z)(q)
    q_pressed = np.asarray(q - 0.02 * grad / jnp.sum(grad**2), np.float64)
    data = forward(model, q_pressed)
    data.ctrl[:] = q_pressed
    for _ in range(300):
        mujoco.mj_step(model, data)
    flange = arm.flange_pose(jnp.asarray(q_pressed, jnp.float32))
    expected_tip, retraction = robot.pressed_tip(arm.nominal_tip(flange), robot.pen_axis(flange))
    assert 0.004 < float(retraction) < arms.PEN_TRAVEL
    assert data.ncon == 1
    # The simulated tip sinks ~0.3 mm into the paper (soft contact), within the 0.5 mm at which
    # the env counts the pen as touching.
    np.testing.assert_allclose(data.site("pen_tip").xpos, np.asarray(expected_tip), atol=5e-4)
    np.testing.assert_allclose(data.qpos[n], float(retraction), atol=5e-4)


def stroke_tips(model, n, starts, actions, fractions):
    """Native MuJoCo: the pen tip after each stroke of joint deltas ``actions`` (rad) of an arm
    of ``n`` joints, the position targets ramped as ``StrokerEnv`` ramps them."""
    data, site, tips = mujoco.MjData(model), model.site("pen_tip").id, []
    for q0, deltas in zip(starts, actions, strict=True):
        mujoco.mj_resetData(model, data)
        data.qpos[:n] = data.ctrl[:] = q0
        for dq in deltas:
            ctrl0, q1 = data.ctrl.copy(), data.qpos[:n] + dq
            for fraction in fractions:
                data.ctrl[:] = ctrl0 + fraction * (q1 - ctrl0)
                mujoco.mj_step(model, data)
            mujoco.mj_kinematics(model, data)
            tips.append(data.site_xpos[site].copy())
    return np.array(tips)


def stroke_ends(model, n, starts, actions, fractions):
    """``stroke_tips``'s strokes: the pen tip at each stroke's end and the pen's deepest slide
    over each stroke, the quantity the env's pen-travel check reads."""
    data, site, ends = mujoco.MjData(model), model.site("pen_tip").id, []
    for q0, deltas in zip(starts, actions, strict=True):
        mujoco.mj_resetData(model, data)
        data.qpos[:n] = data.ctrl[:] = q0
        for dq in deltas:
            ctrl0, q1, deepest = data.ctrl.copy(), data.qpos[:n] + dq, -np.inf
            for fraction in fractions:
                data.ctrl[:] = ctrl0 + fraction * (q1 - ctrl0)
                mujoco.mj_step(model, data)
                deepest = max(deepest, data.qpos[n])
            mujoco.mj_kinematics(model, data)
            ends.append([*data.site_xpos[site], deepest])
    return np.array(ends)


@pytest.mark.parametrize("condition", list(conditions.CONDITIONS))
@pytest.mark.parametrize("name", ARMS)
def test_the_solver_settings_simulate_what_more_iterations_would(name, condition):
    """The XML's solver iterations are converged in every drawing condition: more move the
    tip and the pen's deepest slide by microns, also while the pen presses on the paper. (On
    a slippery sheet a pyramidal friction cone's edges are nearly parallel and the solve is
    harder: two Newton iterations leave the Panda's pen sinking into the sheet and bouncing
    off it, past its travel.)"""
    arm = robot.get(name)
    n = arm.joint_count
    fractions = np.asarray(_ramp_fractions(StrokerConfig()))
    rng = np.random.default_rng(0)
    starts = [arm.initial_poses[i % 9] for i in range(6)]
    actions = rng.uniform(-0.03, 0.03, (6, 8, n))

    def scene(iterations=None):
        model = mujoco.MjModel.from_xml_path(str(StrokerConfig(robot=name).scene_path))
        conditions.set_native_scene(model, conditions.scene_fields(
            model, conditions.get(condition)))
        if iterations:
            model.opt.iterations, model.opt.ls_iterations = iterations, 50
        return model

    model = scene()
    assert model.opt.iterations <= 4 and model.opt.ls_iterations == 4
    ends = stroke_ends(model, n, starts, actions, fractions)
    reference = stroke_ends(scene(100), n, starts, actions, fractions)
    surface = conditions.surface_z(conditions.get(condition))
    assert np.mean(reference[:, 2] < surface + 5e-4) > 0.2  # the contact is exercised
    np.testing.assert_allclose(ends, reference, atol=1e-4)


@pytest.mark.slow  # MJX physics on a CPU: minutes at the fast tests' compile level
def test_the_fixed_solver_loop_simulates_what_mjx_s_while_loop_does(model):
    """``ddhrl.stroker.mjx_fixed.step`` (the scene's Newton iterations as straight-line code)
    against ``mjx.step`` at the pinned MJX: the same tips while the pen presses on the paper, also
    past its travel; one iteration alone is measurably off, so the test can tell them apart."""
    mx = mjx.put_model(model)
    q = jnp.asarray(UR5E.initial_poses[4], jnp.float32)
    grad = jax.grad(lambda q: UR5E.nominal_tip(UR5E.flange_pose(q))[2])(q)
    # Relaxed tip 1.5 cm above the paper: pressed 5 mm and 25 mm (past the 15 mm travel).
    starts = jnp.stack([q - press * grad / jnp.sum(grad**2) for press in (0.02, 0.04)])
    deltas = jnp.asarray(np.random.default_rng(0).uniform(-0.02, 0.02, (2, 6)), jnp.float32)
    site, data0 = model.site("pen_tip").id, mjx.make_data(mx)

    def tips(step, m):
        def arm(q0, dq):
            def substep(d, fraction):
                d = step(m, d.replace(ctrl=q0 + fraction * dq))
                return d, d.site_xpos[site]
            data = data0.replace(qpos=jnp.concatenate([q0, jnp.zeros(1)]), ctrl=q0)
            return jax.lax.scan(substep, data, jnp.linspace(0.0, 1.0, 40))[1]
        return np.asarray(jax.jit(jax.vmap(arm))(starts, deltas))

    looped, fixed = tips(mjx.step, mx), tips(mjx_fixed.step, mx)
    one = tips(mjx.step, mx.replace(opt=mx.opt.replace(iterations=1)))
    assert np.min(looped[:, :, 2]) < arms.SURFACE_Z  # the contact is exercised
    np.testing.assert_allclose(fixed, looped, atol=1e-6)
    assert np.max(np.abs(one - looped)) > 1e-4
