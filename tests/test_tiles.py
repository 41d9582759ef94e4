"""Tiled sketches (``ddhrl.commander.tiles``): K = 1 is the plain sketch, a residual that
repeats one tile's drawing is drawn the same in every tile, seams are measured, and the tiled
plot (``ddhrl.export --tiles``) lies on its page with strokes in every tile."""

import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl import data
from ddhrl.commander import tiles
from ddhrl.commander.env import make_sketcher
from ddhrl.deploy.policy import load_pair

SIZE = 42


@pytest.fixture(scope="module")
def commander():
    policy = load_pair("pretrained").commander
    return tiles.sketch_env(policy.config.env), policy.networks.actor, policy.actor_params


def test_tiles_split_join_and_resample_invert():
    image = jnp.arange(84 * 84, dtype=jnp.float32).reshape(84, 84)
    parts = tiles.split_tiles(image, 2)
    assert parts.shape == (4, SIZE, SIZE)
    np.testing.assert_array_equal(parts[1], image[:42, 42:])  # row-major: top right second
    np.testing.assert_array_equal(tiles.join_tiles(parts, 2), image)
    small = jnp.asarray(np.random.default_rng(0).random((SIZE, SIZE)), jnp.float32)
    np.testing.assert_array_equal(tiles.downsample(tiles.upsample(small, 3), 3), small)


def test_k1_is_the_plain_sketch(commander):
    env, actor, params = commander
    targets = data.load("builtin:test", size=SIZE, limit=4).images
    plain, _ = make_sketcher(env, actor)(params, targets)
    tiled = tiles.make_tiled_sketcher(env, actor, 1)(params, targets)
    np.testing.assert_array_equal(tiled.canvas, plain)
    assert int(tiled.tiles_drawn.sum()) == 0


def test_a_repeated_drawing_is_drawn_the_same_in_every_tile(commander):
    env, actor, params = commander
    drawing = data.load("builtin:test", size=SIZE, limit=1).images[0]
    k = 3
    canvases, p0, p1, down, drawn = tiles.tile_pass(env, actor, params,
                                                    jnp.tile(drawing, (k, k)), k)
    assert bool(drawn.all())
    offset = tiles.tile_origins(k, SIZE)[:, None]
    for i in range(1, k * k):
        np.testing.assert_allclose(canvases[i], canvases[0], atol=1e-6)
        np.testing.assert_allclose(p0[i] - offset[i], p0[0], atol=1e-4)
        np.testing.assert_allclose(p1[i] - offset[i], p1[0], atol=1e-4)
        np.testing.assert_array_equal(down[i], down[0])
    assert float(down[0].sum()) > 0


def test_a_blank_tile_is_not_drawn(commander):
    env, actor, params = commander
    residual = jnp.zeros((2 * SIZE, 2 * SIZE)).at[:SIZE, :SIZE].set(
        data.load("builtin:test", size=SIZE, limit=1).images[0])
    *_, down, drawn = tiles.tile_pass(env, actor, params, residual, 2)
    np.testing.assert_array_equal(drawn, [True, False, False, False])
    assert float(down[1:].sum()) == 0


def test_windows_at_any_origin_split_and_join_as_the_grid_does():
    image = jnp.arange(126 * 126, dtype=jnp.float32).reshape(126, 126) / 126**2
    origins = tiles.offset_origins(3, SIZE)
    parts = tiles.split_windows(image, origins, SIZE)
    np.testing.assert_array_equal(parts[1], image[21:63, 63:105])  # row-major: top right second
    np.testing.assert_array_equal(tiles.split_tiles(image, 3),
                                  tiles.split_windows(image, tiles.tile_origins(3, SIZE), SIZE))
    joined = np.asarray(tiles.join_windows(parts, origins, (126, 126)))
    np.testing.assert_array_equal(joined[:21], 0.0)  # outside every window: blank
    np.testing.assert_allclose(joined[21:105, 21:105], image[21:105, 21:105], rtol=1e-6)
    overlapping = jnp.asarray([[0, 0], [21, 21]], jnp.float32)  # a tile and an offset window
    joined = np.asarray(tiles.join_windows(tiles.split_windows(image, overlapping, SIZE),
                                           overlapping, (126, 126)))
    both = 1 - (1 - image[21:42, 21:42]) ** 2  # where they overlap, the ink is composited
    np.testing.assert_allclose(joined[21:42, 21:42], both, rtol=1e-5)
    np.testing.assert_allclose(joined[42:63, 42:63], image[42:63, 42:63], rtol=1e-6)


@pytest.mark.parametrize("k", [2, 3, 4])
def test_offset_windows_are_centred_on_inner_corners_and_run_along_every_inner_border(k):
    origins = np.asarray(tiles.offset_origins(k, SIZE))
    corners = [(SIZE * i, SIZE * j) for j in range(1, k) for i in range(1, k)]  # (x, y) row-major
    np.testing.assert_array_equal(origins + SIZE // 2, corners)
    assert origins.min() >= 0 and origins.max() + SIZE <= k * SIZE
    # Every inner border's pixels, but for the half tile at the sheet's edge, lie on the middle
    # column (vertical borders) or row (horizontal ones) of some window, and every border's
    # middle is among them.
    middle = np.zeros((k * SIZE, k * SIZE), bool)
    for x, y in origins.astype(int):
        middle[y:y + SIZE, x + SIZE // 2] = True
        middle[y + SIZE // 2, x:x + SIZE] = True
    inner = slice(SIZE // 2, k * SIZE - SIZE // 2)
    for border in range(SIZE, k * SIZE, SIZE):
        assert middle[inner, border].all() and middle[border, inner].all()
        assert middle[k * SIZE // 2, border] and middle[border, k * SIZE // 2]


def test_ink_on_a_tile_border_alone_gets_strokes_from_the_seam_pass(commander):
    env, actor, params = commander
    k = 2
    target = jnp.zeros((1, k * SIZE, k * SIZE)).at[:, 20:64, 41:43].set(1.0)  # on x = 42
    target = target.at[:, 41:43, 20:64].set(1.0)  # and on y = 42: a cross on the corner
    none = tiles.make_tiled_sketcher(env, actor, k, seams="none")(params, target)
    tiled = tiles.make_tiled_sketcher(env, actor, k, seams="offset")(params, target)
    assert none.starts.shape[1] == 1 + k * k
    assert tiled.starts.shape[1] == 1 + k * k + (k - 1) ** 2
    np.testing.assert_array_equal(tiled.down[:, :1 + k * k], none.down)  # the same before it
    assert float(tiled.down[0, 1 + k * k:].sum()) > 0
    assert int(tiled.strokes[0]) == int(tiled.down[0].sum())


@pytest.mark.parametrize("k", [2, pytest.param(3, marks=pytest.mark.slow)])
def test_the_seam_pass_plan_stays_inside_the_sheet_in_mm(commander, k):
    env, actor, params = commander
    targets = data.load("builtin:test", size=k * SIZE, limit=2).images
    tiled = tiles.make_tiled_sketcher(env, actor, k, seams="offset")(params, targets)
    mm = 5.0
    for index in range(len(targets)):
        episodes = tiles.plan_mm(tiled, index, k, mm)
        assert len(episodes) == 1 + k * k + (k - 1) ** 2
        for starts, ends, _ in episodes[1 + k * k:]:
            for points in (starts, ends):
                assert points.min() >= 0 and points.max() <= SIZE * mm  # the 210 mm sheet


def test_the_seam_pass_is_an_option_of_two_names(commander):
    env, actor, _ = commander
    with pytest.raises(ValueError, match="seams must be one of"):
        tiles.make_tiled_sketcher(env, actor, 2, seams="overlap")


def test_seam_band_lies_around_inner_borders_only():
    band = np.asarray(tiles.seam_mask(2, SIZE))
    np.testing.assert_array_equal(np.flatnonzero(band[0]), np.arange(39, 45))  # 3 px each side
    assert not tiles.seam_mask(1, SIZE).any()
    target = jnp.ones((1, 84, 84))
    sketch = target.at[:, :, 41].set(0.0)  # an error in the band alone
    rel = tiles.seam_rel_l2(tiles.seam_errors(sketch, target, 2, SIZE))
    assert rel["interior_rel_l2"] == 0.0
    assert rel["seam_rel_l2"] == pytest.approx(np.sqrt(84 / band.sum()), rel=1e-5)


def test_a_tiled_sketch_is_finer_than_the_plain_one_and_its_seams_are_measured(commander):
    env, actor, params = commander
    k = 2
    targets = data.load("builtin:test", size=k * SIZE, limit=4).images
    tiled = tiles.make_tiled_sketcher(env, actor, k)(params, targets)
    assert tiled.canvas.shape == targets.shape
    assert int(tiled.tiles_drawn.sum()) > 0
    sketch, plain = (np.linalg.norm((c - targets).reshape(4, -1), axis=1)
                     for c in (tiled.canvas, tiled.plain))
    assert sketch.mean() < plain.mean()
    for canvas in (tiled.canvas, tiled.pasted):
        rel = tiles.seam_rel_l2(tiles.seam_errors(canvas, targets, k, SIZE))
        assert all(np.isfinite(v) and v > 0 for v in rel.values())


def test_without_a_coarse_pass_the_tiles_sketch_the_whole_target(commander):
    env, actor, params = commander
    k = 2
    targets = data.load("builtin:test", size=k * SIZE, limit=2).images
    none = tiles.make_tiled_sketcher(env, actor, k, "none", seams="none")(params, targets)
    thin = tiles.make_tiled_sketcher(env, actor, k, "tile", seams="none")(params, targets)
    assert float(np.abs(none.coarse).max()) == 0.0 and float(none.down[:, 0].sum()) == 0.0
    assert float(thin.down[:, 0].sum()) > 0 and float(thin.coarse.max()) > 0
    np.testing.assert_array_equal(none.plain, thin.plain)  # played either way
    for i, target in enumerate(targets):  # the tiles' residual is the target itself
        *_, down, _ = tiles.tile_pass(env, actor, params, jnp.asarray(target), k)
        np.testing.assert_array_equal(none.down[i, 1:], down)
    assert int(none.strokes.sum()) == int(none.down[:, 1:].sum())
    with pytest.raises(ValueError, match="coarse_pen must be one of"):
        tiles.make_tiled_sketcher(env, actor, k, "thick")


@pytest.mark.parametrize(("option", "named"), [
    (["--sim", "kinematic"], "not kinematic"), (["--sim", "mjx"], "not mjx"),
    (["--robot", "panda"], "--robot"), (["--condition", "crayon_paper"], "--condition"),
    (["--sim", "mujoco", "--no-sync"], "--no-sync"),
    (["--sim", "mujoco", "--substeps", "40"], "--substeps")])
def test_eval_tiles_refuses_what_the_arm_cannot_draw_them_with_in_one_line(tmp_path, capsys,
                                                                            option, named):
    from ddhrl.cli import eval as evaluation

    code = evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            *option, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and named in err[0], err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow  # native physics for every stroke of two tiled sketches
def test_eval_tiles_on_the_arm_measures_what_the_pen_left_at_the_tiles_resolution(tmp_path):
    import json

    from ddhrl.cli import eval as evaluation

    out = tmp_path / "out"
    assert evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            "--limit", "2", "--sim", "mujoco", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sim"] == "mujoco" and metrics["robot"] == "ur5e" and metrics["stopped"] == 0
    assert metrics["command"] == ("python -m ddhrl.eval --ckpt pretrained --targets builtin:test "
                                  f"--tiles 2 --limit 2 --sim mujoco --out {out}")
    # The precise Stroker draws the plan nearly as planned, at the tiles' pen width: real ink
    # within a little of the imaginary canvas's, and far closer than the plain sketch's.
    assert metrics["rel_l2"] <= metrics["real_rel_l2"] < min(metrics["rel_l2"] + 0.2,
                                                              metrics["plain_rel_l2"])
    assert metrics["real_chamfer_mm"] < metrics["plain_chamfer_mm"]
    assert metrics["strokes_executed"] >= metrics["strokes"]
    rows = (out / "per_target.csv").read_text().splitlines()
    assert "real_rel_l2" in rows[0] and len(rows) == 3


def test_eval_tiles_writes_the_tiled_sketches_and_metrics(tmp_path):
    import json

    from ddhrl.cli import eval as evaluation

    out = tmp_path / "out"
    assert evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            "--limit", "2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["tiles"] == 2 and metrics["n_targets"] == 2
    assert {"rel_l2", "plain_rel_l2", "chamfer_mm", "seam_rel_l2", "s_per_sketch"} <= set(metrics)
    assert (out / "sketches.png").is_file() and (out / "targets" / "0001.png").is_file()
    assert len((out / "per_target.csv").read_text().splitlines()) == 3


def test_eval_tiles_takes_the_seam_pass_and_refuses_it_without_tiles(tmp_path, capsys):
    import json

    from ddhrl.cli import eval as evaluation

    out = tmp_path / "out"
    assert evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            "--seam-pass", "--limit", "2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["seams"] == "offset" and metrics["tiles_drawn"] <= 5
    capsys.readouterr()
    assert evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test",
                            "--no-seam-pass", "--out", str(tmp_path / "plain")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tiles" in err[0] and not (tmp_path / "plain").exists()


def test_export_tiles_plots_the_seam_pass_inside_the_margins(tmp_path, capsys):
    from plot_files import svg_page_and_lines

    from ddhrl.cli import export

    grid = _grid_png(tmp_path / "grid.png")
    out = tmp_path / "seams.svg"
    assert export.main(["--ckpt", "pretrained", "--targets", str(grid), "--tiles", "2",
                        "--seam-pass", "--paper", "a4", "--margin", "15", "--format", "svg",
                        "--out", str(out)]) == 0
    assert "2 x 2 tiles and a seam pass of 1 x 1 (" in capsys.readouterr().out
    (width, height), lines = svg_page_and_lines(out.read_text())
    points = np.concatenate(lines)
    assert lines and np.all(points >= 15 - 1e-3)
    assert np.all(points[:, 0] <= width - 15 + 1e-3) and np.all(points[:, 1] <= height - 15 + 1e-3)


def test_evaluate_reports_progress_over_sketches_and_tiles(commander):
    env, actor, params = commander
    k = 2
    targets = data.load("builtin:test", size=k * SIZE, limit=3).images
    calls = []
    result = tiles.evaluate(tiles.make_tiled_sketcher(env, actor, k), params, targets, k, 5.0,
                            batch=2, progress=lambda n, drawn: calls.append((n, drawn)))
    assert [n for n, _ in calls] == [2, 1]
    assert sum(d for _, d in calls) == int(result["sketches"].tiles_drawn.sum())


def test_eval_tiles_progress_bar_is_shown_on_a_terminal_only(monkeypatch, capsys):
    from ddhrl.cli import common

    for tty in (False, True):
        monkeypatch.setattr("sys.stderr.isatty", lambda tty=tty: tty)
        with common.tiles_progress("eval", 3, 2, tiles.windows(2, "none")) as progress:
            progress(2, 5)
            progress(1, 2)
        err = capsys.readouterr().err
        assert ("eval 2x2 tiles" in err) == tty


@pytest.mark.slow
def test_a_refined_player_of_no_steps_draws_the_policys_tiled_sketch(commander):
    from ddhrl.commander import refine

    env, actor, params = commander
    k = 2
    targets = data.load("builtin:test", size=k * SIZE, limit=2).images
    policy = tiles.make_tiled_sketcher(env, actor, k)(params, targets)
    player = tiles.refined_player(env, actor, refine.RefineConfig(steps=0))
    refined = tiles.make_tiled_sketcher(env, actor, k, player=player)(params, targets)
    np.testing.assert_allclose(refined.canvas, policy.canvas, atol=1e-4)
    np.testing.assert_array_equal(refined.strokes, policy.strokes)


@pytest.mark.slow
def test_eval_tiles_refines_every_episode_when_asked(tmp_path):
    import json

    from ddhrl.cli import eval as evaluation

    out = tmp_path / "out"
    assert evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            "--refine", "3", "--limit", "2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["refine"] == 3 and metrics["n_targets"] == 2
    args = evaluation.parse_args(["--ckpt", "pretrained", "--targets", "builtin:test",
                                  "--tiles", "2", "--refine", "3"])
    assert evaluation.check_args(args) is None


def _grid_png(path, size=168, step=14):
    """Dark lines every ``step`` px both ways on white paper: ink in every part of the sheet."""
    from PIL import Image

    picture = np.full((size, size), 255, np.uint8)
    picture[step // 2::step, :] = 0
    picture[:, step // 2::step] = 0
    Image.fromarray(picture).save(path)
    return path


def _pen_up_mm(lines):
    return float(sum(np.linalg.norm(b[0] - a[-1]) for a, b in zip(lines[:-1], lines[1:],
                                                                  strict=True)))


def test_export_tiles_plots_in_mm_inside_the_margins_ordered_never_longer(tmp_path, capsys):
    import xml.etree.ElementTree as ET

    from plot_files import svg_page_and_lines

    from ddhrl.cli import export

    grid = _grid_png(tmp_path / "grid.png")
    args = ["--ckpt", "pretrained", "--targets", str(grid), "--tiles", "2", "--paper", "a4",
            "--margin", "15", "--format", "svg"]
    parsed = {}
    for name, extra in (("ordered", []), ("kept", ["--keep-order"])):
        out = tmp_path / f"{name}.svg"
        assert export.main([*args, "--out", str(out), *extra]) == 0
        said = capsys.readouterr().out
        assert f"({tiles.windows(2, tiles.DEFAULT_SEAMS)} drawn)" in said  # every tile's
        assert said.count("2 x 2 tiles") == 1 and "210 x 297 mm page" in said
        text = out.read_text()
        size, lines = svg_page_and_lines(text)
        assert size == (210, 297) and lines
        points = np.concatenate(lines)
        assert np.all(points >= 15 - 1e-6) and np.all(points <= np.array(size) - 15 + 1e-6)
        assert 'stroke-width="0.375"' in text  # the plain sketch's pen over K
        meta = ET.fromstring(text).find(".//{urn:ddhrl:plot}plot")
        assert float(meta.get("pen_up_mm_after")) <= float(meta.get("pen_up_mm_before"))
        parsed[name] = lines
    assert _pen_up_mm(parsed["ordered"]) <= _pen_up_mm(parsed["kept"]) + 1e-6
    assert (tmp_path / "ordered_stages").is_dir()


def test_a_tiled_plot_of_ink_everywhere_has_strokes_in_every_tile(commander):
    from ddhrl.deploy import deployer, plot

    env, actor, params = commander
    k, mm = 2, env.config.geometry.metres_per_px * 1000
    target = np.ones((1, k * SIZE, k * SIZE), np.float32)
    target[:, :, ::7] = 0.0  # ink everywhere but for thin gaps
    sketch = tiles.make_tiled_sketcher(env, actor, k)(params, target)
    episodes = tiles.plan_mm(sketch, 0, k, mm)
    windows = tiles.windows(k, tiles.DEFAULT_SEAMS)  # the tiles, then any seam pass's
    assert len(episodes) == 1 + windows
    side = SIZE * mm / k  # a tile's side on the sheet, mm
    for tile, (starts, ends, down) in enumerate(episodes[1:1 + k * k]):
        lines = plot.pen_down_lines(starts, ends, down)
        assert lines, f"tile {tile} drew nothing"
        corner = np.array([tile % k, tile // k]) * side  # row-major
        points = np.concatenate(lines)  # a tile's pen stays on its canvas
        assert np.all(points >= corner - 1e-4) and np.all(points <= corner + side + 1e-4)
    lines, strokes, drawn = deployer.tiled_lines(load_pair("pretrained").commander, target, k)
    assert drawn == windows and strokes == int(sketch.strokes[0])
    flat = [line for s, e, d in episodes for line in plot.pen_down_lines(s, e, d)]
    assert len(lines) == len(flat)
    for got, want in zip(lines, flat, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-3)


@pytest.mark.parametrize("options, said", [
    (["--tiles", "0", "--format", "svg"], "--tiles must be in 1..16"),
    (["--tiles", "2", "--format", "svg", "--robot", "panda"], "drop --robot"),
    (["--tiles", "2", "--format", "gcode", "--source", "robot"], "drop --source robot"),
    (["--tiles", "2", "--format", "svg", "--canvas-origin", "0.5,0.1,0"], "--canvas-origin"),
    (["--seam-pass", "--format", "svg"], "go with --tiles K only"),
])
def test_export_tiles_refuses_what_it_cannot_plot_in_one_line(tmp_path, capsys, options, said):
    from ddhrl.cli import export

    out = tmp_path / "out.file"
    assert export.main(["--ckpt", "pretrained", "--targets", "builtin:test", *options,
                        "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and said in err[0], err
    assert not out.exists()


def test_export_tiles_writes_gcode_and_hpgl_through_the_same_plan(tmp_path, capsys):
    from plot_files import gcode_lines

    from ddhrl.cli import export
    from ddhrl.deploy import plot, plotters

    grid = _grid_png(tmp_path / "grid.png")
    args = ["--ckpt", "pretrained", "--targets", str(grid), "--tiles", "2", "--paper", "a4",
            "--margin", "15"]
    said = {}
    for fmt in ("gcode", "hpgl"):
        assert export.main([*args, "--format", fmt, "--out", str(tmp_path / f"grid.{fmt}")]) == 0
        said[fmt] = capsys.readouterr().out
        assert "2 x 2 tiles" in said[fmt]
        assert f"({tiles.windows(2, tiles.DEFAULT_SEAMS)} drawn)" in said[fmt]
    summary = said["gcode"].split("; ")[1]
    assert summary in said["hpgl"] and "HPGL for the hp7475a" in said["hpgl"]
    generic = plotters.get("generic")
    lines, _ = gcode_lines((tmp_path / "grid.gcode").read_text(), generic.pen_up,
                           generic.pen_down, 297.0)
    points = np.concatenate(lines)
    assert np.all(points >= 15 - 1e-3) and np.all(points <= np.array([210, 297]) - 15 + 1e-3)
    down_mm = sum(float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()) for line in lines)
    import vpype as vp

    unit_mm = vp.config_manager.get_plotter_config("hp7475a").plotter_unit_length / plot.PX_PER_MM
    hpgl_mm = plot._hpgl_pen_down((tmp_path / "grid.hpgl").read_text()) * unit_mm
    assert hpgl_mm == pytest.approx(down_mm, rel=1e-2)


def test_a_tracking_plan_cuts_every_move_into_strokes_a_goal_can_reach():
    from ddhrl.deploy import rollout

    lines = [np.array([[30.0, 30.0], [31.0, 30.0], [31.0, 40.0]]), np.array([[2.0, 2.0],
                                                                              [3.0, 3.0]])]
    ends, downs = rollout.tracking_plan(lines, [21.0, 21.0], 4.0)
    steps = np.abs(np.diff(np.concatenate([[[21.0, 21.0]], ends]), axis=0))
    assert steps.max() <= 4.0 + 1e-5
    # Up to each line's start, down in place there, then down along it; every point of every
    # line is an end.
    for line in lines:
        for point in line:
            assert np.min(np.abs(ends - point).max(axis=1)) < 1e-5
    starts = [int(np.argmin(np.abs(ends - line[0]).max(axis=1))) for line in lines]
    assert all(downs[i] == 0 and downs[i + 1] == 1 for i in starts)
    np.testing.assert_allclose([ends[i + 1] for i in starts], [line[0] for line in lines])
    assert downs.sum() == 2 + 1 + 3 + 1  # two landings; (31, 30); (31, 40) in three; (3, 3)


def test_the_arm_draws_given_lines_as_tracked_strokes(commander):
    from ddhrl.deploy import deployer, rollout

    pair = load_pair("pretrained")
    deployment = rollout.make_rollout(*pair, rollout.RolloutConfig(sim="kinematic"))
    square = np.array([[95.0, 95.0], [115.0, 95.0], [115.0, 115.0], [95.0, 115.0], [95.0, 95.0]])
    target = np.zeros((1, SIZE, SIZE), np.float32)
    target[0, 19:23, 19:23] = 1.0
    sketches = deployer.draw_lines(deployment, *pair, [square, square[:2] + 40], target)
    cfg = deployment.commander_env.config
    mm = cfg.geometry.metres_per_px * 1000
    ends, downs = rollout.tracking_plan([square / mm, (square[:2] + 40) / mm], [21, 21],
                                        cfg.half_size)
    assert sketches.pen_down.shape == (1, len(downs))
    np.testing.assert_array_equal(sketches.pen_down[0], downs)
    assert sketches.executed.all()
    np.testing.assert_allclose(sketches.commanded[0], ends, atol=1e-4)  # the plan, as aimed
    error_mm = mm * np.linalg.norm(sketches.reached[0] - ends, axis=1)
    assert error_mm.mean() < 2.0, error_mm  # the Stroker tracks it
    assert float(sketches.real.sum()) > 0


@pytest.mark.slow
def test_the_ur5e_program_of_a_tiled_sketch_passes_its_limits_in_vpypes_order(tmp_path, capsys):
    import json
    import re

    from ddhrl.cli import export

    args = ["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2"]
    script, path = tmp_path / "tiled.script", tmp_path / "tiled.json"
    assert export.main([*args, "--format", "urscript", "--out", str(script)]) == 0
    said = capsys.readouterr().out
    assert "2 x 2 tiles" in said and "checked against the UR5e limits" in said
    assert "lines in vpype's order, tracked open loop" in said
    assert script.read_text().count("servoj(") > 0
    assert export.main([*args, "--format", "trajectory", "--keep-order", "--out",
                        str(path)]) == 0
    said = capsys.readouterr().out
    assert "in the Commander's order" in said
    # Every pen-down stroke of the plan is one of the arm's (none is longer than a goal
    # reaches), and each line begins with one more that lands the pen in place.
    planned = int(re.search(r"(\d+) pen-down strokes of the Commander's plan", said).group(1))
    downs = [stroke["pen_down"] for stroke in json.loads(path.read_text())["strokes"]]
    landings = sum(1 for before, now in zip([0, *downs[:-1]], downs, strict=True)
                   if now and not before)
    assert sum(downs) == planned + landings and planned > 0 and landings > 0
