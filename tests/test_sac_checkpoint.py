"""Checkpoints: exact resume, refusal of mismatched/corrupt ones, and the NaN guard."""

import dataclasses
import logging
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddhrl.core.checkpoint import Checkpointer, CheckpointError
from ddhrl.sac import NonFiniteError, SACConfig, make_train
from ddhrl.sac.pointmass import PointMass

FULL = SACConfig(
    num_timesteps=2000, num_envs=8, episode_length=20, replay_size=2000, min_replay_size=200,
    batch_size=32, updates_per_step=2, hidden=(16, 16), log_every=400, eval_every=800,
    num_eval_envs=8,
)
HALF = dataclasses.replace(FULL, num_timesteps=1000)


def checkpointer(path, config=FULL, **kwargs):
    return Checkpointer(path, config, save_every=400, **kwargs)


def run(config, path=None, resume=False, env=None, save_replay=True, time_limit=None):
    history = []
    train = make_train(
        env or PointMass(), config, lambda step, m: history.append((step, m)),
        checkpointer=None if path is None else checkpointer(path, config),
        save_replay=save_replay,
    )
    return train(jax.random.PRNGKey(0), resume=resume, time_limit=time_limit), history


def assert_same_learner(a, b):
    for x, y in zip(jax.tree.leaves(a.learner), jax.tree.leaves(b.learner), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-7)


@pytest.fixture(scope="module")
def straight():
    return run(FULL)


@pytest.fixture(scope="module")
def half_run_dir(tmp_path_factory):
    """Checkpoints of a HALF run (steps 600 and 1000), trained once for the module."""
    path = tmp_path_factory.mktemp("half")
    run(HALF, path)
    return path


@pytest.fixture
def half_run(half_run_dir, tmp_path):
    """A private copy of ``half_run_dir`` (tests may add or break checkpoints)."""
    shutil.copytree(half_run_dir, tmp_path, dirs_exist_ok=True)
    return tmp_path


def test_resume_is_exact(half_run, straight):
    (one_go, one_go_history) = straight
    tmp_path = half_run
    resumed, history = run(FULL, tmp_path, resume=True)
    assert [s for s, _ in history] == [s for s, _ in one_go_history if s > 1000]
    one_go_metrics = dict(one_go_history)
    for step, metrics in history:
        for key in ("training/critic_loss", "training/actor_loss", "training/alpha"):
            assert metrics[key] == pytest.approx(one_go_metrics[step][key], rel=1e-5)
    assert resumed.metrics["eval/episode_reward"] == pytest.approx(
        one_go.metrics["eval/episode_reward"], rel=1e-5
    )
    assert_same_learner(resumed.state, one_go.state)


@pytest.mark.slow
def test_time_limit_stops_at_a_checkpoint_that_resumes_exactly(tmp_path, straight):
    """A zero time limit ends the run after its first chunk (200 warm-up + 400 steps), saved
    and evaluated off the 800-step eval cadence; resuming from there finishes the same run as
    training in one go."""
    _, history = run(FULL, tmp_path, time_limit=0.0)
    assert [s for s, _ in history] == [600]
    assert "eval/episode_reward" in history[0][1]
    assert checkpointer(tmp_path).latest_step() == 600
    resumed, _ = run(FULL, tmp_path, resume=True)
    assert_same_learner(resumed.state, straight[0].state)


@pytest.mark.slow
def test_resume_without_replay_refills_it(tmp_path):
    run(HALF, tmp_path, save_replay=False)
    assert not (tmp_path / "1000" / "replay").exists()
    resumed, history = run(FULL, tmp_path, resume=True, save_replay=False)
    # 200 refill steps come first, so chunk ends move by 200
    assert [s for s, _ in history] == [1600, 2000]
    assert np.isfinite(resumed.metrics["training/critic_loss"])


def test_fresh_run_refuses_a_directory_with_checkpoints(half_run):
    with pytest.raises(CheckpointError, match="already holds checkpoints up to step 1000"):
        run(HALF, half_run)


def test_resume_refuses_other_hyperparameters(half_run):
    with pytest.raises(CheckpointError, match=r"differs from this run: batch_size: 32 != 64"):
        run(dataclasses.replace(FULL, batch_size=64), half_run, resume=True)


@dataclasses.dataclass(frozen=True)
class Settings:
    width: int = 4
    added: bool = False


def test_a_field_added_since_a_run_was_saved_takes_its_default(tmp_path):
    (tmp_path / "config.json").write_text('{"width": 4}')  # saved before "added" existed
    tree = {"state": {"w": jnp.zeros(2)}}
    assert Checkpointer(tmp_path, Settings(), items=("state",)).save(1, tree)
    (tmp_path / "config.json").write_text('{"width": 4}')
    with pytest.raises(CheckpointError, match="differs from this run: added: False != True"):
        Checkpointer(tmp_path, Settings(added=True), items=("state",)).save(2, tree)
    (tmp_path / "config.json").write_text('{"width": 4, "gone": 1}')
    with pytest.raises(CheckpointError, match=r"does not fit this run: .*unknown field\(s\) gone"):
        Checkpointer(tmp_path, Settings(), items=("state",)).save(3, tree)


def test_resume_without_checkpoint_is_an_error(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint to resume"):
        run(HALF, tmp_path, resume=True)


def test_restore_rejects_other_shapes(tmp_path):
    saver = checkpointer(tmp_path, items=("state",))
    saver.save(400, {"state": {"w": jnp.zeros((3, 2)), "b": jnp.zeros(2)}})
    expected = r"leaf w is float32\[3, 2\], this run expects float32\[4, 2\]"
    with pytest.raises(CheckpointError, match=expected):
        saver.restore({"state": {"w": jnp.zeros((4, 2)), "b": jnp.zeros(2)}})
    with pytest.raises(CheckpointError, match="different structure"):
        saver.restore({"state": {"w": jnp.zeros((3, 2))}})
    restored = saver.restore({"state": {"w": jnp.ones((3, 2)), "b": jnp.ones(2)}})
    np.testing.assert_array_equal(restored["state"]["w"], np.zeros((3, 2)))


def test_restore_rejects_corrupt_files(tmp_path):
    saver = checkpointer(tmp_path, items=("state",))
    saver.save(400, {"state": {"w": jnp.arange(6.0)}})
    for path in (tmp_path / "400" / "state").rglob("*"):
        if path.is_file():
            path.write_bytes(b"garbage")
    with pytest.raises(CheckpointError, match="cannot read checkpoint step 400"):
        saver.restore({"state": {"w": jnp.zeros(6)}})
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(CheckpointError, match="cannot read .*config.json"):
        saver.restore({"state": {"w": jnp.zeros(6)}})


FALLBACK = textwrap.dedent("""
    import sys
    import jax.numpy as jnp
    from ddhrl.core.checkpoint import Checkpointer
    saver = Checkpointer(sys.argv[1], {"run": 1}, items=("state",), keep=3)
    tree = {f"w{i}": jnp.full(64, i) for i in range(48)}  # many reads in flight at once
    saver.save(1, {"state": tree})
    saver.save(2, {"state": tree})
    for path in (saver.directory / "2" / "state").rglob("*"):  # the arrays, not the metadata
        if path.is_file() and (path.name == "manifest.ocdbt" or path.parent.name == "d"):
            path.write_bytes(b"garbage")
    step, items = saver.restore_newest({"state": tree})
    print(step, float(items["state"]["w47"][0]))
""")


def test_falling_back_past_a_corrupt_checkpoint_prints_one_warning_line(tmp_path):
    # Orbax abandons a failed read's other TensorStore operations; run alone, so that what
    # they print lands on this process's stderr and nothing else's.
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    done = subprocess.run([sys.executable, "-c", FALLBACK, str(tmp_path / "run")], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["1", "47.0"]
    lines = [line for line in done.stderr.splitlines() if not line.startswith("WARNING:absl")]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("warning: cannot read checkpoint step 2 in ")


def test_keeps_last_k_and_saves_every_n(tmp_path):
    saver = checkpointer(tmp_path, items=("state",), keep=2)
    steps = (200, 400, 600, 800, 1200)
    saved = [saver.save(step, {"state": {"w": jnp.full(2, step)}}) for step in steps]
    assert saved == [False, True, False, True, True]
    assert saver.all_steps() == [800, 1200]
    assert not list(tmp_path.glob("*tmp*"))


class NaNRewardPointMass(PointMass):
    def step(self, state, action):
        return super().step(state, action).replace(reward=jnp.float32(jnp.nan))


def test_nan_guard_stops_and_keeps_last_good_checkpoint(half_run):
    tmp_path = half_run
    expected = "non-finite critic_loss.*last good checkpoint: step 1000"
    with pytest.raises(NonFiniteError, match=expected):
        run(FULL, tmp_path, resume=True, env=NaNRewardPointMass())
    assert checkpointer(tmp_path).all_steps() == [600, 1000]
    # the kept checkpoint is good: training resumes from it with a sane env
    resumed, _ = run(FULL, tmp_path, resume=True)
    assert np.isfinite(resumed.metrics["training/critic_loss"])


def test_zero_size_leaves_round_trip(tmp_path):
    """MJX's Data holds zero-size arrays (``act`` of a model without activations), which orbax
    cannot store: they are left out of the files and rebuilt on restore."""
    tree = {"q": jnp.arange(3.0), "act": jnp.zeros((4, 0)),
            "nested": {"e": jnp.zeros((0,), jnp.int32)}}
    ckpt = checkpointer(tmp_path)
    assert ckpt.save(400, {"state": tree})
    restored = ckpt.restore({"state": jax.tree.map(jnp.zeros_like, tree)})["state"]
    np.testing.assert_array_equal(restored["q"], tree["q"])
    assert restored["act"].shape == (4, 0) and restored["nested"]["e"].dtype == jnp.int32
    with pytest.raises(CheckpointError, match="leaf q"):
        ckpt.restore({"state": {**tree, "q": jnp.zeros(4)}})


def test_only_abandoned_checkpoint_reads_are_kept_out_of_asyncio_logs():
    from ddhrl.core.checkpoint import _keep_unless_abandoned_read

    def record(message, error):
        info = (type(error), error, None) if error else None
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, message, None, info)

    read = ValueError('DATA_LOSS: Error reading "w1/.zarray" [tensorstore_spec=\'{}\']')
    assert not _keep_unless_abandoned_read(record("Task exception was never retrieved\n", read))
    assert _keep_unless_abandoned_read(record("Task exception was never retrieved\n",
                                              ValueError("some other failure")))
    assert _keep_unless_abandoned_read(record("Unclosed client session", read))
    assert _keep_unless_abandoned_read(record("Task exception was never retrieved\n", None))
