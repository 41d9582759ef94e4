"""Export: the replay is the deployment, unsafe motion is refused, every format holds the
sketch it came from (URScript by a small grammar, SVG and G-code re-rasterised), the arm visits
its pen-down runs in the plot's order, and bad plot options are refused before any work."""

import dataclasses
import re

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image
from plot_files import gcode_lines, svg_page_and_lines

from ddhrl import data
from ddhrl.cli import export
from ddhrl.core import quality
from ddhrl.deploy import plot, plotters, policy, rollout, trajectory
from ddhrl.stroker import robot

UR5E = robot.get("ur5e")


STROKES = 12


@pytest.fixture(scope="module")
def deployed():
    commander, stroker = policy.load_pair(policy.resolve_checkpoint("pretrained"))
    # Target 3's first 12 strokes draw runs between pen lifts (the ordering test's).
    targets = data.load("builtin:test", size=commander.config.env.size, limit=4).images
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
    return svg_page_and_lines(text)[1]


def _gcode_lines(text):
    return gcode_lines(text, plotters.GENERIC.pen_up, plotters.GENERIC.pen_down,
                       trajectory.SHEET_MM)[0]


def _on_the_sheet(lines):
    return plot.plan(lines, plot.SHEET, plotters.GENERIC)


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
    points = trajectory.sheet_mm(path.trace_m.reshape(-1, 3)[:, :2], path.robot) / 5.0
    traced = np.asarray(rollout.draw_trace(jnp.zeros((42, 42)), jnp.asarray(points),
                                           jnp.asarray(path.contact.reshape(-1)), width))
    real = np.asarray(sketches.real[0])
    assert float(quality.chamfer_px(jnp.asarray(traced), jnp.asarray(real))) < 0.5
    for parse, text in ((_svg_lines, plot.to_svg(_on_the_sheet(robot_lines))),
                        (_gcode_lines, plot.to_gcode(_on_the_sheet(robot_lines)))):
        np.testing.assert_allclose(_raster(parse(text), width), traced, atol=2e-2)
    # The Commander's strokes, from the synced pen to each planned end: each one a segment of
    # an SVG polyline, which joins a run's strokes across the synced tip's tracking error.
    executed = np.asarray(sketches.pen_down[0]) > 0.5
    strokes = np.stack([sketches.pen[0, :-1], sketches.commanded[0]], 1)[executed] * 5.0
    commander = _on_the_sheet(trajectory.strokes_mm(path, "commander"))
    pieces = np.concatenate([np.stack([line[:-1], line[1:]], 1)
                             for line in _svg_lines(plot.to_svg(commander))])
    for stroke in np.asarray(strokes):
        gap = np.minimum(np.abs(pieces - stroke).max((1, 2)),
                         np.abs(pieces[:, ::-1] - stroke).max((1, 2)))
        assert gap.min() < 1e-3, stroke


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
    lift = UR5E.flange_pose(jnp.asarray(approach))[2, 3] - UR5E.flange_pose(
        jnp.asarray(path.start, jnp.float32))[2, 3]
    assert float(lift) == pytest.approx(trajectory.APPROACH_LIFT, abs=1e-4)
    assert [m.group(1) for m in calls if m][:2] == ["movej", "movej"]
    servos = [line for line in body if "servoj(" in line]
    assert len(servos) == STROKES
    for line in servos:
        q = [float(x) for x in re.search(r"servoj\(\[([^\]]+)\]", line).group(1).split(",")]
        assert len(q) == 6
        assert np.all(np.abs(q) <= UR5E.upper)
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
    assert export.main([*args, "--format", "svg", "--out", str(out), "--paper", "a4",
                        "--plotter", "axidraw"]) == 0
    size, lines = svg_page_and_lines(out.read_text())
    assert size == (210, 297) and lines
    said = capsys.readouterr().out.strip()
    assert "210 x 297 mm page, plotter axidraw" in said and "pen-up" in said
    script = tmp_path / "bar.script"
    assert export.main([*args, "--format", "urscript", "--out", str(script)]) == 0
    assert "runs reordered" in capsys.readouterr().out and "servoj(" in script.read_text()
    monkeypatch.setitem(trajectory.LIMITS, "ur5e", dataclasses.replace(trajectory.LIMITS["ur5e"],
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
    centre = UR5E.drawing_centre + offset
    assert trajectory.violations(moved, replayed, sheet_centre=centre) == []
    assert "centre at x=0.040 y=0.530" in trajectory.to_urscript(moved, sheet_centre=(*centre, 0))


def _ink_mm(lines):
    return sum(float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) for line in lines)


def _farthest_mm(lines, from_lines):
    """The largest distance from a point of ``lines`` to the nearest point of ``from_lines``."""
    a, b = np.concatenate(lines), np.concatenate(from_lines)
    return float(np.sqrt(((a[:, None] - b[None]) ** 2).sum(-1)).min(1).max())


def test_the_arm_visits_its_runs_in_the_plots_order_and_draws_the_same_ink_safely(deployed):
    deployment, sketches = deployed
    env = deployment.stroker_env
    path = trajectory.from_sketches(sketches, 3, env)
    runs = trajectory.pen_down_runs(path.pen_down)
    assert len(runs) >= 2
    ink = trajectory.strokes_mm(path, "robot")
    programs = {}
    for order in (None, list(range(len(runs)))[::-1]):
        ordered = programs[order is None] = trajectory.visit_in_order(path, env, order=order)
        assert trajectory.violations(ordered, trajectory.replay(ordered, env)) == []
        # Whole runs, each the Stroker's servo targets unchanged, one after another.
        drawn = [ordered.servo_targets[a:b] for a, b in trajectory.pen_down_runs(
            ordered.pen_down)]
        originals = [path.servo_targets[a:b] for a, b in runs]
        if order is not None:
            for got, run in zip(drawn, order, strict=True):
                np.testing.assert_array_equal(got, originals[run])
        assert sorted(map(len, drawn)) == sorted(map(len, originals))
        # The same ink, less the tail a Commander's pen-up stroke drags as the pen lifts.
        new_ink = trajectory.strokes_mm(ordered, "robot")
        assert _farthest_mm(new_ink, ink) < 0.3
        assert _ink_mm(new_ink) > 0.95 * _ink_mm(ink)
        # The pen lifts straight up: the tilted pen's tip slides a fraction of a mm as its
        # spring unloads, and no travel touches the sheet.
        for stroke in np.flatnonzero(ordered.pen_down < 0.5):
            touching = ordered.trace_m[stroke][ordered.contact[stroke] > 0.5, :2]
            assert len(touching) == 0 or np.ptp(touching, axis=0).max() < 5e-4
    vpypes = programs[True]
    assert trajectory.pen_up_travel_mm(vpypes) <= trajectory.pen_up_travel_mm(path)
    # The Commander's pen-up strokes give way to travel, and each run ends on one lift more:
    # the program is no longer than the Commander's by more than that lift a run (since the
    # arm spec's kinematics, target 3's closed-loop sketch ends on a third, one-stroke run).
    assert len(vpypes.servo_targets) <= len(path.servo_targets) + len(runs)


@pytest.mark.parametrize("options, why", [
    (["--paper", "a9"], "paper 'a9'"),
    (["--paper", "200x150mm", "--margin", "75"], "leaves no room"),
    (["--margin", "5"], "place the sketch on a --paper"),
    (["--plotter", "plotomatic"], "unknown plotter 'plotomatic'"),
    (["--merge-tolerance", "-1"], "--merge-tolerance"),
    (["--hpgl-device", "hp7475a"], "--hpgl-device is for --format hpgl"),
    (["--format", "hpgl"], "--format hpgl needs --paper"),
])
def test_a_bad_page_or_plotter_is_one_line_exit_2_and_leaves_the_file(tmp_path, capsys, options,
                                                                      why):
    out = tmp_path / "sketch.gcode"
    out.write_text("earlier")
    assert export.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--format", "gcode",
                        "--out", str(out), *options]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("export: ") and why in err and "\n" not in err
    assert out.read_text() == "earlier" and [p.name for p in tmp_path.iterdir()] == [out.name]
