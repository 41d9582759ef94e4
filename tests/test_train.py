"""The two training entry points: tiny presets learn on CPU, resume continues, bad input exits 2."""

import dataclasses
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from ddhrl import recipes
from ddhrl.cli import train_commander, train_stroker
from ddhrl.commander import config as commander_config
from ddhrl.commander import train as commander
from ddhrl.core import metrics
from ddhrl.core.checkpoint import CheckpointError, from_jsonable, to_jsonable
from ddhrl.deploy import policy
from ddhrl.sac import driver
from ddhrl.sac.networks import init_params
from ddhrl.stroker import config as stroker_config
from ddhrl.stroker import train as stroker
from ddhrl.stroker.env import StrokerEnv
from ddhrl.stroker.native import NativeStrokerEnv
from experiments.baselines.random_policy import random_rel_l2

pytestmark = pytest.mark.xdist_group("train")


@pytest.fixture(scope="module")
def commander_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("commander")
    tiny = commander_config.PRESETS["tiny"]
    # A third of the tiny preset keeps the suite short; the comparison holds from here on.
    config = dataclasses.replace(
        tiny, sac=dataclasses.replace(tiny.sac, num_timesteps=4_800, eval_every=4_800)
    )
    result = commander.run(config, driver.RunOptions(out=out, progress=False))
    return config, out, result


@pytest.mark.slow
def test_tiny_commander_beats_random_policy(commander_run):
    config, out, result = commander_run
    env = commander.CommanderEnv(
        commander.load_targets(config.eval_data, config.env.size, config.eval_limit),
        config.env,
    )
    random_rel = random_rel_l2(env, jax.random.PRNGKey(0))
    trained_rel = result.metrics["eval/rel_l2"]
    # Random ink lands off the target (rel-L2 ~1.4, worse than a blank page's 1).
    assert trained_rel < 0.9 * random_rel, (trained_rel, random_rel)
    run_dir = out / "commander"
    assert (run_dir / "config.json").is_file()
    assert list(run_dir.glob("sketches_*.png"))
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] >= config.sac.num_timesteps
    assert "eval/rel_l2" in rows[-1] and "training/sps" in rows[-1]
    assert (run_dir / "metrics.csv").is_file() and (run_dir / "tb").is_dir()


@pytest.mark.slow
def test_commander_resume_extends_the_run(commander_run):
    config, out, result = commander_run
    longer = dataclasses.replace(
        config, sac=dataclasses.replace(config.sac, num_timesteps=config.sac.num_timesteps + 1600)
    )
    resumed = commander.run(longer, driver.RunOptions(out=out, resume=True, progress=False))
    assert int(resumed.state.env_steps) > int(result.state.env_steps)


@pytest.mark.slow
def test_commander_cli_errors_exit_2(commander_run, tmp_path, capsys):
    _, out, _ = commander_run
    # A fresh run into a directory that holds checkpoints must not touch it: not the
    # checkpoints, not the metrics files, no new TensorBoard events.
    run_dir = out / "commander"
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    code = train_commander.main(["--preset", "tiny", "--out", str(out), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err
    assert "already holds checkpoints" in err and "--resume" in err
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    code = train_commander.main(["--preset", "tiny", "--data", "nonsense:spec",
                                 "--out", str(tmp_path), "--no-progress"])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("train_commander:") and "\n" not in err
    code = train_commander.main(["--preset", "tiny", "--resume", "--out", str(tmp_path / "none"),
                                 "--no-progress"])
    assert code == 2
    assert "no checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_commander_resume_with_a_different_config_is_refused(commander_run, capsys):
    _, out, _ = commander_run
    code = train_commander.main(["--preset", "tiny", "--resume", "--envs", "8", "--steps", "6400",
                                 "--out", str(out), "--no-progress"])
    assert code == 2
    assert "config" in capsys.readouterr().err


def _pointwise_kernels(params) -> list[np.ndarray]:
    """The kernels of the "learned" surround's pointwise maps in a network's parameters."""
    return [np.asarray(leaf) for path, leaf in jax.tree_util.tree_flatten_with_path(params)[0]
            if "pointwise" in jax.tree_util.keystr(path) and "kernel" in jax.tree_util.keystr(path)]


@pytest.mark.slow
def test_a_commander_with_a_learned_surround_trains_and_reloads_its_pointwise_maps(tmp_path):
    """The "learned" surround's pointwise maps are parameters of the actor and the critics:
    gradient steps move them, and the saved run and its export load them back as trained."""
    tiny = commander_config.PRESETS["tiny"]
    config = dataclasses.replace(
        tiny, env=dataclasses.replace(tiny.env, ego_surround="learned"),
        sac=dataclasses.replace(tiny.sac, encoder="ego", hidden=(64, 64), num_timesteps=1_600,
                                min_replay_size=800, eval_every=1_600, log_every=1_600))
    result = commander.run(config, driver.RunOptions(out=tmp_path / "run", progress=False))
    learner = result.state.learner
    [trained] = _pointwise_kernels(learner.actor_params)
    # The trainer initialises from the first of five keys split from PRNGKey(seed).
    networks = policy.commander_networks(config)
    initial, _ = init_params(networks, jax.random.split(jax.random.PRNGKey(config.seed), 5)[0])
    assert not np.allclose(_pointwise_kernels(initial)[0], trained)
    # Each critic has maps of its own, and they moved: their Polyak targets lag behind them.
    critics, targets = map(_pointwise_kernels, (learner.critic_params,
                                                learner.target_critic_params))
    assert len(critics) == 2 and not np.allclose(*critics)
    for critic, target in zip(critics, targets, strict=True):
        assert critic.shape == (2, 4) and not np.allclose(critic, target)
    policy.export_run(tmp_path / "run" / "commander", tmp_path / "export")
    for run_dir in (tmp_path / "run" / "commander", tmp_path / "export"):
        [loaded] = _pointwise_kernels(policy.load_commander(run_dir).actor_params)
        np.testing.assert_array_equal(loaded, trained)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["ur5e", "panda"])
def test_tiny_stroker_improves_tip_error(tmp_path, robot):
    tiny = stroker_config.PRESETS["tiny"]
    config = dataclasses.replace(tiny, env=dataclasses.replace(tiny.env, robot=robot))
    result = stroker.run(config, driver.RunOptions(out=tmp_path, progress=False))
    physics = stroker.evaluation_env(config)
    evaluate = stroker.make_stroke_evaluator(
        physics, stroker.deterministic_policy(result.sac.networks.actor),
        config.eval_envs, config.eval_strokes,
    )
    key = stroker.validation_key(config)
    untrained = result.sac.init(jax.random.PRNGKey(config.seed)).learner.actor_params
    before = stroker.summarise_strokes(jax.device_get(evaluate(untrained, key)))
    after = result.metrics
    assert after["eval/tip_error_mm"] == pytest.approx(
        stroker.summarise_strokes(
            jax.device_get(evaluate(result.state.learner.actor_params, key))
        )["eval/tip_error_mm"], rel=1e-5,
    )
    assert after["eval/tip_error_mm"] < 0.5 * before["eval/tip_error_mm"], (before, after)
    assert np.isfinite(after["eval/angle_error_deg"]) and np.isfinite(after["eval/euler_error_deg"])
    assert (tmp_path / "stroker" / "config.json").is_file()
    about = json.loads((tmp_path / "stroker" / driver.BEST / "about.json").read_text())
    assert about == {"step": int(result.state.env_steps), "metric": stroker_config.SELECT,
                     "value": pytest.approx(after["eval/tip_error_mm"])}


def test_stroke_summary_measures_safe_strokes_only_and_none_when_all_are_unsafe():
    per_stroke = {k: np.array([1.0, 3.0, 100.0]) for k in stroker_config.ERROR_KEYS}
    summary = stroker.summarise_strokes({**per_stroke, "unsafe": np.array([0.0, 0.0, 1.0])})
    assert summary["eval/tip_error_mm"] == 2.0 and summary["eval/unsafe"] == pytest.approx(1 / 3)
    assert 2.9 < summary["eval/tip_error_mm_p99"] <= 3.0
    none_safe = stroker.summarise_strokes({**per_stroke, "unsafe": np.ones(3)})
    assert none_safe["eval/unsafe"] == 1.0 and none_safe["eval/strokes"] == 3.0
    assert all(np.isnan(none_safe[k]) for k in ("eval/tip_error_mm", "eval/tip_error_mm_p99"))


ROOT = Path(__file__).resolve().parents[1]
DEVICE_CHUNK = ROOT / "experiments" / "device" / "device_chunk.sh"


def device_chunk_env() -> dict[str, str]:
    """device_chunk.sh's environment: this checkout importable, this venv's python3 first, no
    $OUT (runs are packed beside themselves)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("OUT", None)
    env.pop("ROBOT", None)
    return env


@pytest.mark.slow
def test_device_chunks_continue_one_run(tmp_path):
    """experiments/device/device_chunk.sh: each call trains one time-limited chunk and packs the
    run; the next call unpacks it and resumes, so the run advances from call to call."""
    env = device_chunk_env()
    command = [str(DEVICE_CHUNK), "smoke", "0"]
    steps, walltimes = [], []
    for call in range(2):
        done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        assert (tmp_path / "runs" / "smoke" / "stroker.tar.gz.aa").is_file()
        rows = (tmp_path / "runs" / "smoke" / "stroker" / "metrics.jsonl").read_text()
        last = json.loads(rows.splitlines()[-1])
        steps.append(last["step"])
        walltimes.append(last["training/walltime"])
        assert f"stopped at step {last['step']} of " in done.stdout
        assert ("resuming" in done.stderr) == (call == 1)
    assert 0 < steps[0] < steps[1] < stroker_config.PRESETS["tiny"].sac.num_timesteps
    assert walltimes[1] > walltimes[0]  # the clock runs on across calls
    # A machine kept warm between calls: the parts went to $OUT, the run itself stayed.
    for part in (tmp_path / "runs" / "smoke").glob("stroker.tar.gz.??"):
        part.unlink()
    warm = subprocess.run(command, cwd=tmp_path, env={**env, "OUT": str(tmp_path / "out")},
                          capture_output=True, text=True)
    assert warm.returncode == 0 and "resuming" in warm.stderr, warm.stderr[-2000:]
    assert (tmp_path / "out" / "smoke" / "stroker.tar.gz.aa").is_file()
    rows = (tmp_path / "runs" / "smoke" / "stroker" / "metrics.jsonl").read_text()
    assert json.loads(rows.splitlines()[-1])["step"] > steps[1]
    bad = subprocess.run([command[0], "painter", "1"], cwd=tmp_path, env=env,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown recipe 'painter'" in bad.stderr


@pytest.mark.slow
def test_device_chunk_trains_a_stroker_recipe_on_the_robot_asked_for(tmp_path):
    """ROBOT=panda: the recipe on the Panda, in its own run directory (seed 2 beside it)."""
    done = subprocess.run([str(DEVICE_CHUNK), "smoke", "0", "2"], cwd=tmp_path,
                          capture_output=True, text=True,
                          env={**device_chunk_env(), "ROBOT": "panda"})
    assert done.returncode == 0, done.stderr[-2000:]
    run = tmp_path / "runs" / "smoke_panda_s2"
    assert (run / "stroker.tar.gz.aa").is_file()
    config = json.loads((run / "stroker" / "config.json").read_text())
    assert config["env"]["robot"] == "panda" and config["seed"] == 2


@pytest.mark.slow
def test_device_chunk_packs_only_the_actor_on_request(tmp_path):
    """PACK=actor: the pack holds the exported actor, config and logs, no training state, and
    the unpacked run loads as the trained policy."""
    done = subprocess.run([str(DEVICE_CHUNK), "smoke", "0"], cwd=tmp_path, capture_output=True,
                          text=True, env={**device_chunk_env(), "PACK": "actor"})
    assert done.returncode == 0, done.stderr[-2000:]
    parts = sorted((tmp_path / "runs" / "smoke").glob("stroker.tar.gz.??"))
    unpacked = tmp_path / "unpacked"
    unpacked.mkdir()
    subprocess.run(["tar", "-xz", "-C", str(unpacked)], input=b"".join(
        p.read_bytes() for p in parts), check=True)
    names = sorted(p.name for p in (unpacked / "stroker").iterdir())
    assert {"actor.msgpack", "config.json", "metrics.jsonl", "tb"} <= set(names)
    assert not [n for n in names if n[0].isdigit()], names
    trained = policy.load_stroker(tmp_path / "runs" / "smoke" / "stroker")
    packed = policy.load_stroker(unpacked / "stroker")
    for a, b in zip(jax.tree.leaves(trained.actor_params), jax.tree.leaves(packed.actor_params),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow
def test_device_chunk_stopped_by_sigterm_still_saves_and_packs(tmp_path):
    """An outer kill (SIGTERM to device_chunk.sh, as `timeout` sends) reaches the trainer,
    which stops at its next chunk end with a checkpoint; the run is packed, exit 143."""
    env = device_chunk_env()
    command = [str(DEVICE_CHUNK), "smoke", "3600"]
    chunk = subprocess.Popen(command, cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    rows = tmp_path / "runs" / "smoke" / "stroker" / "metrics.jsonl"
    deadline = time.monotonic() + 300
    while not (rows.is_file() and rows.read_text().strip()) and time.monotonic() < deadline:
        assert chunk.poll() is None, chunk.stderr.read()[-2000:]
        time.sleep(0.5)
    chunk.send_signal(signal.SIGTERM)
    stderr = chunk.communicate(timeout=300)[1]
    assert chunk.returncode == 128 + signal.SIGTERM, stderr[-2000:]
    assert "SIGTERM: stopped at env step" in stderr
    assert (tmp_path / "runs" / "smoke" / "stroker.tar.gz.aa").is_file()
    last = json.loads(rows.read_text().splitlines()[-1])["step"]
    assert last < stroker_config.PRESETS["tiny"].sac.num_timesteps
    saved = [int(d.name) for d in rows.parent.iterdir() if d.name.isdigit()]
    assert max(saved) == last


def test_set_overrides_any_config_field():
    args = train_commander.parse_args([
        "--preset", "tiny", "--set", "sac.encoder=ego", "--set", "sac.hidden=[64,32]",
        "--set", "sac.reward_scale=50", "--set", "env.pen_start=ink", "--set", "save_replay=false",
    ])
    config = train_commander.build_config(args)
    assert config.sac.encoder == "ego" and config.sac.hidden == (64, 32)
    assert config.sac.reward_scale == 50.0 and isinstance(config.sac.reward_scale, float)
    assert config.env.pen_start == "ink" and config.save_replay is False
    assert config.sac.num_envs == commander_config.PRESETS["tiny"].sac.num_envs
    for bad, message in [("sac.nope=1", "--set sac.nope: .*no field 'nope'"),
                         ("seed.x=1", "not a config section"),
                         ("sac.batch_size=big", "--set sac.batch_size: expected int"),
                         ("sac.hidden=notalist", "--set sac.hidden: expected a list of int"),
                         ("sac.encoder", "KEY=VALUE")]:
        with pytest.raises(ValueError, match=message):
            train_commander.build_config(train_commander.parse_args(["--set", bad]))


def test_the_trainers_default_to_the_paper_as_written_and_name_the_shipped_recipes():
    paper_c = train_commander.build_config(train_commander.parse_args([]))
    assert (paper_c.reward, paper_c.sac.encoder, paper_c.env.pen_start) == (
        "discriminator", "cnn", "centre")
    assert paper_c.sac.num_timesteps == 3_000_000 and paper_c.env.episode_length == 50
    paper_s = train_stroker.build_config(train_stroker.parse_args([]))
    assert paper_s.env.observation_size == 6 + 3 and paper_s.env.action == "joint_delta"
    assert paper_s.env.mode == "physics" and paper_s.sac.num_timesteps == 5_000_000
    ego = commander_config.PRESETS["ego"]
    assert (ego.reward, ego.sac.encoder, ego.env.pen_start) == ("l2", "ego", "ink")
    as_paper = dataclasses.replace(ego.sac, encoder="cnn", reward_scale=1.0, init_alpha=1.0)
    assert dataclasses.replace(ego, reward="discriminator", env=paper_c.env,
                               sac=as_paper) == paper_c
    assert stroker_config.PRESETS["residual"].env.action == "ik_residual"


def _small_stroker(steps: int) -> stroker_config.StrokerTrainConfig:
    s = stroker_config.PRESETS["tiny"]
    return dataclasses.replace(
        s, eval_envs=2, eval_strokes=1, save_every=64, keep=3,
        env=dataclasses.replace(s.env, n_substeps=4),
        sac=dataclasses.replace(
            s.sac, num_timesteps=steps, num_envs=16, min_replay_size=32, replay_size=256,
            log_every=64, eval_every=100_000, num_eval_envs=4, batch_size=16, updates_per_step=1,
            hidden=(32, 32),
        ),
    )


def _corrupt(step_dir: Path) -> None:
    for f in (step_dir / "state").rglob("*"):
        if f.is_file() and (f.name == "manifest.ocdbt" or f.parent.name == "d"):
            f.write_bytes(b"garbage")


@pytest.mark.slow
def test_resume_falls_back_past_an_unreadable_checkpoint(tmp_path, capsys):
    options = driver.RunOptions(out=tmp_path, progress=False)
    stroker.run(_small_stroker(192), options)
    run = tmp_path / "stroker"
    steps = sorted(int(p.name) for p in run.iterdir() if p.name.isdigit())
    assert len(steps) == 3 and steps[2] - steps[1] == steps[1] - steps[0] == 64
    before = [row["step"] for row in metrics.read_metrics(run)]
    _corrupt(run / str(steps[2]))
    capsys.readouterr()
    resumed = dataclasses.replace(options, resume=True)
    result = stroker.run(_small_stroker(steps[2] + 128), resumed)
    err = capsys.readouterr().err
    assert f"cannot read checkpoint step {steps[2]} in {run}" in err
    assert f"moved it to {run / 'corrupt' / str(steps[2])}" in err
    assert f"resuming {run} from step {steps[1]}" in err
    assert int(result.state.env_steps) == steps[2] + 128
    logged = [row["step"] for row in metrics.read_metrics(run)]
    # The lost step's row is logged again from the older checkpoint, not doubled.
    assert logged == before + [steps[2] + 64, steps[2] + 128]
    later = sorted(int(p.name) for p in run.iterdir() if p.name.isdigit())
    for step in later:
        _corrupt(run / str(step))
    listed = ", ".join(map(str, reversed(later)))
    with pytest.raises(CheckpointError, match=rf"no readable checkpoint .* step\(s\) {listed}"):
        stroker.run(_small_stroker(steps[2] + 256), resumed)


def test_every_recipe_builds_its_config():
    for name, recipe in recipes.RECIPES.items():
        config = recipe.config()
        assert config.keep == 1, name
        for key, value in recipe.overrides.items():
            field = functools.reduce(getattr, key.split("."), config)
            assert field == (tuple(value) if isinstance(value, list) else value), (name, key)
    with pytest.raises(ValueError, match="unknown recipe"):
        recipes.get("painter")
    # train's --seed and --steps change those two fields and nothing else
    ego = recipes.get("ego").config()
    resumed = recipes.recipe_config("egoresumed", seed=2, steps=1_264_640)
    assert (resumed.seed, resumed.sac.num_timesteps) == (2, 1_264_640) != (ego.seed,
                                                                           ego.sac.num_timesteps)
    assert dataclasses.replace(resumed, seed=ego.seed, sac=ego.sac) == ego
    assert recipes.recipe_config("ego") == ego


def test_the_stroker_evaluates_on_native_mujoco_unless_told_and_old_runs_keep_their_sim():
    tiny = stroker_config.PRESETS["tiny"]
    on_mjx = dataclasses.replace(tiny, sim="mjx")
    assert isinstance(stroker.evaluation_env(on_mjx), NativeStrokerEnv)
    for config in (dataclasses.replace(on_mjx, eval_sim="mjx"),
                   dataclasses.replace(on_mjx, eval_sim=None)):
        env = stroker.evaluation_env(config)
        assert not isinstance(env, NativeStrokerEnv) and isinstance(env, StrokerEnv)
        assert env.sim == "mjx" and env.config.mode == "physics"
    # A run saved before eval_sim existed evaluated with its training's sim, and still does.
    saved = to_jsonable(on_mjx)
    del saved["eval_sim"]
    old = from_jsonable(type(tiny), saved)
    assert old.eval_sim is None and stroker.evaluation_env(old).sim == "mjx"
    with pytest.raises(ValueError, match="eval_sim"):
        dataclasses.replace(tiny, eval_sim="bullet")


def test_the_stroker_s_episode_return_evaluation_runs_in_kinematics_whatever_it_trains_in():
    for preset in ("tiny", "residual", "paper"):
        config = stroker_config.PRESETS[preset]
        env = stroker.episode_eval_env(config)
        assert env.config.mode == "kinematic" and env.sim == "kinematic"
        assert dataclasses.replace(env.config, mode=config.env.mode) == config.env
        env.reset(jax.random.PRNGKey(0))  # the preset's action and features hold in kinematics
