"""Trained Commander and Stroker policies from their run directories, for deployment (§III-E).

A run directory (``<out>/commander`` or ``<out>/stroker``, written by ``ddhrl.train_commander``
and ``ddhrl.train_stroker``) holds ``config.json`` (the ``*TrainConfig``) and orbax steps whose
``state`` item is the whole ``TrainingState`` (replay buffer aside). Loading rebuilds the config
dataclass from the JSON, the env and SAC networks it describes, the abstract ``TrainingState``
(the checkpoint's exact tree, shapes and dtypes, on this process's first device) and restores
the latest step into it through ``ddhrl.checkpoint.Checkpointer``, whose checks turn a corrupt
or mismatched checkpoint into one line. Only the actor's parameters are handed on.

Everything that makes a pair unusable raises ``CheckpointError`` with one line: a missing
directory, no checkpoint, an unreadable one, a run of the other kind, a Stroker scene that is
not the robot ``ddhrl.robot`` models, a Stroker whose canvas or stroke square differs from the
Commander's.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, NamedTuple

import jax
import mujoco
import numpy as np

from ddhrl import robot
from ddhrl.checkpoint import CONFIG_FILE, Checkpointer, CheckpointError, from_jsonable
from ddhrl.envs.commander import CommanderEnv
from ddhrl.envs.stroker import XML_PATH, StrokerConfig, StrokerEnv, load_mj_model
from ddhrl.sac import make_sac
from ddhrl.sac.networks import SACNetworks
from ddhrl.train_commander import CommanderTrainConfig, make_auxiliary
from ddhrl.train_stroker import StrokerTrainConfig

COMMANDER, STROKER = "commander", "stroker"
ROBOT_TIP_TOLERANCE = 1e-3
"""How far (m) the scene's pen tip may sit from ``ddhrl.robot``'s at an initial pose."""


class Policy(NamedTuple):
    """A trained actor: its run's config, its networks, and the actor parameters."""

    config: Any  # CommanderTrainConfig | StrokerTrainConfig
    networks: SACNetworks
    actor_params: Any


def read_config(run_dir: str | Path, cls: type, kind: str) -> Any:
    """The ``cls`` dataclass saved as ``run_dir/config.json``."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"no {kind} run directory at {run_dir}")
    path = run_dir / CONFIG_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(f"cannot read {path}: {error}") from error
    try:
        return from_jsonable(cls, data)
    except (TypeError, ValueError) as error:
        raise CheckpointError(f"{path} is not a {kind} run config: {error}") from error


def _restore_actor(run_dir: Path, saved_config: Any, env, auxiliary_fn=None):
    """``(networks, actor_params)`` of the latest checkpoint of the SAC run on ``env``."""
    device = jax.devices()[0]
    sac = make_sac(env, saved_config.sac, devices=[device], auxiliary_fn=auxiliary_fn)
    abstract = jax.eval_shape(sac.init, jax.random.PRNGKey(0)).replace(buffer=None)
    target = jax.tree.map(
        lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
        abstract,
        sac.shardings(abstract),
    )
    checkpointer = Checkpointer(run_dir, saved_config, mutable=("sac.num_timesteps",))
    try:
        if checkpointer.latest_step() is None:
            raise CheckpointError(f"no checkpoint in {run_dir} (config.json but no saved step)")
        state = checkpointer.restore({"state": target})["state"]
    finally:
        checkpointer.close()
    return sac.networks, state.learner.actor_params


def load_commander(run_dir: str | Path) -> Policy:
    """The Commander saved in ``run_dir`` (e.g. ``runs/paper/commander``)."""
    run_dir = Path(run_dir)
    config = read_config(run_dir, CommanderTrainConfig, COMMANDER)
    # The state's shapes do not depend on the targets: one dummy target builds the env.
    env = CommanderEnv(np.ones((1, *config.env.shape), np.float32), config.env)
    networks, params = _restore_actor(
        run_dir, config, env, auxiliary_fn=lambda axis: make_auxiliary(config, axis)
    )
    return Policy(config, networks, params)


def resolve_scene(env_config: StrokerConfig) -> StrokerConfig:
    """``env_config`` with a scene file that exists here: the saved path, else this checkout's
    ``xml/`` file of the same name (a run copied from another machine)."""
    saved = Path(env_config.xml_path)
    if saved.is_file():
        return env_config
    local = XML_PATH.parent / saved.name
    if local.is_file():
        return dataclasses.replace(env_config, xml_path=str(local))
    raise CheckpointError(f"Stroker scene {saved} not found (nor {local})")


def check_robot(env_config: StrokerConfig) -> None:
    """The scene is the arm ``ddhrl.robot`` models: its six joints and servos, a pen, and the
    same pen tip as the DH model at the central initial pose."""
    model = load_mj_model(env_config)
    where = f"Stroker scene {env_config.xml_path}"
    try:
        joints = [model.joint(name).qposadr[0] for name in robot.JOINT_NAMES]
        tip_site = model.site("pen_tip").id
        model.joint("pen_slide")
    except KeyError as error:
        raise CheckpointError(f"{where} is not the UR5e pen robot: {error}") from error
    if model.nu != len(robot.JOINT_NAMES):
        raise CheckpointError(f"{where} has {model.nu} actuators, the robot has 6 joints")
    data = mujoco.MjData(model)
    q = robot.INITIAL_POSES[len(robot.INITIAL_POSES) // 2]
    data.qpos[joints] = q
    mujoco.mj_kinematics(model, data)
    expected = np.asarray(robot.nominal_tip(robot.flange_pose(jax.numpy.asarray(q))))
    off = float(np.linalg.norm(data.site_xpos[tip_site] - expected))
    if off > ROBOT_TIP_TOLERANCE:
        raise CheckpointError(
            f"{where} is not the robot ddhrl.robot models: its pen tip is {1000 * off:.1f} mm "
            "from the DH model's"
        )


def load_stroker(run_dir: str | Path) -> Policy:
    """The Stroker saved in ``run_dir`` (e.g. ``runs/paper/stroker``); ``config.env`` points at
    a scene file present here (see ``resolve_scene``)."""
    run_dir = Path(run_dir)
    saved = read_config(run_dir, StrokerTrainConfig, STROKER)
    config = dataclasses.replace(saved, env=resolve_scene(saved.env))
    check_robot(config.env)
    networks, params = _restore_actor(run_dir, saved, StrokerEnv(config.env))
    return Policy(config, networks, params)


def check_pair(commander: CommanderTrainConfig, stroker: StrokerTrainConfig) -> None:
    """The Stroker draws on the Commander's canvas: same size and stroke square."""
    c, s = commander.env, stroker.env
    if c.size != s.canvas_px:
        raise CheckpointError(
            f"canvas size mismatch: the Commander draws on {c.size} px, the Stroker on "
            f"{s.canvas_px} px"
        )
    if c.half_size != s.half_size_px:
        raise CheckpointError(
            f"stroke square mismatch: the Commander's half-size is {c.half_size} px, the "
            f"Stroker's {s.half_size_px} px"
        )


def load_pair(ckpt: str | Path) -> tuple[Policy, Policy]:
    """``(commander, stroker)`` from ``ckpt/commander`` and ``ckpt/stroker``, checked to fit."""
    ckpt = Path(ckpt)
    if not ckpt.is_dir():
        raise CheckpointError(f"no checkpoint directory at {ckpt}")
    commander = load_commander(ckpt / COMMANDER)
    stroker = load_stroker(ckpt / STROKER)
    check_pair(commander.config, stroker.config)
    return commander, stroker
