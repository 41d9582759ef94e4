"""Commander baselines: greedy search beats random; metrics as the env's; the CLI's table."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.commander.env import CommanderEnv
from ddhrl.core import canvas
from ddhrl.core.quality import relative_l2
from experiments.baselines import run, sketch_targets
from experiments.baselines.greedy import greedy_sketch
from experiments.baselines.random_policy import random_sketch

SIZE = 42


def simple_targets() -> np.ndarray:
    """A square, a cross, a diagonal and a short horizontal line."""
    segments = [
        [(12, 12, 30, 12), (30, 12, 30, 30), (30, 30, 12, 30), (12, 30, 12, 12)],
        [(10, 21, 32, 21), (21, 10, 21, 32)],
        [(8, 8, 34, 34)],
        [(14, 25, 28, 25)],
    ]
    out = []
    for segs in segments:
        s = np.array(segs, np.float32)
        out.append(canvas.render_segments(s[:, :2], s[:, 2:], jnp.ones(len(s)), (SIZE, SIZE)))
    return np.asarray(jnp.stack(out))


@pytest.fixture(scope="module")
def env():
    return CommanderEnv(simple_targets())


def run_all(sketch, env, seed=0, batch_size=None):
    fn = jax.jit(functools.partial(sketch_targets, sketch, batch_size=batch_size))
    return fn(env.targets, jax.random.key(seed))


def test_greedy_beats_random(env):
    greedy = run_all(functools.partial(greedy_sketch, env, num_candidates=16), env)
    random = run_all(functools.partial(random_sketch, env), env)
    g, r = np.asarray(greedy.metrics["rel_l2"]), np.asarray(random.metrics["rel_l2"])
    assert g.shape == r.shape == (4,)
    assert g.mean() < 0.8 < 1.0 < r.mean()  # greedy draws the target; random ink is off it
    assert np.all(g < r)


def test_metrics_are_the_envs_and_episodes_are_full(env):
    final = run_all(functools.partial(greedy_sketch, env, num_candidates=4), env)
    expected = relative_l2(final.pipeline_state.canvas, env.targets)
    np.testing.assert_allclose(final.metrics["rel_l2"], expected, rtol=1e-6)
    np.testing.assert_array_equal(final.pipeline_state.step, env.config.episode_length)
    np.testing.assert_array_equal(final.info["truncation"], 1.0)


def test_chunked_map_matches_one_batch(env):
    sketch = functools.partial(random_sketch, env)
    whole, chunked = run_all(sketch, env), run_all(sketch, env, batch_size=3)
    np.testing.assert_allclose(whole.pipeline_state.canvas, chunked.pipeline_state.canvas,
                               atol=1e-6)


def test_greedy_rejects_zero_candidates(env):
    with pytest.raises(ValueError, match="num_candidates"):
        greedy_sketch(env, env.targets[0], jax.random.key(0), num_candidates=0)


def test_cli_prints_table_and_writes_json(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(run, "load_targets", lambda spec, limit, size: simple_targets()[:limit])
    out = tmp_path / "results.json"
    code = run.main(["--targets", "fake", "--limit", "2", "--candidates", "4", "--out", str(out)])
    assert code == 0
    printed = capsys.readouterr().out
    assert "greedy-4" in printed and "random" in printed and "ms_per_sketch" in printed
    rows = json.loads(out.read_text())["rows"]
    assert [r["method"] for r in rows] == ["random", "greedy-4"]
    assert all(r["targets"] == 2 and r["ms_per_sketch"] > 0 for r in rows)


def test_cli_bad_targets_exit_2(monkeypatch, capsys):
    def bad(spec, limit, size):
        raise FileNotFoundError(f"no such data set {spec!r}")

    monkeypatch.setattr(run, "load_targets", bad)
    assert run.main(["--targets", "nowhere"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nowhere" in err
    assert run.main(["--targets", "x", "--limit", "0"]) == 2
