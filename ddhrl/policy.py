"""Trained Commander and Stroker policies from their run directories, for deployment (§III-E).

A run directory (``<out>/commander`` or ``<out>/stroker``, written by ``ddhrl.train_commander``
and ``ddhrl.train_stroker``) holds ``config.json`` (the ``*TrainConfig``) and orbax steps whose
``state`` item is the whole ``TrainingState`` (replay buffer aside). Loading rebuilds the config
dataclass from the JSON and the actor network it describes (no env, critic or discriminator),
and reads the actor's parameters alone from the latest step through
``ddhrl.checkpoint.Checkpointer``, whose checks turn a corrupt or mismatched checkpoint into one
line.

``export_pair`` (``python -m ddhrl.policy export RUN DEST``) writes the deployable part of a
pair (``export_run``, the same command on ``RUN/commander`` or ``RUN/stroker``, of one
policy): per policy its ``config.json`` and the actor's parameters as ``actor.msgpack`` (Flax
serialisation), a few MB instead of the full training state; the loaders read either form,
and check exported parameters against the networks their config describes.

Everything that makes a pair unusable raises ``CheckpointError`` with one line: a missing
directory, no checkpoint, an unreadable one, a run of the other kind, a Stroker scene that is
not the robot ``ddhrl.robot`` models, a policy trained on another canvas geometry than
``ddhrl.geometry.GEOMETRY`` (so the Commander and the Stroker always share one).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, NamedTuple

import jax
import mujoco
import numpy as np
from flax import serialization

from ddhrl import robot
from ddhrl.checkpoint import (
    ACTOR_FILE,
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    from_jsonable,
    write_actor,
)
from ddhrl.commander import CommanderTrainConfig
from ddhrl.envs import commander as commander_env
from ddhrl.envs.stroker import ACTION_SIZE, XML_PATH, StrokerConfig, load_mj_model
from ddhrl.sac.networks import SACNetworks, init_params, make_networks
from ddhrl.stroker import StrokerTrainConfig

COMMANDER, STROKER = "commander", "stroker"
PRETRAINED = Path(__file__).resolve().parents[1] / "checkpoints" / "pretrained"
"""The models shipped with the repository; ``--ckpt pretrained`` names them."""
EGO = PRETRAINED.parent / "ego"
"""The pair shipped before: the same Stroker with the GPU-trained ego Commander, its actor an MLP
without the end-point head; the shipped Commander's starting point
(``experiments.improve_commander``)."""
PAPER = PRETRAINED.parent / "paper"
"""The paper's agent as written (``--ckpt paper``): the paper presets' Commander and Stroker."""
ROBOT_TIP_TOLERANCE = 1e-3
"""How far (m) the scene's pen tip may sit from ``ddhrl.robot``'s at an initial pose."""


class Policy(NamedTuple):
    """A trained actor: its run's config, its networks, and the actor parameters."""

    config: Any  # CommanderTrainConfig | StrokerTrainConfig
    networks: SACNetworks
    actor_params: Any


class Pair(NamedTuple):
    """A Commander and the Stroker that draws its strokes (``load_pair``)."""

    commander: Policy
    stroker: Policy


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


def commander_networks(config: CommanderTrainConfig) -> SACNetworks:
    """The networks a Commander run of ``config`` trains: its env's features and head."""
    env = config.env
    return make_networks(env.observation_shape, commander_env.ACTION_SIZE, config.sac,
                         commander_env.ego_features(env), commander_env.action_head(env))


def _restore_actor(run_dir: Path, saved_config: Any, networks: SACNetworks):
    """``(networks, actor_params)`` of the latest checkpoint of the SAC run, or of its exported
    actor (``ACTOR_FILE``). Only the actor's parameters are read: no env, critic,
    discriminator or training state."""
    if (run_dir / ACTOR_FILE).is_file():
        params = _read_msgpack(run_dir / ACTOR_FILE)
        return networks, _fit_actor(params, networks, run_dir / ACTOR_FILE)
    checkpointer = Checkpointer(run_dir, saved_config, mutable=("sac.num_timesteps",))
    try:
        if checkpointer.latest_step() is None:
            raise CheckpointError(f"no checkpoint in {run_dir} (config.json but no saved step)")
        where = run_dir / str(checkpointer.latest_step())
        params = checkpointer.restore_subtree("state", ("learner", "actor_params"))
    finally:
        checkpointer.close()
    return networks, _fit_actor(params, networks, where)


def _read_msgpack(path: Path):
    try:
        return serialization.msgpack_restore(path.read_bytes())
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"cannot read actor parameters {path}: {error}") from error


def _fit_actor(params, networks: SACNetworks, where: Path):
    """``params`` (nested dicts) as the actor of ``networks``, or ``CheckpointError``."""
    obs = jax.ShapeDtypeStruct((1, *networks.obs_shape), np.float32)
    abstract = jax.eval_shape(networks.actor.init, jax.random.PRNGKey(0), obs)
    try:
        params = serialization.from_state_dict(abstract, params)
    except (ValueError, KeyError, TypeError) as error:
        raise CheckpointError(f"cannot read actor parameters {where}: {error}") from error
    expected = jax.tree.leaves(jax.tree.map(lambda a: (a.shape, a.dtype), abstract))
    found = jax.tree.leaves(jax.tree.map(lambda a: (np.shape(a), np.asarray(a).dtype), params))
    if expected != found:
        raise CheckpointError(f"{where} does not fit the networks of its config.json")
    return jax.tree.map(jax.numpy.asarray, params)


def export_policy(policy: Policy, dest: str | Path) -> Path:
    """Write ``dest/config.json`` and ``dest/actor.msgpack``: all that deployment loads."""
    return write_actor(dest, policy.config, policy.actor_params)


def export_pair(ckpt: str | Path, dest: str | Path) -> Path:
    """Export the Commander and Stroker of run ``ckpt`` into ``dest/commander``, ``/stroker``."""
    commander, stroker = load_pair(ckpt)
    dest = Path(dest)
    export_policy(commander, dest / COMMANDER)
    export_policy(stroker, dest / STROKER)
    return dest


def export_run(run_dir: str | Path, dest: str | Path) -> Path:
    """Export one trainer's run directory (``<out>/commander`` or ``<out>/stroker``, told apart
    by its name as the trainers write them) into ``dest``: what a Commander-only experiment, such
    as an ablation row, keeps of a run."""
    run_dir = Path(run_dir)
    loaders = {COMMANDER: load_commander, STROKER: load_stroker}
    if run_dir.name not in loaders:
        raise CheckpointError(f"{run_dir} is neither a pair (commander/ and stroker/) nor a "
                              f"trainer's run directory (named {COMMANDER} or {STROKER})")
    return export_policy(loaders[run_dir.name](run_dir), dest)


def load_commander(run_dir: str | Path) -> Policy:
    """The Commander saved in ``run_dir`` (e.g. ``runs/paper/commander``)."""
    run_dir = Path(run_dir)
    config = read_config(run_dir, CommanderTrainConfig, COMMANDER)
    networks, params = _restore_actor(run_dir, config, commander_networks(config))
    return Policy(config, networks, params)


def with_end_point_head(commander: Policy, key: jax.Array) -> Policy:
    """``commander`` (without a head) with ``commander_env.EndPointHead`` added after its MLP:
    the MLP's parameters kept, the head's initialised from ``key`` (its score layer at zero,
    so the policy starts as nearly the same one)."""
    if commander.config.env.end_point_head:
        raise ValueError("this Commander already has an end-point head")
    config = dataclasses.replace(
        commander.config, env=dataclasses.replace(commander.config.env, end_point_head=True))
    networks = commander_networks(config)
    fresh = init_params(networks, key)[0]
    return Policy(config, networks,
                  {"params": {**fresh["params"], **commander.actor_params["params"]}})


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
    networks, params = _restore_actor(
        run_dir, saved, make_networks((config.env.observation_size,), ACTION_SIZE, saved.sac))
    return Policy(config, networks, params)


def resolve_checkpoint(ckpt: str | Path) -> Path:
    """``ckpt`` as a path; a bare name with no such folder here names a pair shipped beside
    ``PRETRAINED`` (``pretrained`` itself, ``ego``: ``EGO``, ``paper``: ``PAPER``)."""
    path = Path(ckpt)
    if path.exists() or len(path.parts) != 1:
        return path
    shipped = PRETRAINED if path.name == "pretrained" else PRETRAINED.parent / path.name
    if shipped.is_dir():
        return shipped
    if path.name == "pretrained":
        raise CheckpointError(f"no pretrained models shipped at {PRETRAINED}")
    return path


def load_pair(ckpt: str | Path) -> Pair:
    """The Commander and Stroker from ``ckpt/commander`` and ``ckpt/stroker``, both on
    ``ddhrl.geometry.GEOMETRY`` (``ckpt = "pretrained"``: the shipped models, see
    ``resolve_checkpoint``)."""
    ckpt = resolve_checkpoint(ckpt)
    if not ckpt.is_dir():
        raise CheckpointError(f"no checkpoint directory at {ckpt}")
    return Pair(load_commander(ckpt / COMMANDER), load_stroker(ckpt / STROKER))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.policy",
                                 description="Export a trained pair's actors for deployment.")
    sub = ap.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write DEST/{commander,stroker}/ from pair RUN, or "
                                           "DEST/ from one trainer's run directory")
    export.add_argument("run", help="run dir with commander/ and stroker/, or one of them")
    export.add_argument("dest", type=Path)
    args = ap.parse_args(argv)
    single = (Path(args.run) / CONFIG_FILE).is_file()
    try:
        dest = (export_run if single else export_pair)(args.run, args.dest)
    except CheckpointError as error:
        print(f"policy: {error}", file=sys.stderr)
        return 2
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    print(f"policy: exported {args.run} to {dest} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
