"""Trained Commander and Stroker policies from their run directories, for deployment (§III-E).

A run directory (``<out>/commander`` or ``<out>/stroker``, written by ``ddhrl.cli.train_commander``
and ``ddhrl.cli.train_stroker``) holds ``config.json`` (the ``*TrainConfig``) and orbax steps whose
``state`` item is the whole ``TrainingState`` (replay buffer aside). Loading rebuilds the config
dataclass from the JSON and the actor network it describes (no env, critic or discriminator),
and reads the actor's parameters alone from the latest step through
``ddhrl.core.checkpoint.Checkpointer``, whose checks turn a corrupt or mismatched checkpoint into
one line.

``export_pair`` (``python -m ddhrl.cli.policy export RUN DEST``) writes the deployable part of a
pair (``export_run``, the same command on ``RUN/commander`` or ``RUN/stroker``, of one
policy): per policy its ``config.json`` and the actor's parameters as ``actor.msgpack`` (Flax
serialisation), a few MB instead of the full training state; the loaders read either form.
An export replaces its destination whole, so it refuses one that is a file, that holds anything
but an earlier export (unless ``--force``), or that is, lies in or holds the run it exports.

Everything that makes a pair unusable raises ``CheckpointError`` with one line naming the file
and, where one is to blame, the field: a missing directory, no checkpoint, an unreadable one, a
run of the other kind, a ``config.json`` that lacks a field or holds one of the wrong type
(never filled with a default: the actor was trained with what the file says), actor
parameters that are not exactly those of the networks the config describes, a Stroker scene
that is not the arm its config names (``ddhrl.stroker.arms``), a policy trained on another
canvas geometry than ``ddhrl.core.geometry.GEOMETRY`` (so the Commander and the Stroker always
share one).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import mujoco
import numpy as np
from flax import serialization

from ddhrl.commander import env as commander_env
from ddhrl.commander.config import CommanderTrainConfig
from ddhrl.core.checkpoint import (
    ACTOR_FILE,
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    from_jsonable,
    is_actor_dir,
    replace_refusal,
    write_actor,
)
from ddhrl.sac.networks import SACNetworks, init_params, make_networks
from ddhrl.stroker import arms, robot
from ddhrl.stroker import networks as stroker_networks
from ddhrl.stroker.config import (
    XML_DIR,
    StrokerConfig,
    StrokerTrainConfig,
    scene_file,
)
from ddhrl.stroker.env import load_mj_model

COMMANDER, STROKER = "commander", "stroker"
PRETRAINED = Path(__file__).resolve().parents[2] / "checkpoints" / "pretrained"
"""The models shipped with the repository; ``--ckpt pretrained`` names them."""
EGO = PRETRAINED.parent / "ego"
"""The pair shipped before: the same Stroker with the GPU-trained ego Commander, its actor an MLP
without the end-point head; the shipped Commander's starting point
(``ddhrl.recipes.pairs``)."""
PAPER = PRETRAINED.parent / "paper"
"""The paper's agent as written (``--ckpt paper``): the paper presets' Commander and Stroker."""
STROKERS_FILE = "strokers.json"
"""A pair's references to Strokers it uses but does not hold, by arm (``stroker_dir``)."""
ROBOT_TIP_TOLERANCE = 1e-3
"""How far (m) a Stroker's scene may put the pen tip from where its arm's own scene does, at
the arm's central initial pose."""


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
    """The ``cls`` dataclass saved as ``run_dir/config.json``, every field present and of its
    type (``from_jsonable``): deployment must rebuild the very networks and env that trained
    the actor, so a field the file lacks is refused, never filled with today's default."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise CheckpointError(f"no {kind} run directory at {run_dir}")
    path = run_dir / CONFIG_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as error:  # ValueError: not JSON, not text
        raise CheckpointError(f"cannot read {path}: {_first_line(error)}") from error
    try:
        return from_jsonable(cls, data)
    except ValueError as error:
        names = {f.name for f in dataclasses.fields(cls)}
        other_kind = not isinstance(data, dict) or not set(data) <= names
        what = f" is not a {kind} run config:" if other_kind else ":"
        raise CheckpointError(f"{path}{what} {error}") from error


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def commander_networks(config: CommanderTrainConfig) -> SACNetworks:
    """The networks a Commander run of ``config`` trains: its env's features and head."""
    env = config.env
    return make_networks(env.observation_shape, commander_env.ACTION_SIZE, config.sac,
                         commander_env.ego_features(env), commander_env.action_head(env))


def _build_networks(run_dir: Path, make) -> tuple[SACNetworks, Any]:
    """``(networks, the actor's abstract parameters)`` of ``make()``, or ``CheckpointError``:
    a config that passes its own checks can still describe networks that cannot be built
    (e.g. a convolution larger than its image)."""
    try:
        networks = make()
        obs = jax.ShapeDtypeStruct((1, *networks.obs_shape), np.float32)
        abstract = jax.eval_shape(networks.actor.init, jax.random.PRNGKey(0), obs)
    except Exception as error:  # flax and XLA raise many types for impossible shapes
        raise CheckpointError(f"{run_dir / CONFIG_FILE} describes networks that cannot be "
                              f"built: {_first_line(error)}") from error
    return networks, abstract


def _restore_actor(run_dir: Path, saved_config: Any, abstract: Any):
    """The actor parameters of the latest checkpoint of the SAC run, or of its exported actor
    (``ACTOR_FILE``), checked against ``abstract`` (``_fit_actor``). Only the actor's
    parameters are read: no env, critic, discriminator or training state."""
    if (run_dir / ACTOR_FILE).is_file():
        return _fit_actor(_read_msgpack(run_dir / ACTOR_FILE), abstract, run_dir / ACTOR_FILE)
    checkpointer = Checkpointer(run_dir, saved_config, mutable=("sac.num_timesteps",))
    try:
        if checkpointer.latest_step() is None:
            raise CheckpointError(f"no checkpoint in {run_dir} (config.json but no saved step)")
        where = run_dir / str(checkpointer.latest_step())
        params = checkpointer.restore_subtree("state", ("learner", "actor_params"))
    finally:
        checkpointer.close()
    return _fit_actor(params, abstract, where)


def _read_msgpack(path: Path):
    try:
        data = path.read_bytes()
    except OSError as error:
        raise CheckpointError(f"cannot read actor parameters {path}: "
                              f"{error.strerror or error}") from error
    try:
        return serialization.msgpack_restore(data)
    except Exception as error:  # msgpack and flax's array decoding raise many types
        raise CheckpointError(f"cannot read actor parameters {path}: "
                              f"{type(error).__name__}: {_first_line(error)}") from error


def _param_leaves(tree: Any) -> dict[tuple, Any]:
    """Key path -> leaf of a tree of nested dicts (an empty dict has no leaves, as in JAX)."""
    leaves, stack = {}, [((), tree)]
    while stack:  # a loop, not recursion: a corrupt file may nest deeply
        path, node = stack.pop()
        if isinstance(node, Mapping):
            stack.extend(((*path, key), child) for key, child in node.items())
        else:
            leaves[path] = node
    return leaves


def _param_name(path: tuple) -> str:
    plain = lambda k: isinstance(k, str) and k.isprintable() and "/" not in k  # noqa: E731
    return "/".join(k if plain(k) else repr(k) for k in path)


def _fit_actor(params, abstract, where: Path):
    """``params`` (nested dicts) as actor parameters of the shapes in ``abstract``, or
    ``CheckpointError`` naming the first parameter that the networks of the config lack, that
    the file lacks, or that differs in shape or dtype or holds non-finite values: flax's
    ``from_state_dict`` would drop or mismatch parameters without a word."""
    if not isinstance(params, Mapping):
        raise CheckpointError(f"{where} holds no parameter tree (a {type(params).__name__})")
    found, expected = _param_leaves(params), _param_leaves(abstract)
    # Key paths compared as tuples: names only word the message (a key may hold a "/").
    extra = sorted(map(_param_name, found.keys() - expected.keys()))
    missing = sorted(map(_param_name, expected.keys() - found.keys()))
    config = where.parent / CONFIG_FILE  # an exported actor's, or a checkpoint step's run's
    if extra:
        more = f" ({len(extra)} such)" if len(extra) > 1 else ""
        raise CheckpointError(f"{where} has parameter {extra[0]}, which the networks of "
                              f"{config} lack{more}")
    if missing:
        raise CheckpointError(f"{where} lacks parameter {missing[0]} of the networks of {config}")
    for path in sorted(expected, key=_param_name):
        leaf, want, name = found[path], expected[path], _param_name(path)
        if not isinstance(leaf, np.ndarray | np.generic | jax.Array):
            raise CheckpointError(f"{where} parameter {name} is a {type(leaf).__name__}, "
                                  "not an array")
        shape, dtype = tuple(np.shape(leaf)), np.asarray(leaf).dtype
        if shape != tuple(want.shape) or dtype != want.dtype:
            raise CheckpointError(f"{where} parameter {name} is {dtype}{list(shape)}, the "
                                  f"networks of {config} have {want.dtype}{list(want.shape)}")
        if not np.all(np.isfinite(np.asarray(leaf))):
            raise CheckpointError(f"{where} parameter {name} holds non-finite values")
    params = serialization.from_state_dict(abstract, params)
    return jax.tree.map(jax.numpy.asarray, params)


def export_policy(policy: Policy, dest: str | Path, force: bool = False) -> Path:
    """Write ``dest/config.json`` and ``dest/actor.msgpack``: all that deployment loads.
    ``dest`` must be absent, empty or an earlier export unless ``force`` (``write_actor``)."""
    return write_actor(dest, policy.config, policy.actor_params, force=force)


FORCE_HINT = "; pass --force to replace it"


def check_apart(run: Path, replaced: list[Path], dest: Path) -> None:
    """Refuses an export of ``run`` whose replaced folders (``dest`` or its policies' folders)
    are ``run``, lie inside it, or hold it: replacing them would delete the run being
    exported. Paths are compared resolved, so links and ``..`` are seen through; ``--force``
    never overrides this."""
    source = run.resolve()
    for target in (t.resolve() for t in replaced):
        if target == source or target.is_relative_to(source):
            raise CheckpointError(f"{dest} is the run {run} it exports or lies inside it; "
                                  "export to a folder outside the run")
        if source.is_relative_to(target):
            raise CheckpointError(f"exporting to {dest} would replace {target}, which holds "
                                  f"the run {run} it exports")


def is_pair_export(path: Path) -> bool:
    """Whether ``path`` holds only what ``export_pair`` writes: ``commander/`` and
    ``stroker/`` exports (``ddhrl.core.checkpoint.is_actor_dir``)."""
    entries = list(path.iterdir())
    return bool(entries) and all(e.name in (COMMANDER, STROKER) and is_actor_dir(e)
                                 for e in entries)


def export_pair(ckpt: str | Path, dest: str | Path, force: bool = False) -> Path:
    """Export the Commander and Stroker of run ``ckpt`` into ``dest/commander``, ``/stroker``.
    ``dest`` must be absent, empty or an earlier pair export unless ``force``, and apart from
    the run (``check_apart``)."""
    ckpt, dest = resolve_checkpoint(ckpt), Path(dest)
    targets = [dest / COMMANDER, dest / STROKER]
    check_apart(ckpt, targets, dest)
    refusal = replace_refusal(dest, is_pair_export, force, FORCE_HINT)
    refusal = refusal or next(filter(None, (replace_refusal(t, is_actor_dir, force, FORCE_HINT)
                                            for t in targets)), None)
    if refusal:
        raise CheckpointError(refusal)
    commander, stroker = load_pair(ckpt)
    export_policy(commander, targets[0], force)
    export_policy(stroker, targets[1], force)
    return dest


def export_run(run_dir: str | Path, dest: str | Path, force: bool = False) -> Path:
    """Export one trainer's run directory (``<out>/commander`` or ``<out>/stroker``, told apart
    by its name as the trainers write them) into ``dest``: what a Commander-only experiment, such
    as an ablation row, keeps of a run. ``dest`` as for ``export_pair``, one policy's."""
    run_dir, dest = Path(run_dir), Path(dest)
    loaders = {COMMANDER: load_commander, STROKER: load_stroker}
    if run_dir.name not in loaders:
        raise CheckpointError(f"{run_dir} is neither a pair (commander/ and stroker/) nor a "
                              f"trainer's run directory (named {COMMANDER} or {STROKER})")
    check_apart(run_dir, [dest], dest)
    refusal = replace_refusal(dest, is_actor_dir, force, FORCE_HINT)
    if refusal:
        raise CheckpointError(refusal)
    return export_policy(loaders[run_dir.name](run_dir), dest, force)


def load_commander(run_dir: str | Path) -> Policy:
    """The Commander saved in ``run_dir`` (e.g. ``runs/paper/commander``)."""
    run_dir = Path(run_dir)
    config = read_config(run_dir, CommanderTrainConfig, COMMANDER)
    networks, abstract = _build_networks(run_dir, lambda: commander_networks(config))
    return Policy(config, networks, _restore_actor(run_dir, config, abstract))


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
    """``env_config`` naming a scene file present here (``scene_file``), relative to
    ``XML_DIR`` where the file lies there: an absolute path saved on another machine becomes
    this checkout's file of its name, so an export of the run loads anywhere. None (the arm's
    own scene) stays None."""
    if env_config.xml_path is None:
        return env_config
    try:
        found = scene_file(env_config.xml_path)
    except FileNotFoundError as error:
        raise CheckpointError(f"env.xml_path: {error}") from error
    local = found.resolve().is_relative_to(XML_DIR.resolve())
    xml_path = str(found.resolve().relative_to(XML_DIR.resolve()) if local else found)
    return dataclasses.replace(env_config, xml_path=xml_path)


def check_robot(env_config: StrokerConfig) -> None:
    """The scene is the arm the config names (``env.robot``): its joints, servos and pen as its
    spec names them (``ddhrl.stroker.robot``), and the pen tip where the arm's own scene puts it
    at the arm's central initial pose."""
    where = f"env.xml_path: Stroker scene {env_config.scene_path.name!r}"
    try:
        model = load_mj_model(env_config)
    except (OSError, ValueError, TypeError, OverflowError) as error:
        # MuJoCo raises ValueError for XML errors, its bindings the others for options
        raise CheckpointError(f"{where} cannot be loaded: {_first_line(error)}") from error
    try:
        own = robot.get(env_config.robot)
        robot.of(env_config)
    except ValueError as error:
        raise CheckpointError(f"env.robot {env_config.robot!r}: {error}") from error
    q = own.initial_poses[arms.CENTRE_POSE]
    off = float(np.linalg.norm(_tip(model, own.arm, q) - _tip(own.model, own.arm, q)))
    if off > ROBOT_TIP_TOLERANCE:
        raise CheckpointError(
            f"{where} is not the {own.arm.title} its spec models (ddhrl.stroker.arms): its pen "
            f"tip is {1000 * off:.1f} mm from where {own.arm.scene} puts it"
        )


def _tip(model: mujoco.MjModel, arm: arms.Arm, q: np.ndarray) -> np.ndarray:
    """The pen-tip site of ``model`` at joint angles ``q``, the pen relaxed."""
    data = mujoco.MjData(model)
    data.qpos[: arm.joint_count] = q
    mujoco.mj_kinematics(model, data)
    return data.site(arm.tip_site).xpos.copy()


def load_stroker(run_dir: str | Path) -> Policy:
    """The Stroker saved in ``run_dir`` (e.g. ``runs/paper/stroker``); ``config.env`` points at
    a scene file present here (see ``resolve_scene``)."""
    run_dir = Path(run_dir)
    saved = read_config(run_dir, StrokerTrainConfig, STROKER)
    try:
        config = dataclasses.replace(saved, env=resolve_scene(saved.env))
        check_robot(config.env)
    except CheckpointError as error:
        raise CheckpointError(f"{run_dir / CONFIG_FILE}: {error}") from error
    networks, abstract = _build_networks(run_dir, lambda: make_networks(
        (config.env.observation_size,), config.env.action_size, saved.sac,
        action_head=stroker_networks.action_head(config.env)))
    return Policy(config, networks, _restore_actor(run_dir, saved, abstract))


def resolve_checkpoint(ckpt: str | Path) -> Path:
    """``ckpt`` as a path; a bare name with no such folder here names a pair shipped beside
    ``PRETRAINED`` (``pretrained`` itself, ``ego``: ``EGO``, ``paper``: ``PAPER``, ``scratch``)."""
    path = Path(ckpt)
    if path.exists() or len(path.parts) != 1:
        return path
    shipped = PRETRAINED if path.name == "pretrained" else PRETRAINED.parent / path.name
    if shipped.is_dir():
        return shipped
    if path.name == "pretrained":
        raise CheckpointError(f"no pretrained models shipped at {PRETRAINED}")
    return path


def stroker_dir(ckpt: Path, robot: str | None = None) -> Path:
    """The folder of pair ``ckpt``'s Stroker for arm ``robot`` (``ddhrl.stroker.arms``):
    ``ckpt/stroker`` where ``robot`` is None or the arm it drives, else ``ckpt/stroker_<robot>``
    (a pair ships one Stroker an arm beside its Commander), else the folder that
    ``ckpt/strokers.json`` names for the arm (``STROKERS_FILE``: a Stroker another pair ships,
    used as it is, not copied); ``CheckpointError`` where there is none, naming the shipped
    pairs that have one."""
    default = ckpt / STROKER
    if robot is None:
        return default
    arms.get(robot)  # ValueError for an arm that does not exist
    found = _find_stroker(ckpt, robot)
    if found is None:
        shipped = [pair.name for pair in shipped_pairs() if _find_stroker(pair, robot)]
        where = (f"--ckpt {' or '.join(shipped)} ships one" if shipped
                 else "no shipped pair has one")
        raise CheckpointError(f"{ckpt} has no {robot} Stroker (it would be {STROKER}_{robot}/, "
                              f"a {STROKER}/ trained with --robot {robot} or a {robot} entry in "
                              f"{STROKERS_FILE}); {where}")
    return found


def _find_stroker(ckpt: Path, robot: str) -> Path | None:
    """``stroker_dir``'s folder, None where the pair has no Stroker of ``robot``."""
    default = ckpt / STROKER
    if (default / CONFIG_FILE).is_file() and read_config(
            default, StrokerTrainConfig, STROKER).env.robot == robot:
        return default
    own = ckpt / f"{STROKER}_{robot}"
    if own.is_dir():
        return own
    return referenced_strokers(ckpt).get(robot)


def referenced_strokers(ckpt: Path) -> dict[str, Path]:
    """The Strokers ``ckpt/strokers.json`` names by arm (none where the file is absent): a JSON
    object of arm names and folders relative to ``ckpt``, each a Stroker run or export
    present here; ``CheckpointError`` for a file that is not that."""
    path = ckpt / STROKERS_FILE
    if not path.is_file():
        return {}
    try:
        entries = json.loads(path.read_text())
    except (OSError, ValueError, RecursionError) as error:
        raise CheckpointError(f"cannot read {path}: {_first_line(error)}") from error
    if not isinstance(entries, dict):
        raise CheckpointError(f"{path}: not an object of arm names and Stroker folders")
    found = {}
    for name, folder in entries.items():
        if name not in arms.ARMS:
            raise CheckpointError(f"{path}: {name!r} is not an arm "
                                  f"(one of {', '.join(arms.ARMS)})")
        if not isinstance(folder, str) or Path(folder).is_absolute():
            raise CheckpointError(f"{path}: {name}: {folder!r} is not a folder relative to "
                                  f"{ckpt}")
        target = Path(os.path.normpath(ckpt / folder))
        if not (target / CONFIG_FILE).is_file():
            raise CheckpointError(f"{path}: {name}: no Stroker at {target}")
        found[name] = target
    return found


def shipped_pairs() -> list[Path]:
    """The pairs shipped beside ``PRETRAINED`` (each a folder holding ``commander/``)."""
    root = PRETRAINED.parent
    return sorted(p for p in root.iterdir() if (p / COMMANDER).is_dir()) if root.is_dir() else []


def load_pair(ckpt: str | Path, robot: str | None = None) -> Pair:
    """The Commander from ``ckpt/commander`` and the Stroker of arm ``robot`` (``stroker_dir``;
    None: ``ckpt/stroker``, whichever arm it drives), both on
    ``ddhrl.core.geometry.GEOMETRY`` (``ckpt = "pretrained"``: the shipped models, see
    ``resolve_checkpoint``)."""
    ckpt = resolve_checkpoint(ckpt)
    if not ckpt.is_dir():
        raise CheckpointError(f"no checkpoint directory at {ckpt}")
    where = stroker_dir(ckpt, robot)
    commander = load_commander(ckpt / COMMANDER)  # first, as before arms: its errors come first
    stroker = load_stroker(where)
    if robot is not None and stroker.config.env.robot != robot:
        raise CheckpointError(f"{where / CONFIG_FILE}: env.robot is "
                              f"{stroker.config.env.robot!r}, not {robot!r}")
    return Pair(commander, stroker)
