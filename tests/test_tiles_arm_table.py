"""experiments.paper.tiles_arm: a row per tiled run drawn by the arm, and nothing else."""

import json

from experiments.paper import tiles_arm

RUN = {"targets": "data:eval/unipen_digits.npz", "tiles": 4, "rel_l2": 0.75, "real_rel_l2": 0.78,
       "plain_rel_l2": 1.64, "chamfer_mm": 0.556, "real_chamfer_mm": 0.561,
       "plain_chamfer_mm": 2.04, "stopped": 0.0, "strokes": 52.9, "strokes_executed": 110,
       "n_targets": 32, "device": "cpu:cpu", "ckpt": "/x/checkpoints/pretrained",
       "condition": "sim", "robot": "ur5e", "commit": "abc1234"}


def write(folder, name, metrics):
    (folder / name).mkdir()
    (folder / name / "metrics.json").write_text(json.dumps(metrics))


def test_the_table_has_a_row_a_run_sorted_by_targets_and_k(tmp_path):
    write(tmp_path, "b", RUN)
    write(tmp_path, "a", {**RUN, "tiles": 2, "real_rel_l2": 0.61, "commit": "def5678"})
    assert tiles_arm.main([str(tmp_path)]) == 0
    text = (tmp_path / "README.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| data:")]
    assert [row.split(" | ")[1] for row in rows] == ["2", "4"]
    assert "| 0.610 |" in rows[0] and "| 0.780 |" in rows[1]
    assert "abc1234, def5678" in text and "checkpoint pretrained" in text


def test_a_run_not_drawn_by_the_arm_is_refused(tmp_path, capsys):
    write(tmp_path, "imaginary", {k: v for k, v in RUN.items() if k != "real_rel_l2"})
    assert tiles_arm.main([str(tmp_path)]) == 2
    assert "not a tiled run drawn by the arm (no real_rel_l2)" in capsys.readouterr().err
    assert not (tmp_path / "README.md").exists()
