"""The commands never lose a good output, never write where they were not asked to, check their
options before any work, and end on Ctrl-C, SIGTERM or a full disk with one line: outputs are
staged and published whole (``ddhrl.core.outputs``), trainers refuse before writing and lock their
run, eval and export validate every option up front."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import numpy as np
import pytest

from ddhrl.cli import common, export
from ddhrl.cli import eval as evaluation
from ddhrl.core import outputs, viz
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.data import load
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.sac import driver

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def result():
    deployer = deploy.Deployer(policy.load_pair("pretrained"),
                               rollout.RolloutConfig(sim="kinematic", strokes=4))
    return deployer.evaluate(load("builtin:test", limit=2), condition="sim")


def staging_left(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(outputs.STAGING_SUFFIX))


def earlier_eval(out: Path) -> bytes:
    out.mkdir(parents=True)
    (out / "metrics.json").write_text('{"earlier": true}')
    (out / "video.gif").write_bytes(b"GIF89a earlier")
    return (out / "metrics.json").read_bytes()


def test_a_failed_render_leaves_the_earlier_evaluation_and_no_staging(result, tmp_path):
    out = tmp_path / "eval"
    before = earlier_eval(out)

    def broken(folder: Path):
        (folder / "video.gif").write_bytes(b"half a video")
        raise RuntimeError("the renderer died")

    with pytest.raises(RuntimeError):
        deploy.save(result, out, render=broken)
    assert (out / "metrics.json").read_bytes() == before
    assert (out / "video.gif").read_bytes() == b"GIF89a earlier"
    assert staging_left(tmp_path) == []
    deploy.save(result, out, render=lambda folder: (folder / "video.gif").write_bytes(b"new"))
    assert (out / "video.gif").read_bytes() == b"new"
    assert json.loads((out / "metrics.json").read_text())["n_targets"] == 2


def test_sigterm_while_saving_leaves_no_staging(result, tmp_path):
    out = tmp_path / "eval"
    before = earlier_eval(out)
    previous = signal.signal(signal.SIGTERM, common._raise_terminated)
    try:
        with pytest.raises(driver.Terminated):
            deploy.save(result, out, render=lambda folder: os.kill(os.getpid(), signal.SIGTERM))
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert (out / "metrics.json").read_bytes() == before
    assert staging_left(tmp_path) == []


def test_an_out_that_is_a_symlink_is_followed_not_replaced(result, tmp_path):
    target, link = tmp_path / "real", tmp_path / "link"
    earlier_eval(target)
    link.symlink_to(target)
    deploy.save(result, link)
    assert link.is_symlink() and link.resolve() == target
    assert json.loads((target / "metrics.json").read_text())["n_targets"] == 2
    assert not (target / "video.gif").exists()  # replaced whole, through the link


def test_outputs_get_the_umasks_permissions_and_non_finite_measures_are_null(result, tmp_path):
    bad = deploy.Result(result.targets, np.array(["two\nlines", "tab\there"]), result.sketches,
                        result.per_target, {**result.metrics, "sketches_per_s": float("inf"),
                                            "rel_l2_gap": float("nan")})
    out = deploy.save(bad, tmp_path / "eval")
    umask = os.umask(0)
    os.umask(umask)
    assert (out.stat().st_mode & 0o777) == 0o777 & ~umask
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["sketches_per_s"] is None and metrics["rel_l2_gap"] is None


def test_a_caption_with_newlines_is_drawn_on_one_line():
    image = viz.grid_image(np.zeros((2, 8, 8)), labels=["a\nb", "c\r\nd"])
    assert image.size[0] > 0


def test_a_killed_commands_staging_is_removed_and_a_moved_aside_output_put_back(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    out = tmp_path / "eval"
    (tmp_path / f".eval.{dead}.tmp").mkdir()
    (tmp_path / f".eval.{dead}.old.tmp").mkdir()
    (tmp_path / f".eval.{dead}.old.tmp" / "metrics.json").write_text("{}")
    (tmp_path / f".sketch.svg.{dead}.tmp").write_text("")
    assert outputs.destination(out) == out
    assert (out / "metrics.json").is_file()
    assert outputs.destination(tmp_path / "sketch.svg") == tmp_path / "sketch.svg"
    assert staging_left(tmp_path) == []


def test_eval_options_are_checked_before_any_work(tmp_path):
    for bad in (["--timestep", "inf"], ["--timestep", "nan"], ["--timestep", "0"],
                ["--strokes", "1000000000"], ["--refine", "1000000000"], ["--refine", "-1"],
                ["--batch", "0"], ["--limit", "0"], ["--substeps", "0"]):
        args = evaluation.parse_args(["--ckpt", "pretrained", "--targets", "builtin", *bad])
        with pytest.raises(ValueError, match=bad[0]):
            evaluation.check_args(args)


def test_an_out_that_is_the_current_folder_is_named_in_the_refusal(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds files that are not an evaluation's"):
        deploy.check_out(Path("."))
    with pytest.raises(ValueError, match="root"):
        outputs.destination(Path("/"))
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_export_reads_a_negative_canvas_origin_as_a_value():
    args = export.parse_args(["--ckpt", "pretrained", "--targets", "builtin", "--format", "svg",
                              "--out", "x.svg", "--canvas-origin", "-0.1,0.5,0"])
    assert args.canvas_origin == "-0.1,0.5,0"


def test_running_out_of_device_memory_is_one_line_and_other_runtime_errors_are_not_hidden(capsys):
    def exhausted():
        raise jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 3.96GiB\n"
                                         "the allocator's report")

    assert common.cli("train_commander", exhausted) == 2
    err = capsys.readouterr().err.strip()
    assert "ran out of memory" in err and "\n" not in err

    def broken():
        raise jax.errors.JaxRuntimeError("INTERNAL: a bug")

    with pytest.raises(jax.errors.JaxRuntimeError):
        common.cli("train_commander", broken)


@pytest.mark.parametrize("command", [["ddhrl.eval", "--ckpt", "pretrained", "--targets", "x"],
                                     ["ddhrl.cli.train_stroker"],
                                     ["ddhrl.cli.policy", "export", "a", "b"]])
def test_an_interrupt_while_a_command_starts_is_one_line(command):
    proc = subprocess.Popen([sys.executable, "-m", *command], env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(0.5)  # inside its imports, which take seconds
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    name = command[0].rpartition(".")[2]
    assert proc.returncode == 130, err
    assert err == f"{name}: interrupted while starting; nothing was written\n" and out == ""


def test_an_interrupt_swallowed_by_a_callback_is_delivered_again():
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    common._redeliver_swallowed_interrupts()

    class Finalised:
        def __del__(self):
            raise KeyboardInterrupt  # what Python reports and drops, as in a gc callback

    try:
        with pytest.raises(KeyboardInterrupt):
            Finalised()  # dropped at once: its __del__ runs, its interrupt is sent again
            time.sleep(5)
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_second_trainer_on_one_run_is_refused_at_once(tmp_path):
    with driver.run_lock(tmp_path / "run"):
        with pytest.raises(CheckpointError, match="is being trained by another process"):
            with driver.run_lock(tmp_path / "run"):
                pass
    with driver.run_lock(tmp_path / "run"):  # released with its holder
        pass


def train_commander(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ddhrl.cli.train_commander", "--preset", "tiny", "--no-progress",
         *args], env=ENV, capture_output=True, text=True, timeout=300)


def tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


@pytest.mark.slow  # two trainer processes: the fast suite's largest
def test_training_into_an_export_or_another_runs_folder_writes_nothing(tmp_path):
    exported = tmp_path / "exported"
    policy.export_pair("pretrained", exported)
    (exported / "commander" / "metrics.jsonl").write_text('{"step": 1}\n' * 116)
    before = tree(exported)
    done = train_commander("--out", str(exported))
    assert done.returncode == 2 and "exported policy" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert tree(exported) == before
    # A run folder of another config that has no checkpoint yet (it crashed early).
    other = tmp_path / "other" / "commander"
    other.mkdir(parents=True)
    config = json.loads((exported / "commander" / "config.json").read_text())
    (other / "config.json").write_text(json.dumps(config))
    (other / "metrics.jsonl").write_text('{"step": 1}\n' * 116)
    before = tree(other)
    done = train_commander("--out", str(other.parent))
    assert done.returncode == 2 and "differs from this run" in done.stderr, done.stderr
    assert tree(other) == before
    done = train_commander("--out", str(tmp_path / "new"), "--resume")
    assert done.returncode == 2 and "no checkpoint to resume" in done.stderr
    assert not (tmp_path / "new").exists()


def with_file_size_limit(kib: int, *command: str) -> subprocess.CompletedProcess:
    """``command`` under ``ulimit -f``: a write past ``kib`` KiB fails, as on a full disk. JAX's
    compile cache is off there: entries it wrote under the limit would be truncated, and every
    later process reading the shared cache would warn about them."""
    return subprocess.run(["bash", "-c", f'ulimit -f {kib}; exec "$@"', "bash", *command],
                          env={**ENV, "JAX_ENABLE_COMPILATION_CACHE": "false"},
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow  # two eval processes: the fast suite's largest
def test_a_full_disk_is_one_line_and_leaves_the_earlier_output(tmp_path):
    out = tmp_path / "eval"
    before = earlier_eval(out)
    done = with_file_size_limit(
        1, sys.executable, "-m", "ddhrl.eval", "--ckpt", "pretrained", "--targets",
        "builtin:test", "--limit", "2", "--strokes", "4", "--sim", "kinematic", "--out", str(out))
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().startswith("eval: cannot write") and "File too large" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert (out / "metrics.json").read_bytes() == before and staging_left(tmp_path) == []
    svg = tmp_path / "sketch.svg"
    svg.write_text("earlier")
    done = with_file_size_limit(
        1, sys.executable, "-m", "ddhrl.cli.export", "--ckpt", "pretrained", "--targets",
        "builtin:test", "--format", "svg", "--out", str(svg))
    assert done.returncode == 2 and "File too large" in done.stderr, done.stderr
    assert svg.read_text() == "earlier" and staging_left(tmp_path) == []


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.slow
def test_ctrl_c_during_an_evaluation_exits_130_with_a_true_message(tmp_path):
    out = tmp_path / "eval"
    before = earlier_eval(out)
    # Interrupts landing while the native physics and XLA's threads (and its garbage-collector
    # hook, where Python would only report one) run, at spread moments. The earliest may land
    # while the imports still run (their CPU time depends on which optional packages other
    # libraries find installed), which says so; most must land after.
    started = 0
    for cpu in (4.0, 6.0, 7.5, 9.0, 12.0):
        proc = subprocess.Popen(
            [sys.executable, "-m", "ddhrl.eval", "--ckpt", "pretrained", "--targets",
             "builtin:test", "--sim", "mujoco", "--out", str(out)],
            env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None and cpu_seconds(proc.pid) < cpu:
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        stderr = proc.communicate(timeout=120)[1]
        assert proc.returncode == 130, (cpu, proc.returncode, stderr[-2000:])
        last = stderr.strip().splitlines()[-1]
        assert last in ("eval: interrupted; the output folder is as it was",
                        "eval: interrupted while starting; nothing was written"), last
        started += last.endswith("as it was")
        assert (out / "metrics.json").read_bytes() == before and staging_left(tmp_path) == []
    assert started >= 3, started


def complete_eval(out: Path) -> bool:
    metrics = json.loads((out / "metrics.json").read_text())
    rows = (out / "per_target.csv").read_text().strip().splitlines()
    return len(rows) == 1 + metrics["n_targets"] and (out / "sketches.png").stat().st_size > 0


def complete_svg(path: Path) -> bool:
    try:
        return ET.fromstring(path.read_bytes()).tag == "{http://www.w3.org/2000/svg}svg"
    except ET.ParseError:
        return False


def kill_at_random_moments(command, out: Path, complete, staging_glob: str, rng, env,
                           mid_save_seen: bool = True) -> None:
    """``command`` killed by SIGKILL at random moments, every other time the moment its
    staging appears (``mid_save_seen``: at least one of those kills must land while it is
    there); after each kill ``out`` is a complete output, after a run that ends no staging is
    left."""
    mid_save = False
    for attempt in range(6):
        proc = subprocess.Popen(command(attempt), env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        end = time.monotonic() + 240
        if attempt % 2:
            while (proc.poll() is None and time.monotonic() < end
                   and not list(out.parent.glob(staging_glob))):
                time.sleep(0.002)
            mid_save |= bool(list(out.parent.glob(staging_glob)))
        else:
            time.sleep(rng.uniform(1.0, 8.0))
        proc.kill()
        proc.wait()
        assert complete(out), attempt
    assert mid_save or not mid_save_seen, "no kill landed while the output was staged"
    done = subprocess.run(command(99), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert complete(out) and staging_left(out.parent) == []


@pytest.mark.slow
def test_eval_and_export_killed_at_random_moments_keep_a_complete_output(tmp_path):
    rng = np.random.default_rng(0)
    out, svg = tmp_path / "eval", tmp_path / "sketch.svg"
    # A kill may cut a compilation-cache entry short: these runs keep their own cache.
    env = {**ENV, "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "jax-cache")}

    def evaluation_run(seed):
        return [sys.executable, "-m", "ddhrl.eval", "--ckpt", "pretrained", "--targets",
                "builtin:test", "--limit", "3", "--strokes", "8", "--sim", "kinematic",
                "--seed", str(seed), "--out", str(out)]

    def export_run(index):
        return [sys.executable, "-m", "ddhrl.cli.export", "--ckpt", "pretrained", "--targets",
                "builtin:test", "--index", str(index % 4), "--format", "svg", "--out", str(svg)]

    assert subprocess.run(evaluation_run(0), env=env, timeout=300).returncode == 0
    kill_at_random_moments(evaluation_run, out, complete_eval, ".eval.*.tmp", rng, env)
    assert subprocess.run(export_run(0), env=env, timeout=300).returncode == 0
    # A file is staged for microseconds: kills rarely land then, and os.replace is atomic.
    kill_at_random_moments(export_run, svg, complete_svg, ".sketch.svg.*.tmp", rng, env,
                           mid_save_seen=False)
