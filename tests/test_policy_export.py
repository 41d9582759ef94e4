"""``python -m ddhrl.cli.policy export RUN DEST``: an export replaces DEST whole, so it writes only
where nothing but an earlier export is lost.

Every test exports copies of the shipped pair (exported actors: loading them is cheap), set
up as a trainer's run where the test needs one; the refusals are one line on stderr, exit 2,
with DEST and RUN as they were.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ddhrl.cli import policy as policy_cli
from ddhrl.core import checkpoint
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.deploy import policy

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = ("metrics.jsonl", "events.out.tfevents.1.host")
"""What a trainer's run holds beside its actor: they must outlive any export."""


def _tree(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (relative name -> bytes): what a refusal must leave alone."""
    return {str(f.relative_to(path)): f.read_bytes() for f in sorted(path.rglob("*"))
            if f.is_file()}


@pytest.fixture
def run(tmp_path) -> Path:
    """A pair run: the shipped actors, with a trainer's metrics and TensorBoard log each."""
    out = tmp_path / "run"
    for kind in (policy.COMMANDER, policy.STROKER):
        shutil.copytree(policy.PRETRAINED / kind, out / kind)
        for name in RUN_FILES:
            (out / kind / name).write_text(f"{kind} {name}\n")
    return out


def _export(capsys, *args) -> tuple[int, str]:
    code = policy_cli.main(["export", *map(str, args)])
    return code, capsys.readouterr().err


def _refused(capsys, *args) -> str:
    code, err = _export(capsys, *args)
    assert code == 2 and err.count("\n") == 1 and err.startswith("policy: "), (code, err)
    return err


def test_a_file_dest_is_refused_even_forced(run, tmp_path, capsys):
    dest = tmp_path / "notes.txt"
    dest.write_text("mine")
    before = _tree(run)
    for extra in ((), ("--force",)):
        assert "not a folder" in _refused(capsys, run, dest, *extra)
        assert "not a folder" in _refused(capsys, run / "commander", dest, *extra)
    assert dest.read_text() == "mine" and _tree(run) == before


def test_a_users_folder_is_refused_unless_forced(run, tmp_path, capsys):
    dest = tmp_path / "mine"
    dest.mkdir()
    (dest / "notes.txt").write_text("mine")
    for source in (run, run / "commander"):
        err = _refused(capsys, source, dest)
        assert "not an earlier export" in err and "notes.txt" in err and "--force" in err
        assert _tree(dest) == {"notes.txt": b"mine"}
    assert _export(capsys, run / "commander", dest, "--force")[0] == 0
    assert sorted(_tree(dest)) == ["actor.msgpack", "config.json"]
    policy.load_commander(dest)


def test_an_earlier_export_or_an_empty_folder_is_replaced(run, tmp_path, capsys):
    pair, single = tmp_path / "pair", tmp_path / "single"
    pair.mkdir()
    for _ in range(2):  # the second time replaces the first export
        assert _export(capsys, run, pair)[0] == 0
        assert _export(capsys, run / "stroker", single)[0] == 0
    assert sorted(_tree(pair)) == [f"{kind}/{name}" for kind in ("commander", "stroker")
                                   for name in ("actor.msgpack", "config.json")]
    # An export written with about.json is an earlier export too, as is a pair's subset.
    shutil.copytree(policy.PRETRAINED / "commander", tmp_path / "with_about")
    assert (tmp_path / "with_about" / "about.json").is_file()
    assert _export(capsys, run / "commander", tmp_path / "with_about")[0] == 0
    shutil.rmtree(pair / "stroker")
    assert _export(capsys, run, pair)[0] == 0
    policy.load_pair(pair)
    # A pair export is not one policy's export, nor the other way round.
    assert "not an earlier export" in _refused(capsys, run / "commander", pair)
    assert "not an earlier export" in _refused(capsys, run, single)


@pytest.mark.parametrize("force", [(), ("--force",)])
def test_a_dest_in_or_around_the_run_is_refused(run, tmp_path, capsys, force):
    before = _tree(run)
    link = tmp_path / "link"
    link.symlink_to(run / "commander")
    cases = [
        (run / "commander", run / "commander"),  # the run itself
        (run / "commander", link),  # the same, through a link
        (run / "commander", run / "commander" / "export"),  # inside it
        (run, run),
        (run, run / "exports"),
        (run / "commander", run),  # replacing DEST would delete the run
        (run, run.parent / "." / "run" / "commander" / ".."),
    ]
    for source, dest in cases:
        err = _refused(capsys, source, dest, *force)
        assert "the run" in err, err
        assert _tree(run) == before, (source, dest)
    assert link.is_symlink()


def test_a_pair_run_inside_dest_is_kept(run, tmp_path, capsys):
    # DEST/commander and DEST/stroker are replaced: a run beside them in DEST is not.
    holder = tmp_path / "holder"
    shutil.move(run, holder / "run")
    before = _tree(holder / "run")
    assert _export(capsys, holder / "run", holder, "--force")[0] == 0
    assert _tree(holder / "run") == before
    policy.load_pair(holder)


def test_a_failed_write_is_one_line_and_leaves_nothing_behind(run, tmp_path, capsys,
                                                              monkeypatch):
    dest = tmp_path / "export"
    assert _export(capsys, run / "commander", dest)[0] == 0
    earlier = _tree(dest)

    def refuse(self, data):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(Path, "write_bytes", refuse)
    for source, target in ((run / "commander", dest), (run, tmp_path / "pair")):
        err = _refused(capsys, source, target)
        assert "Permission denied" in err
    monkeypatch.undo()
    assert _tree(dest) == earlier  # the earlier export is still whole
    left = [p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.name.startswith(".")]
    assert not left  # no staging folder
    assert not list((tmp_path / "pair").iterdir())


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_dest_is_one_line(run, tmp_path, capsys):
    dest = tmp_path / "locked"
    dest.mkdir()
    dest.chmod(0o555)
    try:
        assert "Permission denied" in _refused(capsys, run, dest)
        assert not list(dest.iterdir())
    finally:
        dest.chmod(0o755)


def test_write_actor_replaces_only_an_earlier_actor(tmp_path):
    # ``BestActor`` rewrites <run>/best/ at every improvement.
    params = {"params": {"w": np.zeros(2, np.float32)}}
    best = tmp_path / "best"
    for step in range(3):
        checkpoint.write_actor(best, {"seed": 0}, params, {"step": step})
    assert sorted(p.name for p in best.iterdir()) == ["about.json", "actor.msgpack",
                                                      "config.json"]
    (best / "notes.txt").write_text("mine")
    with pytest.raises(CheckpointError, match="not an earlier export .*notes.txt"):
        checkpoint.write_actor(best, {"seed": 0}, params)
    checkpoint.write_actor(best, {"seed": 0}, params, force=True)
    assert not (best / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best"]  # no staging left


def test_the_command_line_refuses_in_one_line(run):
    before = _tree(run)
    result = subprocess.run(
        [sys.executable, "-m", "ddhrl.cli.policy", "export", str(run / "commander"),
         str(run / "commander")], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2 and result.stderr.count("\n") == 1, result.stderr
    assert _tree(run) == before
