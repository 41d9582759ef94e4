"""The deployment benchmark: its settings parse as ddhrl.eval's options, and it times repeats."""

import json

import pytest

from experiments.bench import rollout as bench_rollout


def test_settings_parse_as_the_eval_options():
    config = bench_rollout.parse_setting("40:0.005:implicitfast:fixed")
    assert config.n_substeps == 40 and dict(config.physics) == {
        "timestep": 0.005, "integrator": "implicitfast", "solver_loop": "fixed"}
    assert dict(bench_rollout.parse_setting("100").physics) == {}
    assert bench_rollout.parse_setting("40:0.005:implicitfast:fixed:4").physics[
        "substep_unroll"] == 4
    assert "substep_unroll" not in bench_rollout.parse_setting("40").physics
    assert bench_rollout.parse_setting("kinematic").sim == "kinematic"
    for bad in ("", "fast", "40:x", "40:0.005:euler:fixed:more", "40:0.005:rk9",
                "40:0.005:euler:fixed:0", "40:0.005:euler:fixed:4:1"):
        with pytest.raises(ValueError):
            bench_rollout.parse_setting(bad)


def test_times_every_repeat_and_reports_what_it_drew(tmp_path):
    out = tmp_path / "bench.json"
    assert bench_rollout.main(["--setting", "kinematic", "--limit", "2", "--repeats", "3",
                               "--strokes", "2", "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    (row,) = payload["results"]
    assert row["setting"] == "kinematic" and row["sim"] == "kinematic"
    assert len(row["sketches_per_s"]) == 3 and all(r > 0 for r in row["sketches_per_s"])
    assert min(row["sketches_per_s"]) <= row["median_sketches_per_s"] <= max(
        row["sketches_per_s"])
    assert 0.0 < row["rel_l2_real"] <= 2.0 and row["stopped"] == 0.0
    assert payload["n_targets"] == 2 and payload["machine"]["commit"]
    assert payload["robot"] is None


def test_times_the_pair_s_stroker_of_the_arm_asked_for(tmp_path):
    out = tmp_path / "bench.json"
    assert bench_rollout.main(["--robot", "panda", "--setting", "kinematic", "--limit", "2",
                               "--repeats", "1", "--strokes", "2", "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    assert payload["robot"] == "panda" and payload["results"][0]["stopped"] == 0.0


def test_a_bad_setting_is_one_line_and_exit_2(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert bench_rollout.main(["--setting", "40:x", "--out", str(out)]) == 2
    assert "40:x" in capsys.readouterr().err and not out.exists()
