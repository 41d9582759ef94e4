"""The Stroker scene (xml/ur5e_pen.xml) against the UR5e's published numbers and
ddhrl.stroker.robot."""

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from ddhrl.core.geometry import DRAWING_HALF_SIZE
from ddhrl.stroker import mjx_fixed, robot
from ddhrl.stroker.config import XML_PATH, StrokerConfig
from ddhrl.stroker.env import _ramp_fractions


@pytest.fixture(scope="module")
def model():
    return mujoco.MjModel.from_xml_path(str(XML_PATH))


def forward(model, q, pen=0.0):
    data = mujoco.MjData(model)
    data.qpos[:6] = q
    data.qpos[6] = pen
    mujoco.mj_forward(model, data)
    return data


def test_scene_loads_in_mujoco_and_mjx(model):
    assert (model.nq, model.nv, model.nu) == (7, 7, 6)
    assert tuple(model.joint(i).name for i in range(6)) == robot.JOINT_NAMES
    assert tuple(model.actuator(i).name for i in range(6)) == robot.JOINT_NAMES
    assert model.actuator_trnid[:, 0].tolist() == list(range(6))
    mx = mjx.put_model(model)
    data = mjx.make_data(mx)
    assert data.qpos.shape == (7,)


def test_forward_kinematics_matches_published_dh(model):
    rng = np.random.default_rng(0)
    configs = [np.zeros(6), robot.INITIAL_POSES[4]] + [
        rng.uniform(-np.pi, np.pi, 6) for _ in range(4)
    ]
    for q in configs:
        data = forward(model, q)
        flange = np.asarray(robot.flange_pose(jnp.asarray(q, jnp.float32)), np.float64)
        np.testing.assert_allclose(data.site("flange").xpos, flange[:3, 3], atol=1e-6)
        np.testing.assert_allclose(
            data.site("flange").xmat.reshape(3, 3), flange[:3, :3], atol=1e-6
        )
        tip = np.asarray(robot.nominal_tip(jnp.asarray(flange, jnp.float32)))
        np.testing.assert_allclose(data.site("pen_tip").xpos, tip, atol=1e-6)


def test_dh_zero_pose_is_the_stretched_ur5e():
    # Worked by hand from UR's table: at q = 0 the arm lies along -x (a2 + a3), the wrist
    # offsets d4 and d6 point along -y, d5 hangs down, and the flange faces -y.
    d1, a2, a3, d4, d5, d6 = 0.1625, -0.425, -0.3922, 0.1333, 0.0997, 0.0996
    flange = np.asarray(robot.flange_pose(jnp.zeros(6)))
    np.testing.assert_allclose(flange[:3, 3], [a2 + a3, -(d4 + d6), d1 - d5], atol=1e-6)
    np.testing.assert_allclose(flange[:3, 2], [0.0, -1.0, 0.0], atol=1e-6)


def test_links_have_ur5e_masses_and_actuators_its_torques(model):
    links = ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link"]
    masses = [model.body(name).mass[0] for name in links]
    np.testing.assert_allclose(masses, [3.761, 8.058, 2.846, 1.37, 1.3])
    # wrist_3 carries the 2F-85 (0.925 kg) and the pen case (0.015 kg).
    np.testing.assert_allclose(model.body("wrist_3_link").mass[0], 0.365 + 0.925 + 0.015)
    np.testing.assert_allclose(model.actuator_forcerange[:, 1], [150, 150, 150, 28, 28, 28])
    for i in range(6):
        np.testing.assert_allclose(
            model.jnt_range[i], [-robot.JOINT_LIMITS[i], robot.JOINT_LIMITS[i]], atol=1e-6
        )
        np.testing.assert_allclose(model.actuator_ctrlrange[i], model.jnt_range[i])


def test_only_the_pen_tip_collides_with_the_surface(model):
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


def test_paper_is_the_drawing_area(model):
    paper = model.geom("paper")
    np.testing.assert_allclose(paper.pos[:2], robot.DRAWING_CENTRE)
    np.testing.assert_allclose(paper.size[:2], DRAWING_HALF_SIZE)
    np.testing.assert_allclose(paper.pos[2] + paper.size[2], robot.SURFACE_Z)


@pytest.mark.parametrize("index", range(9))
def test_initial_poses_hover_over_the_drawing_area(model, index):
    q = robot.INITIAL_POSES[index]
    row, col = divmod(index, 3)
    expected_xy = robot.DRAWING_CENTRE + robot.INITIAL_POSE_GRID * np.array([col - 1, row - 1])
    frames = robot.link_frames(jnp.asarray(q, jnp.float32))
    tip = np.asarray(robot.nominal_tip(frames[-1]))
    np.testing.assert_allclose(tip[:2], expected_xy, atol=2e-4)
    np.testing.assert_allclose(tip[2], robot.SURFACE_Z + robot.LIFT, atol=2e-4)
    angles = np.asarray(robot.pen_angles(robot.pen_axis(frames[-1])))
    np.testing.assert_allclose(angles, robot.PREFERRED_PEN_ANGLES, atol=np.deg2rad(0.05))
    assert np.all(np.abs(q) < robot.JOINT_LIMITS)
    heights = np.asarray(robot.safety_points(frames))[:, 2] - robot.SURFACE_Z
    assert np.all(heights > robot.SAFETY_RADII)
    data = forward(model, q)
    assert data.ncon == 0


def test_pressed_pen_rests_on_the_surface_as_the_kinematic_model_says(model):
    """Native MuJoCo: hold the arm with the relaxed tip 5 mm below the paper; the spring gives."""
    q = jnp.asarray(robot.INITIAL_POSES[4], jnp.float32)
    # Lower the tip 2 cm (1.5 cm lift + 5 mm press) by one Gauss-Newton step on the tip height.
    tip_z = lambda q: robot.nominal_tip(robot.flange_pose(q))[2]  # noqa: E731
    grad = jax.grad(tip_z)(q)
    q_pressed = np.asarray(q - 0.02 * grad / jnp.sum(grad**2), np.float64)
    data = forward(model, q_pressed)
    data.ctrl[:] = q_pressed
    for _ in range(300):
        mujoco.mj_step(model, data)
    flange = robot.flange_pose(jnp.asarray(q_pressed, jnp.float32))
    expected_tip, retraction = robot.pressed_tip(robot.nominal_tip(flange), robot.pen_axis(flange))
    assert 0.004 < float(retraction) < robot.PEN_TRAVEL
    assert data.ncon == 1
    # The simulated tip sinks ~0.3 mm into the paper (soft contact), within the 0.5 mm at which
    # the env counts the pen as touching.
    np.testing.assert_allclose(data.site("pen_tip").xpos, np.asarray(expected_tip), atol=5e-4)
    np.testing.assert_allclose(data.qpos[6], float(retraction), atol=5e-4)


def stroke_tips(model, starts, actions, fractions):
    """Native MuJoCo: the pen tip after each stroke of joint deltas ``actions`` (rad), the
    position targets ramped as ``StrokerEnv`` ramps them."""
    data, site, tips = mujoco.MjData(model), model.site("pen_tip").id, []
    for q0, deltas in zip(starts, actions, strict=True):
        mujoco.mj_resetData(model, data)
        data.qpos[:6] = data.ctrl[:] = q0
        for dq in deltas:
            ctrl0, q1 = data.ctrl.copy(), data.qpos[:6] + dq
            for fraction in fractions:
                data.ctrl[:] = ctrl0 + fraction * (q1 - ctrl0)
                mujoco.mj_step(model, data)
            mujoco.mj_kinematics(model, data)
            tips.append(data.site_xpos[site].copy())
    return np.array(tips)


def test_the_solver_settings_simulate_what_more_iterations_would(model):
    """The XML's solver iterations are converged: more move the tip by microns, also while
    the pen presses on the paper."""
    assert (model.opt.iterations, model.opt.ls_iterations) == (2, 4)
    fractions = np.asarray(_ramp_fractions(StrokerConfig()))
    rng = np.random.default_rng(0)
    starts = [robot.INITIAL_POSES[i % 9] for i in range(18)]
    actions = rng.uniform(-0.03, 0.03, (18, 8, 6))
    tips = stroke_tips(model, starts, actions, fractions)
    converged = mujoco.MjModel.from_xml_path(str(XML_PATH))
    converged.opt.iterations, converged.opt.ls_iterations = 100, 50
    reference = stroke_tips(converged, starts, actions, fractions)
    assert np.mean(tips[:, 2] < robot.SURFACE_Z + 5e-4) > 0.2  # the contact is exercised
    np.testing.assert_allclose(tips, reference, atol=1e-4)


@pytest.mark.slow  # MJX physics on a CPU: minutes at the fast tests' compile level
def test_the_fixed_solver_loop_simulates_what_mjx_s_while_loop_does(model):
    """``ddhrl.stroker.mjx_fixed.step`` (the scene's Newton iterations as straight-line code)
    against ``mjx.step`` at the pinned MJX: the same tips while the pen presses on the paper, also
    past its travel; one iteration alone is measurably off, so the test can tell them apart."""
    mx = mjx.put_model(model)
    q = jnp.asarray(robot.INITIAL_POSES[4], jnp.float32)
    grad = jax.grad(lambda q: robot.nominal_tip(robot.flange_pose(q))[2])(q)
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
    assert np.min(looped[:, :, 2]) < robot.SURFACE_Z  # the contact is exercised
    np.testing.assert_allclose(fixed, looped, atol=1e-6)
    assert np.max(np.abs(one - looped)) > 1e-4
