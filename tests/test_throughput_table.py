"""experiments.paper.throughput_table: a row per evaluation's metrics JSON, nothing else."""

import json

from experiments.paper import throughput_table


def test_rows_are_the_evaluations_and_the_table_reads_them(tmp_path):
    fast = {"n_targets": 1024, "substeps": 40, "timestep": 0.005, "integrator": "implicitfast",
            "refine_steps": 0, "sketches_per_s": 603.6, "rel_l2_imaginary": 0.41,
            "rel_l2_real": 0.42, "pos_error_mm": 0.18, "stopped": 0.0, "device": "gpu:X",
            "ckpt": "ckpt A", "command": "python -m ddhrl.eval --substeps 40"}
    (tmp_path / "fast.json").write_text(json.dumps(fast))
    (tmp_path / "slow.json").write_text(json.dumps({**fast, "substeps": 100,
                                                    "sketches_per_s": 290.2}))
    (tmp_path / "other.json").write_text(json.dumps({"rows": []}))  # not an evaluation
    assert throughput_table.main([str(tmp_path)]) == 0
    text = (tmp_path / "throughput.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert [r.split("`")[1] for r in rows] == ["fast.json", "slow.json"]
    assert "| 604 |" in rows[0] and "| 290 |" in rows[1] and "implicitfast" in rows[0]
    assert "python -m ddhrl.eval --substeps 40" in text


def test_a_benchmark_run_is_a_row_per_setting_with_its_gap(tmp_path):
    bench = {"command": "python -m experiments.bench.rollout --setting 35",
             "machine": {"device": "gpu:Y"}, "xla_flags": "", "ckpt": "pretrained",
             "n_targets": 1024, "repeats": 3, "results": [
                 {"setting": "35", "sketches_per_s": [1190.2, 1201.7, 1202.1],
                  "median_sketches_per_s": 1201.7, "rel_l2_imaginary": 0.40,
                  "rel_l2_real": 0.42, "stopped": 0.0},
                 {"setting": "kinematic", "sketches_per_s": [7988.3], "median_sketches_per_s":
                  7988.3, "rel_l2_imaginary": 0.40, "rel_l2_real": 0.40, "stopped": 0.0}]}
    (tmp_path / "bench.json").write_text(json.dumps(bench))
    assert throughput_table.main([str(tmp_path)]) == 0
    text = (tmp_path / "throughput.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| `")]
    assert len(rows) == 2
    assert "| `35` |" in rows[0] and "| 1202 | 1190-1202 |" in rows[0] and "| +5.0% |" in rows[0]
    assert "| `kinematic` |" in rows[1] and "| +0.0% |" in rows[1] and "gpu:Y" in rows[1]
    assert "python -m experiments.bench.rollout --setting 35" in text


def test_a_folder_without_evaluations_is_an_error(tmp_path, capsys):
    assert throughput_table.main([str(tmp_path)]) == 2
    assert "no evaluation metrics or benchmark JSON" in capsys.readouterr().err
