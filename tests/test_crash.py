"""kill -9 a tiny Stroker run at random moments, one of them mid-checkpoint: every resume
continues from the newest complete checkpoint and the run ends as an uninterrupted one does
(exact resume: the replay buffer and the RNG are checkpointed)."""

from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from ddhrl.deploy import policy

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("train")]

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--preset", "tiny", "--steps", "16384", "--no-progress",
        *(f"--set={k}={v}" for k, v in {
            "sac.num_envs": 16, "sac.log_every": 256, "save_every": 256, "keep": 2,
            "sac.eval_every": 1_000_000, "eval_envs": 2, "eval_strokes": 1,
            "sac.min_replay_size": 64, "sac.replay_size": 4096, "sac.hidden": "[32,32]",
            "sac.num_eval_envs": 4, "sac.updates_per_step": 1, "sac.batch_size": 32,
        }.items())]


def trainer(out: Path, resume: bool) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-m", "ddhrl.cli.train_stroker", "--out", str(out), *TINY,
         *(["--resume"] if resume else [])],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )


def saved_steps(run: Path) -> list[int]:
    return sorted(int(p.name) for p in run.glob("*") if p.name.isdigit()) if run.is_dir() else []


def wait_for(condition, proc: subprocess.Popen, timeout: float = 240.0) -> bool:
    """Poll ``condition()`` until it holds (True) or the process ends (False)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.005)
    raise TimeoutError("the trainer neither progressed nor ended")


def test_kill_9_at_random_moments_then_resume_ends_as_an_uninterrupted_run(tmp_path):
    reference = trainer(tmp_path / "reference", resume=False)
    assert reference.wait(timeout=600) == 0, reference.stderr.read()
    out, run = tmp_path / "crashed", tmp_path / "crashed" / "stroker"
    rng, kills, mid_save = random.Random(0), 0, False
    for _ in range(12):
        proc = trainer(out, resume=bool(saved_steps(run)))
        if kills == 4:
            assert proc.wait(timeout=600) == 0, proc.stderr.read()
            break
        before = saved_steps(run)
        if kills == 1:  # the moment orbax starts writing a step
            hit = wait_for(lambda: any(".orbax-checkpoint-tmp" in p.name for p in run.glob("*")),
                           proc)
            mid_save = mid_save or hit
        else:  # a random moment after the run saved a new step
            wait_for(lambda b=before: saved_steps(run) != b, proc)
            time.sleep(rng.uniform(0.0, 1.0))
        if proc.poll() is None:
            proc.kill()
            kills += 1
        proc.wait()
        assert saved_steps(run), "every kill came after a checkpoint"
    else:
        pytest.fail(f"the run ended before its 4 kills ({kills} landed)")
    assert mid_save, "no kill landed during a checkpoint write"
    done, alone = (policy.load_stroker(d / "stroker") for d in (out, tmp_path / "reference"))
    jax.tree.map(np.testing.assert_array_equal, done.actor_params, alone.actor_params)
    assert saved_steps(run) == saved_steps(tmp_path / "reference" / "stroker")
