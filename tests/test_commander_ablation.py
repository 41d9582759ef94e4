"""The ablation table: a row per recipe with its seeds' mean and spread, and one-line errors."""

import dataclasses
import json
from pathlib import Path

import pytest

from ddhrl import recipes
from ddhrl.commander.config import CommanderTrainConfig
from ddhrl.data import root as data_root
from ddhrl.deploy import policy
from experiments import common
from experiments.paper import commander_ablation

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
    # --add appends a seed to a kept row, which keeps its earlier runs as evaluated
    grown = tmp_path / "grown.json"
    assert commander_ablation.main(["--keep", str(out), "--add", "start=pretrained",
                                    "--limit", "2", "--out", str(grown)]) == 0
    rows = json.loads(grown.read_text())["recipes"]["start"]["rows"]
    assert len(rows) == 3 and rows[0]["evaluation"]["commit"] == rows[2]["evaluation"]["commit"]
    assert rows[2]["qd_test/rel_l2"] == rows[0]["qd_test/rel_l2"]
    assert "| start | 3 |" in grown.with_suffix(".md").read_text()
    # a --row of a kept recipe replaces it in place; a new one comes last
    assert commander_ablation.main(["--keep", str(grown), "--row", "next=pretrained",
                                    "--row", "start=pretrained", "--limit", "2",
                                    "--out", str(out)]) == 0
    recipes = json.loads(out.read_text())["recipes"]
    assert list(recipes) == ["start", "next"] and len(recipes["start"]["rows"]) == 1


def test_a_missing_run_or_a_malformed_row_is_one_line(tmp_path, capsys):
    out = tmp_path / "ablation.json"
    assert commander_ablation.main(["--row", f"x={tmp_path / 'nowhere'}", "--out", str(out)]) == 2
    assert commander_ablation.main(["--row", "pretrained", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("commander_ablation:") for line in err)
    assert not out.exists()


def test_adding_to_a_row_the_kept_table_lacks_is_one_line(tmp_path, capsys):
    earlier, out = tmp_path / "earlier.json", tmp_path / "ablation.json"
    earlier.write_text(json.dumps({"meta": {"commit": "abc", "device": "cpu:cpu", "what": "",
                                            "limit": 256}, "recipes": {"a": {"rows": []}}}))
    assert commander_ablation.main(["--keep", str(earlier), "--add", "b=pretrained",
                                    "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == "commander_ablation: --add b: no such row kept from --keep (a)"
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


def test_the_curve_table_meets_rows_at_the_base_row_s_steps(tmp_path):
    run = tmp_path / "commander"
    run.mkdir()
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in (
        {"step": 10, "eval/rel_l2": 0.9}, {"step": 15, "loss": 1.0},
        {"step": 20, "eval/rel_l2": 0.8}, {"step": 20, "eval/rel_l2": 0.7})) + "\n")
    curve = commander_ablation.training_curve(run)
    assert curve == {10: 0.9, 20: 0.7}  # a resumed run's repeated step keeps the last
    assert commander_ablation.training_curve(tmp_path / "none") == {}
    text = common.curve_table({"base": [curve, {10: 0.5, 20: 0.6, 30: 0.4}],
                                           "short": [{10: 0.95, 30: 0.3}]})
    header, _, base, short = text.strip().splitlines()
    assert header.count("M |") == 2  # 10 and 20: 30 is not logged by every base run
    assert base.startswith("| base | 2 | 0.700 (0.500-0.900) | 0.650 (0.600-0.700) |")
    assert short == "| short | 1 | 0.950 (0.950-0.950) | - |"
    # a resumed run's evaluation a chunk off the base's step fills the cell; one further off not
    near = common.curve_table({"base": [{1000: 0.9, 2000: 0.7}],
                                           "resumed": [{1010: 0.8, 1950: 0.6}]})
    assert near.strip().splitlines()[-1] == "| resumed | 1 | 0.800 (0.800-0.800) | - |"
    assert common.curve_table({"a": [{1: 0.5}, {2: 0.5}]}) == ""
    assert common.curve_table({}) == ""


def test_kept_recipes_are_the_earlier_rows_in_order_with_their_evaluation(tmp_path):
    earlier = tmp_path / "earlier.json"
    meta = {"commit": "abc", "device": "cpu:cpu", "what": "old runs", "limit": 256}
    row = {"run": "runs/a_s0", "qd_test/rel_l2": 0.6, "curve": {10: 0.9, 20: 0.7}}
    moved = {**row, "evaluation": {"commit": "older", "device": "gpu:X", "what": ""}}
    earlier.write_text(json.dumps({"meta": meta, "recipes": {
        "a": {"rows": [row], "summary": {}}, "b": {"rows": [moved]}, "c": {"rows": [row]}}}))
    kept = commander_ablation.kept_recipes(earlier, 256)
    assert list(kept) == ["a", "b", "c"]
    assert kept["a"]["rows"] == [{**row, "evaluation": {"commit": "abc", "device": "cpu:cpu",
                                                        "what": "old runs"}}]
    assert kept["b"]["rows"] == [moved]  # kept twice: still its first evaluation
    # the curves' steps come back as ints, so a kept row's curve joins the new rows' table
    assert common.curve_table({"a": [kept["a"]["rows"][0]["curve"]]}).startswith(
        "| recipe | runs | 0.00M | 0.00M |")
    assert commander_ablation.kept_recipes(None, 256) == {}
    with pytest.raises(ValueError, match="256 targets"):
        commander_ablation.kept_recipes(earlier, 8)


def test_an_unreadable_kept_table_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    out = tmp_path / "ablation.json"
    assert commander_ablation.main(["--row", "x=pretrained", "--keep", str(bad),
                                    "--out", str(out)]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("commander_ablation: --keep") and not out.exists()


def test_the_kept_runs_are_the_recipes_they_are_named_for():
    """Every run kept beside the table (RECIPE_sSEED/commander: its config and training log) was
    trained by that recipe at that seed (stopped early by ``--steps`` where its config says so,
    never past the recipe's steps), so ``ddhrl.cli.recipes train`` makes its row again. The
    held-out split of the training-time evaluation aside: the older runs read test, the
    presets read valid since; it picks ``best/``, not the weights a run learns."""
    results = Path(__file__).parents[1] / "experiments" / "results"
    kept = sorted((results / "commander_ablation" / "runs").glob("*_s*/commander"))
    assert kept, "no runs kept beside the ablation table"
    for run_dir in kept:
        recipe, _, seed = run_dir.parent.name.rpartition("_s")
        config = policy.read_config(run_dir, CommanderTrainConfig, "commander")
        steps = config.sac.num_timesteps
        assert steps <= recipes.get(recipe).config().sac.num_timesteps, run_dir
        expected = recipes.recipe_config(recipe, int(seed), steps)
        assert dataclasses.replace(config, eval_data=expected.eval_data) == expected, run_dir
