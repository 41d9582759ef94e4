"""experiments.paper.strokers: per-window error summaries, and a tiny run on the shipped Stroker."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ddhrl.deploy import policy
from ddhrl.stroker.config import StrokerConfig
from experiments.paper import stroker_press, strokers


def test_window_rows_summarise_safe_strokes_per_window():
    tips = np.array([[1.0, 3.0], [2.0, 100.0], [4.0, 6.0], [0.5, 0.5]])  # (strokes, arms)
    unsafe = np.zeros_like(tips)
    unsafe[1, 1] = 1.0  # excluded from the first window's errors, counted as unsafe
    per_stroke = {"tip_error_mm": tips, "angle_error_deg": tips, "euler_error_deg": 2 * tips,
                  "unsafe": unsafe}
    first, second = strokers.window_rows(per_stroke, window=2)
    assert first["strokes"] == "0-1" and second["strokes"] == "2-3"
    assert first["tip_error_mm"] == pytest.approx(2.0)
    assert first["over_half_pixel"] == pytest.approx(1 / 3)
    assert first["euler_error_deg"] == pytest.approx(4.0)
    assert first["unsafe"] == pytest.approx(0.25) and second["unsafe"] == 0.0
    assert second["tip_error_mm"] == pytest.approx(2.75)
    assert second["tip_error_mm_p99"] == pytest.approx(np.percentile([4.0, 6.0, 0.5, 0.5], 99))


def test_physics_evaluates_a_kinematically_trained_stroker_in_physics():
    trained = StrokerConfig(mode="kinematic", n_substeps=100)
    for sim in ("mujoco", "mjx"):
        physics = strokers.evaluation_env(trained, sim)
        assert physics.sim == sim and physics.config.mode == "physics"
        assert physics.config.n_substeps == 100
    assert strokers.evaluation_env(trained, "kinematic").config.mode == "kinematic"
    shipped = StrokerConfig(mode="physics", n_substeps=100)
    assert strokers.evaluation_env(shipped, "kinematic").sim == "kinematic"


@pytest.mark.skipif(not policy.PRETRAINED.is_dir(), reason="no checkpoints/pretrained")
@pytest.mark.slow  # the shipped IK-residual Stroker compiles its IK step; the others run fast
def test_goal_windows_of_the_shipped_stroker():
    windows, overall = strokers.goal_windows(strokers.load_stroker("pretrained"), "kinematic",
                                             arms=4, strokes=4, window=2)
    assert [w["strokes"] for w in windows] == ["0-1", "2-3"] and overall["strokes"] == "0-3"
    means = [row["tip_error_mm"] for row in windows]
    assert min(means) <= overall["tip_error_mm"] <= max(means)
    for row in windows:
        assert 0.0 <= row["tip_error_mm"] < 50.0 and 0.0 <= row["unsafe"] <= 1.0


def test_stroker_press_reports_signed_misses_and_refuses_a_bad_group(tmp_path, capsys):
    out = tmp_path / "press.json"
    assert stroker_press.main(["--group", "scratch=scratch", "--arms", "8", "--strokes", "4",
                               "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["groups"]["scratch"]["rows"]
    assert 0 < row["strokes"] <= 32
    assert all(np.isfinite(row[k]) for k in stroker_press.COLUMNS)
    # A trained Stroker misses by millimetres at most, on average and in any direction.
    assert abs(row["miss_x_mm"]) < 5 and abs(row["miss_z_mm"]) < 5
    assert row["mean_xy_miss_norm_mm"] == pytest.approx(np.hypot(row["miss_x_mm"],
                                                                 row["miss_y_mm"]))
    assert 0.0 <= row["down_barely_inked"] <= 1.0
    assert "| scratch | 1 |" in out.with_suffix(".md").read_text()
    assert stroker_press.main(["--group", "scratch", "--out", str(tmp_path / "bad.json")]) == 2
    assert "expected NAME=RUN" in capsys.readouterr().err
    assert not (tmp_path / "bad.json").exists()


def test_stroker_overshoot_bins_the_misses_and_refuses_a_bad_group(tmp_path, capsys):
    from experiments.paper import stroker_overshoot

    out = tmp_path / "overshoot.json"
    assert stroker_overshoot.main(["--group", "scratch=scratch", "--arms", "16", "--strokes",
                                   "8", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["groups"]["scratch"]["rows"]
    bins = [k[2:] for k in row if k.startswith("n_")]
    assert sum(row[f"n_{b}"] for b in bins) == row["strokes"] <= 128
    assert row["tip_noise_mm"] > 0 and row["perp_miss_mm"] >= 0
    # The Eq. 2 optimum falls with the stroke's length (the direction term's pull).
    optimal = [row["optimal_overshoot"][b] for b in bins]
    assert optimal[0] > optimal[-1]
    assert "| scratch | 1 |" in out.with_suffix(".md").read_text()
    assert stroker_overshoot.main(["--group", "=scratch", "--out", str(tmp_path / "b.json")]) == 2
    assert "expected NAME=RUN" in capsys.readouterr().err


def test_commander_corrections_count_the_episode_s_strokes(tmp_path):
    from experiments.paper import commander_corrections

    out = tmp_path / "corrections.json"
    assert commander_corrections.main(["--group", "pretrained=pretrained", "--targets",
                                       "builtin:test", "--limit", "4", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["groups"]["pretrained"]["rows"]
    assert row["pen_down"] + row["pen_up"] == 50
    assert 0.0 <= row["moved"] <= 1.0 and row["across_px"] >= 0 and 0 < row["rel_l2"] < 1.5
    assert "| pretrained | 1 |" in out.with_suffix(".md").read_text()
