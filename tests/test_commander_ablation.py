"""The ablation table: a row per recipe with its seeds' mean and spread, and one-line errors."""

import json

import pytest

from ddhrl import policy
from ddhrl.data import root as data_root
from experiments import commander_ablation

needs = pytest.mark.skipif(
    not (data_root() / "quickdraw").is_dir() or not policy.PRETRAINED.is_dir(),
    reason="needs the data root's quickdraw/ and checkpoints/pretrained")


@needs
def test_a_row_holds_its_seeds_and_their_spread(tmp_path):
    out = tmp_path / "ablation.json"
    assert commander_ablation.main(["--row", "start=pretrained,pretrained", "--limit", "2",
                                    "--out", str(out)]) == 0
    summary = json.loads(out.read_text())["recipes"]["start"]["summary"]["qd_test/rel_l2"]
    assert summary["min"] == summary["max"] == summary["mean"] < 1.0
    assert "| start | 2 |" in out.with_suffix(".md").read_text()


def test_a_missing_run_or_a_malformed_row_is_one_line(tmp_path, capsys):
    out = tmp_path / "ablation.json"
    assert commander_ablation.main(["--row", f"x={tmp_path / 'nowhere'}", "--out", str(out)]) == 2
    assert commander_ablation.main(["--row", "pretrained", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("commander_ablation:") for line in err)
    assert not out.exists()


def test_the_training_record_reads_a_trainer_s_log_or_an_improved_pair_s(tmp_path):
    trainer, pair = tmp_path / "trainer" / "commander", tmp_path / "pair" / "commander"
    for log_dir, step in ((trainer, 7), (pair.parent, 9)):
        log_dir.mkdir(parents=True, exist_ok=True)
        (log_dir / "metrics.jsonl").write_text(
            json.dumps({"step": 1}) + "\n" + json.dumps({"step": step, "other": 0}) + "\n")
    pair.mkdir()
    assert commander_ablation.training_record(trainer) == {"step": 7}
    assert commander_ablation.training_record(pair) == {"step": 9}
    assert commander_ablation.training_record(tmp_path / "export" / "commander") == {}
