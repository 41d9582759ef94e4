"""Where training time goes: the phase timers and the trace summary."""

import json
import time

import jax
import jax.numpy as jnp
import pytest

from ddhrl.sac import SACConfig, make_train, timing
from ddhrl.sac.pointmass import PointMass
from experiments.bench import phases, profile

CONFIG = SACConfig(
    num_timesteps=1600, num_envs=8, episode_length=20, replay_size=1600, min_replay_size=200,
    batch_size=32, updates_per_step=2, hidden=(16, 16), log_every=400, eval_every=800,
    num_eval_envs=8,
)


def test_a_phase_books_compilation_apart_from_its_own_work():
    timer = timing.PhaseTimer()
    with timer.phase("train"):
        jax.jit(lambda x: jnp.cos(x) * 3.0 + x.sum())(jnp.arange(17.0)).block_until_ready()
    assert timer.seconds["compile"] > 0
    with timer.phase("eval"):
        time.sleep(0.05)  # no compilation: all of it is the phase's own
    assert timer.seconds["eval"] >= 0.05
    assert timer.seconds["train"] >= 0
    with pytest.raises(ValueError, match="unknown phase"):
        with timer.phase("compile"):
            pass


def test_training_reports_every_phase_and_they_account_for_its_time(tmp_path):
    rows = []
    train = make_train(PointMass(), CONFIG, lambda step, m: rows.append(m))
    start = time.perf_counter()
    result = train(jax.random.PRNGKey(0), trace_dir=str(tmp_path / "trace"))
    wall = time.perf_counter() - start
    times = {k: v for k, v in result.metrics.items() if k.startswith("time/")}
    assert set(times) == {f"time/{p}" for p in timing.PHASES}
    assert all(v >= 0 for v in times.values())
    assert times["time/compile"] > 0 and times["time/train"] > 0 and times["time/eval"] > 0
    assert 0.8 * wall <= sum(times.values()) <= wall
    # Cumulative: a later row never reports less time in a phase than an earlier one.
    for earlier, later in zip(rows, rows[1:], strict=False):
        assert all(later[k] >= earlier[k] for k in times)

    summary = profile.summarise(profile.read_events(
        profile.trace_files(tmp_path / "trace")[0]), top=5)
    assert summary["span_ms"] > 0
    assert summary["threads"] and all(len(t["top"]) <= 5 for t in summary["threads"])
    assert any(t["events"] > 0 for t in summary["threads"])


def test_the_summary_refuses_a_folder_without_a_trace(tmp_path):
    with pytest.raises(FileNotFoundError, match="no jax.profiler trace"):
        profile.trace_files(tmp_path)
    assert profile.main([str(tmp_path)]) == 2


def test_the_phase_table_reads_every_process_of_a_log_and_refuses_one_without(tmp_path, capsys):
    log = tmp_path / "run" / "train.log"
    log.parent.mkdir()
    log.write_text("resuming\nr: 10.0 s in training: startup 1.0, compile 4.0, train 5.0\n"
                   "noise\nr: 6.0 s in training: startup 0.5, compile 0.5, train 3.0, eval 2.0\n")
    out = tmp_path / "phases.json"
    assert phases.main(["--log", f"r={log}", "--device", "cpu", "--commit", "abc",
                        "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["chunk"], r["total"], r["train"], r.get("eval")) for r in rows] == [
        (1, 10.0, 5.0, None), (2, 6.0, 3.0, 2.0)]
    assert "| r | 2 | - | 6 | 0.5 (8%)" in out.with_suffix(".md").read_text()
    # One process with its process.json: the whole process's seconds join the row.
    log.write_text("r: 10.0 s in training: startup 1.0, compile 4.0, train 5.0\n")
    (log.parent / "process.json").write_text(json.dumps({"process_s": 12.5}))
    assert phases.main(["--log", f"r={log}", "--device", "cpu", "--commit", "abc",
                        "--out", str(out)]) == 0
    assert json.loads(out.read_text())["rows"][0]["process_s"] == 12.5
    log.write_text("a log of a run that crashed\n")
    assert phases.main(["--log", f"r={log}", "--device", "cpu", "--commit", "abc",
                        "--out", str(tmp_path / "other.json")]) == 2
    assert "no 'NAME: T s in training" in capsys.readouterr().err
    assert not (tmp_path / "other.json").exists()
