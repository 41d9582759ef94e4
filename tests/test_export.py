"""Export: the replay is the deployment, unsafe motion is refused, and every format holds the
sketch it came from (URScript by a small grammar, SVG and G-code re-rasterised)."""

import dataclasses
import re

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from ddhrl import data
from ddhrl.cli import export
from ddhrl.core import canvas, quality
from ddhrl.deploy import policy, rollout, trajectory
from ddhrl.stroker import robot

STROKES = 12


@pytest.fixture(scope="module")
def deployed():
    commander, stroker = policy.load_pair(policy.resolve_checkpoint("pretrained"))
    targets = data.load("builtin:test", size=commander.config.env.size, limit=2).images
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(
        sim="mujoco", strokes=STROKES))
    sketches = deployment.sketch(commander, stroker, targets)
    return deployment, sketches


@pytest.fixture(scope="module")
def path(deployed):
    deployment, sketches = deployed
    return trajectory.from_sketches(sketches, 0, deployment.stroker_env)


def test_the_replay_draws_what_the_deployment_drew(deployed, path):
    deployment, sketches = deployed
    replayed = trajectory.replay(path, deployment.stroker_env)
    np.testing.assert_allclose(replayed.tips, path.trace_m, atol=1e-6)
    assert trajectory.violations(path, replayed) == []
    assert len(path.servo_targets) == STROKES and path.stroke_s == pytest.approx(0.2)


def _unsafe(path, stroke, joint, delta):
    targets = path.servo_targets.copy()
    targets[stroke:, joint] += delta
    return path._replace(servo_targets=targets)


def test_too_fast_or_into_the_table_is_refused_by_stroke_joint_and_limit(deployed, path):
    env = deployed[0].stroker_env
    fast = _unsafe(path, 3, 0, 0.6)  # the base swings 0.6 rad in one 0.2 s stroke
    found = trajectory.violations(fast, trajectory.replay(fast, env))
    speed = [v for v in found if v.what == "joint speed"]
    assert speed and speed[0].stroke == 3 and speed[0].joint == "shoulder_pan"
    assert speed[0].value > speed[0].limit == pytest.approx(np.pi)
    assert "stroke 3: joint speed of shoulder_pan" in str(speed[0])
    low = _unsafe(path, 5, 1, 0.12)  # the shoulder drops: the pen and the wrist go down
    found = trajectory.violations(low, trajectory.replay(low, env))
    assert {v.what for v in found} & {"pen spring travel", "table clearance shortfall (m)"}
    assert min(v.stroke for v in found) >= 5


def _svg_lines(text):
    return [np.array([[float(x) for x in p.split(",")] for p in points.split()])
            for points in re.findall(r'points="([^"]+)"', text)]


def _gcode_lines(text, pen_down="G1 Z0 F500"):
    lines, current, down = [], [], False
    for line in text.splitlines():
        move = re.match(r"G[01] X([-\d.]+) Y([-\d.]+)", line)
        if line == pen_down:
            down = True
        elif line.startswith("G0 Z"):
            down = False
            if len(current) > 1:
                lines.append(np.array(current))
            current = []
        elif move:
            point = [float(move.group(1)), 210.0 - float(move.group(2))]
            current = current + [point] if down else [point]
    return lines


def _raster(lines_mm, width):
    """Polylines in sheet mm drawn as the rollout inks a trace."""
    ink = jnp.zeros((42, 42))
    for line in lines_mm:
        points = jnp.asarray(line / 5.0)
        ink = rollout.draw_trace(ink, points, jnp.ones(len(points)), width)
    return np.asarray(ink)


@pytest.mark.slow
def test_svg_and_gcode_re_rasterised_match_their_canvas(deployed, path):
    deployment, sketches = deployed
    width = deployment.commander_env.config.pen_width
    robot_lines = trajectory.strokes_mm(path, "robot")
    # The simulated trace inked in one go: the real canvas composites stroke by stroke, so
    # where strokes meet it holds more ink, but its lines lie where the trace's do.
    points = trajectory.sheet_mm(path.trace_m.reshape(-1, 3)[:, :2]) / 5.0
    traced = np.asarray(rollout.draw_trace(jnp.zeros((42, 42)), jnp.asarray(points),
                                           jnp.asarray(path.contact.reshape(-1)), width))
    real = np.asarray(sketches.real[0])
    assert float(quality.chamfer_px(jnp.asarray(traced), jnp.asarray(real))) < 0.5
    for parse, text in ((_svg_lines, trajectory.to_svg(robot_lines)),
                        (_gcode_lines, trajectory.to_gcode(robot_lines))):
        np.testing.assert_allclose(_raster(parse(text), width), traced, atol=2e-2)
    # The Commander's strokes, from the synced pen to each planned end.
    executed = np.asarray(sketches.pen_down[0]) > 0.5
    segments = canvas.render_segments(sketches.pen[0, :-1], sketches.commanded[0],
                                      jnp.asarray(executed, jnp.float32), (42, 42), width)
    svg = _raster(_svg_lines(trajectory.to_svg(trajectory.strokes_mm(path, "commander"))), width)
    assert np.abs(svg - np.asarray(segments)).max() < 2e-2


def test_urscript_is_one_program_of_known_commands_within_the_joint_range(path):
    script = trajectory.to_urscript(path)
    code = [line.split("#")[0].rstrip() for line in script.splitlines()]
    code = [line for line in code if line.strip()]
    assert code[0].startswith("def ddhrl_sketch():") and code[-2] == "end"
    assert code[-1] == "ddhrl_sketch()"
    assert sum(line.startswith("def ") for line in code) == 1
    known = {"movej", "servoj", "stopj"}
    body = code[1:-2]
    calls = [re.match(r"\s+(\w+)\(", line) for line in body if "(" in line]
    assert {m.group(1) for m in calls if m} <= known
    approach = [float(x) for x in re.search(r"approach = \[([^\]]+)\]", script).group(1)
                .split(",")]
    lift = robot.flange_pose(jnp.asarray(approach))[2, 3] - robot.flange_pose(
        jnp.asarray(path.start, jnp.float32))[2, 3]
    assert float(lift) == pytest.approx(trajectory.APPROACH_LIFT, abs=1e-4)
    assert [m.group(1) for m in calls if m][:2] == ["movej", "movej"]
    servos = [line for line in body if "servoj(" in line]
    assert len(servos) == STROKES
    for line in servos:
        q = [float(x) for x in re.search(r"servoj\(\[([^\]]+)\]", line).group(1).split(",")]
        assert len(q) == 6
        assert np.all(np.abs(q) <= robot.JOINT_LIMITS)
        assert "t=0.2," in line
    for header in ("UR5e", "spring travel", "210 x 210 mm", "servoj per stroke"):
        assert header in script, header


@pytest.mark.slow
def test_the_cli_exports_an_image_file_and_refuses_unsafe_motion(tmp_path, monkeypatch, capsys):
    drawing = np.full((64, 64), 255, np.uint8)
    drawing[20:44, 30:34] = 0  # a dark bar on white paper
    Image.fromarray(drawing).save(tmp_path / "bar.png")
    args = ["--ckpt", "pretrained", "--targets", str(tmp_path / "bar.png")]
    out = tmp_path / "bar.svg"
    assert export.main([*args, "--format", "svg", "--out", str(out)]) == 0
    assert _svg_lines(out.read_text())
    monkeypatch.setattr(trajectory, "UR5E", dataclasses.replace(trajectory.UR5E,
                                                                tcp_speed=0.01))
    refused = tmp_path / "refused.script"
    assert export.main([*args, "--format", "urscript", "--out", str(refused)]) == 2
    assert not refused.exists()
    assert "unsafe, nothing written: stroke 0: TCP speed" in capsys.readouterr().err
    for origin, why in (("0.1,0.5,0.2", "must lie on the table"),
                        ("0.5,0.9,0", "cannot hold the pen")):
        assert export.main([*args, "--format", "svg", "--out", str(tmp_path / "no.svg"),
                            "--canvas-origin", origin]) == 2
        assert why in capsys.readouterr().err
        assert not (tmp_path / "no.svg").exists()


def test_a_moved_sheet_gets_joints_that_draw_the_same_sketch_there(deployed, path):
    env = deployed[0].stroker_env
    offset = np.array([0.04, 0.03])
    moved, error = trajectory.retarget(path, offset)
    assert error < 1e-4
    assert np.abs(moved.servo_targets - path.servo_targets).max() > 0.01  # the joints moved
    replayed = trajectory.replay(moved, env)
    shifted = path.trace_m + np.array([*offset, 0.0])
    np.testing.assert_allclose(replayed.tips[..., :2], shifted[..., :2], atol=5e-4)
    # The pen's height while it lands depends on the arm's dynamics at the new pose.
    np.testing.assert_allclose(replayed.tips[..., 2], shifted[..., 2], atol=1e-3)
    centre = robot.DRAWING_CENTRE + offset
    assert trajectory.violations(moved, replayed, sheet_centre=centre) == []
    assert "centre at x=0.040 y=0.530" in trajectory.to_urscript(moved, sheet_centre=(*centre, 0))
