"""Where training time goes: the phase timers and the trace summary."""

import time

import jax
import jax.numpy as jnp
import pytest

from ddhrl.sac import SACConfig, make_train, timing
from ddhrl.sac.pointmass import PointMass
from experiments.bench import profile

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
