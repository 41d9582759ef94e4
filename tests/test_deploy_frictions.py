"""What a newcomer meets deploying: saved scene paths that load on any machine, one definition of
the rollout's physics and simulator, an evaluation folder per set of results, a word when a
choice will be slow, exports under ``runs/``, and the tiny preset's expectations said."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from ddhrl.cli import eval as eval_cli
from ddhrl.cli import train_commander
from ddhrl.core.checkpoint import CheckpointError
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import config as stroker_config
from ddhrl.stroker.config import (
    SCENE,
    XML_DIR,
    XML_PATH,
    PhysicsOptions,
    StrokerConfig,
    default_sim,
    scene_file,
    slow_sim_note,
)

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ("pretrained", "ego", "paper", "scratch")


# ----------------------------------------------------------------------------- scene paths
def test_the_scene_path_is_relative_to_the_xml_folder_and_resolves_in_one_place(tmp_path):
    # None is the arm's own scene, and naming it is the same config.
    assert StrokerConfig().xml_path is None and StrokerConfig().scene_path == XML_PATH
    assert StrokerConfig(xml_path=SCENE) == StrokerConfig() and not Path(SCENE).is_absolute()
    assert scene_file(SCENE) == XML_PATH and XML_PATH.parent == XML_DIR
    # An absolute path that exists is kept; one saved on another machine finds this checkout's
    # file of its name; a scene that is nowhere is refused with its name.
    mine = tmp_path / "mine.xml"
    mine.write_text(XML_PATH.read_text())
    assert scene_file(str(mine)) == mine
    assert scene_file("/home/someone/else/xml/ur5e_pen.xml") == XML_PATH
    for missing in ("/home/someone/else/xml/their_arm.xml", "no_such_scene.xml"):
        with pytest.raises(FileNotFoundError, match=missing):
            scene_file(missing)


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_stroker_configs_name_their_scene_relative_to_the_xml_folder(name):
    saved = json.loads((ROOT / "checkpoints" / name / "stroker" / "config.json").read_text())
    # Saved before arms had names, a config names its scene; since, its arm, whose scene it is.
    if "robot" in saved["env"]:
        assert saved["env"]["xml_path"] is None and saved["env"]["robot"] == "ur5e"
    else:
        assert saved["env"]["xml_path"] == SCENE


def test_an_old_run_with_another_machines_absolute_scene_path_still_loads(tmp_path):
    run = tmp_path / "stroker"
    shutil.copytree(ROOT / "checkpoints" / "pretrained" / "stroker", run)
    saved = json.loads((run / "config.json").read_text())
    saved["env"]["xml_path"] = "/work/elsewhere/ddhrl/xml/ur5e_pen.xml"
    (run / "config.json").write_text(json.dumps(saved))
    stroker = policy.load_stroker(run)
    assert stroker.config.env.xml_path is None  # migrated: an export of it loads anywhere
    saved["env"]["xml_path"] = "/work/elsewhere/ddhrl/xml/their_arm.xml"
    (run / "config.json").write_text(json.dumps(saved))
    with pytest.raises(CheckpointError, match="env.xml_path: Stroker scene .*their_arm.xml"):
        policy.load_stroker(run)


# ----------------------------------------------------------------------------- rollout config
def test_rollout_physics_overrides_the_strokers_options_and_keeps_the_rest():
    trained = StrokerConfig(mode="physics", n_substeps=100,
                            physics=PhysicsOptions(solver_loop="fixed", iterations=3))
    config = rollout.RolloutConfig(sim="mujoco", n_substeps=40,
                                   physics={"timestep": 0.004, "integrator": "implicitfast"})
    deployed = config.stroker_config(trained)
    assert deployed.n_substeps == 40 and deployed.mode == "physics"
    assert deployed.physics == dataclasses.replace(trained.physics, timestep=0.004,
                                                   integrator="implicitfast")
    assert rollout.RolloutConfig(sim="kinematic").stroker_config(trained).mode == "kinematic"
    assert rollout.RolloutConfig().stroker_config(trained).physics == trained.physics
    # One definition of the options: every field is PhysicsOptions', none is the rollout's.
    assert not {"timestep", "integrator", "solver_loop", "substep_unroll"} & {
        f.name for f in dataclasses.fields(rollout.RolloutConfig)}


def test_the_simulator_is_chosen_when_the_rollout_config_is_made(monkeypatch):
    assert rollout.RolloutConfig().sim == default_sim()
    assert rollout.RolloutConfig(sim="kinematic").sim == "kinematic"
    monkeypatch.setattr(stroker_config.jax, "default_backend", lambda: "gpu")
    assert rollout.RolloutConfig().sim == "mjx"
    monkeypatch.setattr(stroker_config.jax, "default_backend", lambda: "cpu")
    assert rollout.RolloutConfig().sim == "mujoco"
    with pytest.raises(ValueError, match="RolloutConfig.sim"):
        rollout.RolloutConfig(sim="bullet")


def test_evals_physics_flags_become_the_rollouts_physics_overrides():
    args = eval_cli.parse_args([
        "--ckpt", "pretrained", "--targets", "builtin:test", "--substeps", "40",
        "--timestep", "0.004", "--integrator", "implicitfast", "--solver-loop", "fixed",
        "--sim", "mujoco"])
    config = eval_cli.rollout_config(args)
    assert config.sim == "mujoco" and config.n_substeps == 40
    assert config.physics == {"timestep": 0.004, "integrator": "implicitfast",
                              "solver_loop": "fixed"}
    plain = eval_cli.rollout_config(eval_cli.parse_args(["--ckpt", "x", "--targets", "y"]))
    assert plain.physics == {} and plain.sim == default_sim()


# ----------------------------------------------------------------------------- eval folders
BASE = ["--ckpt", "pretrained", "--targets", "builtin:test"]
VARIANTS = [[], ["--refine", "5"], ["--sim", "kinematic"], ["--sim", "mjx"], ["--no-sync"],
            ["--condition", "ballpoint_a4"], ["--substeps", "40"], ["--timestep", "0.004"],
            ["--integrator", "implicitfast"], ["--solver-loop", "fixed"], ["--limit", "2"],
            ["--seed", "3"], ["--strokes", "10"], ["--no-stop"],
            ["--targets", "data:quickdraw/x.npz:test"]]


def _default_out(extra: list[str]) -> Path:
    args = eval_cli.parse_args(BASE + extra)
    return eval_cli.default_out(args, Path("checkpoints/pretrained"),
                                eval_cli.rollout_config(args))


def test_evals_default_folder_is_named_by_every_setting_that_changes_the_results():
    folders = [_default_out(extra) for extra in VARIANTS]
    assert len(set(folders)) == len(VARIANTS), folders
    assert all(f.parent == eval_cli.EVAL_ROOT / "pretrained" for f in folders)
    assert _default_out([]).name == f"builtin-test_sim_sync_{default_sim()}"
    assert _default_out(["--sim", "kinematic", "--refine", "5", "--limit", "2"]).name == (
        "builtin-test_sim_sync_kinematic_refine5_limit2")
    # What does not change the results shares the folder.
    assert _default_out(["--batch", "8"]) == _default_out([])


def test_a_long_target_spec_still_names_a_short_distinct_folder():
    long_a, long_b = "/data/" + "a" * 80 + "/one.npz", "/data/" + "a" * 80 + "/two.npz"
    name_a = eval_cli.slug(long_a)
    assert len(name_a) <= 48 and "one.npz" in name_a
    assert name_a != eval_cli.slug(long_b)
    assert eval_cli.slug("my drawings/cat (1).png") == "my-drawings-cat-1-.png"


# ----------------------------------------------------------------------------- slow choices
def test_mjx_on_a_cpu_gets_a_word_and_the_help_says_so(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(stroker_config.jax, "default_backend", lambda: "cpu")
    assert "slower than native MuJoCo" in slow_sim_note("mjx")
    assert slow_sim_note("mujoco") is None and slow_sim_note("kinematic") is None
    monkeypatch.setattr(stroker_config.jax, "default_backend", lambda: "gpu")
    assert slow_sim_note("mjx") is None
    monkeypatch.setattr(stroker_config.jax, "default_backend", lambda: "cpu")
    # The eval says it on stderr before any work (here a missing checkpoint ends the run).
    monkeypatch.chdir(tmp_path)
    code = eval_cli.main(["--ckpt", str(tmp_path / "none"), "--targets", "builtin:test",
                          "--sim", "mjx"])
    err = capsys.readouterr().err
    assert code == 2 and "eval: MJX on a CPU runs many times slower" in err
    with pytest.raises(SystemExit):
        eval_cli.parse_args(["--help"])
    assert "mjx on a CPU runs, with a line on stderr" in " ".join(
        capsys.readouterr().out.split())


# ----------------------------------------------------------------------------- make targets
def _make_dry_run(target: str) -> str:
    if shutil.which("make") is None:
        pytest.skip("no make")
    # Under an outer make (``make test``) the inner one would print its directory changes.
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}
    done = subprocess.run(["make", "--no-print-directory", "-n", target], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip().splitlines()[-1]


def test_make_export_writes_under_runs_export_by_default():
    command = _make_dry_run("export")
    assert "-m ddhrl.cli.export" in command and "--out runs/export/sketch.svg" in command


def test_make_notebook_runs_the_design_cards_notebook_headless():
    command = _make_dry_run("notebook")
    assert "-m ddhrl.cli.notebook experiments/sketch_demo.ipynb" in command


# ----------------------------------------------------------------------------- tiny preset
def test_the_tiny_commander_says_it_ends_worse_than_a_blank_page(capsys):
    line = train_commander.final_line("tiny", 1.06, Path("runs/tiny/commander"))
    assert line.startswith("train_commander: eval/rel_l2 1.0600; run in runs/tiny/commander")
    assert "worse than a blank page" in line
    assert "blank page" not in train_commander.final_line("paper", 0.7, Path("r"))
    with pytest.raises(SystemExit):
        train_commander.parse_args(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "tiny: a check that training runs" in help_text
    assert "worse than a blank page" in help_text
