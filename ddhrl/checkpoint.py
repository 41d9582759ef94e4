"""Checkpoints of whole training states with orbax, shared by every trainer.

A checkpoint directory holds ``config.json`` (the run's config, written atomically) and
one orbax step directory per saved step, each with named items (pytrees of arrays: e.g.
``state`` = params + optimiser states + alpha + step + RNG, ``replay`` = the buffer).
Orbax writes every step to a temporary directory and renames it when complete, so a crash
mid-save never leaves a half checkpoint that looks valid; only the last ``keep`` steps are
kept. Saves are synchronous: the next jitted chunk may donate (overwrite) the saved arrays.

Restoring checks, before reading any array, that the saved config equals the run's config
(except ``mutable`` fields, e.g. a longer ``num_timesteps`` to extend a run) and that every
item's tree, shapes and dtypes equal the target's; any mismatch or unreadable file raises
``CheckpointError`` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import shutil
import sys
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from flax import serialization

CONFIG_FILE = "config.json"
ACTOR_FILE = "actor.msgpack"
CORRUPT_DIR = "corrupt"
"""Where ``Checkpointer.restore_newest`` moves unreadable steps (out of orbax's sight)."""


def write_actor(dest: str | Path, config: Any, actor_params: Any,
                extra: Mapping[str, Any] | None = None) -> Path:
    """``dest/config.json`` and ``dest/ACTOR_FILE`` (all that deployment loads), plus
    ``extra`` as ``dest/about.json``; written beside ``dest`` and renamed into place, so a crash
    never leaves a half-written actor in ``dest``."""
    dest = Path(dest)
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / CONFIG_FILE).write_text(json.dumps(to_jsonable(config), indent=2))
    params = jax.tree.map(np.asarray, jax.device_get(actor_params))
    (tmp / ACTOR_FILE).write_bytes(serialization.msgpack_serialize(
        serialization.to_state_dict(params)))
    if extra is not None:
        (tmp / "about.json").write_text(json.dumps(dict(extra), indent=2))
    old = dest.with_name(f".{dest.name}.old")
    shutil.rmtree(old, ignore_errors=True)
    if dest.exists():
        dest.rename(old)
    tmp.rename(dest)
    shutil.rmtree(old, ignore_errors=True)
    return dest


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, or does not match the run."""


class UnreadableCheckpoint(CheckpointError):
    """A saved step whose files cannot be read (truncated, corrupt): an older one may be."""


def to_jsonable(config: Any) -> Any:
    """Dataclasses (nested in mappings/sequences too) -> plain JSON values."""
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return to_jsonable(dataclasses.asdict(config))
    if isinstance(config, Mapping):
        return {str(k): to_jsonable(v) for k, v in config.items()}
    if isinstance(config, list | tuple):
        return [to_jsonable(v) for v in config]
    return config


def from_jsonable(cls: type, data: Any) -> Any:
    """Inverse of ``to_jsonable`` for a (nested) dataclass ``cls``: dicts become the dataclasses
    their fields are annotated with, lists become tuples. Fields absent from ``data`` take their
    defaults; unknown keys, or a non-dict where a dataclass is expected, raise ``ValueError``
    (and the dataclass's own validation may raise too)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{cls.__name__}: expected a JSON object, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown field(s) {', '.join(unknown)}")
    hints = typing.get_type_hints(cls)
    return cls(**{name: from_json_value(hints[name], value) for name, value in data.items()})


def from_json_value(annotation: Any, value: Any) -> Any:
    """A JSON value as the type ``annotation`` names (dataclasses, tuples, optionals)."""
    if value is None:
        return None
    if dataclasses.is_dataclass(annotation):
        return from_jsonable(annotation, value)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):  # e.g. `Config | None`, `float | None`
        for option in args:
            if dataclasses.is_dataclass(option) and isinstance(value, Mapping):
                return from_jsonable(option, value)
        others = [a for a in args if a is not type(None)]
        return from_json_value(others[0] if len(others) == 1 else Any, value)
    if isinstance(value, list):
        if origin is tuple and args and args[-1] is not Ellipsis and len(args) == len(value):
            return tuple(from_json_value(a, v) for a, v in zip(args, value, strict=True))
        item = args[0] if origin in (tuple, list) and args else Any
        items = [from_json_value(item, v) for v in value]
        return items if origin is list else tuple(items)
    return value


def _flatten_dict(tree: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(tree, dict):
        return {prefix: tree}
    out: dict[str, Any] = {}
    for key, value in tree.items():
        out |= _flatten_dict(value, f"{prefix}.{key}" if prefix else str(key))
    return out


def config_differences(saved: Any, current: Any, mutable: Sequence[str] = ()) -> list[str]:
    """'key: saved != current' for every differing leaf; leaves named in ``mutable`` (by
    dotted path, e.g. "sac.num_timesteps", or by last name, e.g. "num_timesteps") may differ."""
    saved_flat, current_flat = _flatten_dict(saved), _flatten_dict(current)
    diffs = []
    for key in sorted(set(saved_flat) | set(current_flat)):
        if key in mutable or key.rsplit(".", 1)[-1] in mutable:
            continue
        a, b = saved_flat.get(key, "<absent>"), current_flat.get(key, "<absent>")
        if a != b:
            diffs.append(f"{key}: {a!r} != {b!r}")
    return diffs


def _path_name(path) -> str:
    parts = []
    for entry in path:
        for attr in ("name", "key", "idx"):
            if hasattr(entry, attr):
                parts.append(str(getattr(entry, attr)))
                break
    return ".".join(parts)


def _leaf_specs(tree: Any) -> dict[str, tuple[tuple[int, ...], str]]:
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {_path_name(p): (tuple(x.shape), str(x.dtype)) for p, x in leaves}


def _metadata_specs(metadata: Any) -> dict[str, tuple[tuple[int, ...], str]]:
    tree = getattr(metadata, "tree", metadata)
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {_path_name(p): (tuple(m.shape), str(m.dtype)) for p, m in leaves}


def _without_empty(tree: Any) -> Any:
    """``tree`` with zero-size leaves (e.g. MJX's ``act`` in a model without activations) made
    ``None``: orbax cannot store them, and they carry nothing to restore."""
    return jax.tree.map(lambda x: None if math.prod(x.shape) == 0 else x, tree)


def _with_empty(restored: Any, target: Any) -> Any:
    """Inverse of ``_without_empty``: ``target``'s zero-size leaves rebuilt into ``restored``."""
    leaves, treedef = jax.tree.flatten(target)
    kept = iter(jax.tree.leaves(restored))

    def empty(x):
        zeros = jnp.zeros(x.shape, x.dtype)
        sharding = getattr(x, "sharding", None)
        return zeros if sharding is None else jax.device_put(zeros, sharding)

    return treedef.unflatten([empty(x) if math.prod(x.shape) == 0 else next(kept) for x in leaves])


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    # TensorStore appends its whole JSON spec to the message: the cause comes before it.
    first = (text[0] if text else "").split(" [tensorstore_spec=")[0]
    return f"{type(error).__name__}: {first}"


def _drop_late_read_callbacks() -> None:
    """Orbax runs a read's TensorStore operations in an event loop of its own and closes it at
    the first failure (an unreadable checkpoint); the operations still in flight then finish on
    TensorStore's threads, and each callback into the closed loop would print a traceback
    ("Event loop is closed") over the one-line error, as would asyncio for each abandoned read
    whose failure nobody retrieved ("Task exception was never retrieved": a TensorStore error
    of the same step). Those, and only those, are dropped."""
    previous = sys.unraisablehook
    if getattr(previous, "drops_late_read_callbacks", False):
        return

    def hook(unraisable):
        error = unraisable.exc_value
        if not (isinstance(error, RuntimeError) and str(error) == "Event loop is closed"):
            previous(unraisable)

    hook.drops_late_read_callbacks = True
    sys.unraisablehook = hook
    logging.getLogger("asyncio").addFilter(_keep_unless_abandoned_read)


def _keep_unless_abandoned_read(record: logging.LogRecord) -> bool:
    error = record.exc_info[1] if record.exc_info else None
    abandoned = (str(record.msg).startswith("Task exception was never retrieved")
                 and error is not None and "tensorstore_spec" in str(error))
    return not abandoned


def _unreadable(where: str, error: BaseException) -> UnreadableCheckpoint:
    return UnreadableCheckpoint(f"cannot read {where}: {_first_line(error)}")


class Checkpointer:
    """Saves/restores named pytrees every ``save_every`` steps, keeping the last ``keep``.

    ``save_every`` counts the caller's steps (env steps for the SAC runner, which calls
    ``save`` after every chunk); the default 1 saves at every call.

    ``config`` (a dataclass, or a mapping of them) is what the run must match on restore;
    ``items`` names the pytrees a checkpoint may hold (each saved with orbax's standard
    handler).
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        config: Any,
        *,
        save_every: int = 1,
        items: Sequence[str] = ("state", "replay"),
        keep: int = 3,
        mutable: Sequence[str] = ("num_timesteps",),
    ):
        if save_every < 1 or keep < 1:
            raise ValueError(f"save_every and keep must be >= 1, got {save_every}, {keep}")
        self.directory = Path(directory).resolve()
        self.config = to_jsonable(config)
        is_dataclass = dataclasses.is_dataclass(config) and not isinstance(config, type)
        self._config_type = type(config) if is_dataclass else None
        self.save_every = save_every
        self.mutable = tuple(mutable)
        self.items = tuple(items)
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep,
            create=True,
            enable_async_checkpointing=False,
            cleanup_tmp_directories=True,
        )
        try:
            self._manager = ocp.CheckpointManager(
                self.directory,
                options=options,
                item_handlers={name: ocp.StandardCheckpointHandler() for name in self.items},
            )
        except Exception as error:  # orbax raises many types; the user needs one line
            raise CheckpointError(f"cannot open checkpoint directory {self.directory}: "
                                  f"{_first_line(error)}") from error
        self._last_saved = self._manager.latest_step()

    def latest_step(self) -> int | None:
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self._manager.all_steps())

    def check_config(self) -> None:
        """Raises ``CheckpointError`` unless the saved ``config.json`` equals the run's config
        (``mutable`` fields aside); callers check it before writing anything into the run."""
        path = self.directory / CONFIG_FILE
        try:
            saved = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as error:
            raise CheckpointError(f"cannot read {path}: {_first_line(error)}") from error
        if self._config_type is not None:
            # A run saved before a field existed ran with the field's default.
            try:
                saved = to_jsonable(from_jsonable(self._config_type, saved))
            except (ValueError, TypeError) as error:
                raise CheckpointError(
                    f"checkpoint config in {path} does not fit this run: {_first_line(error)}"
                ) from error
        diffs = config_differences(saved, self.config, self.mutable)
        if diffs:
            shown = "; ".join(diffs[:3]) + ("; ..." if len(diffs) > 3 else "")
            raise CheckpointError(f"checkpoint config in {path} differs from this run: {shown}")

    def _write_config(self) -> None:
        path = self.directory / CONFIG_FILE
        if path.exists():
            self.check_config()
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.config, indent=2, sort_keys=True))
        os.replace(tmp, path)

    def save(self, step: int, items: Mapping[str, Any], force: bool = False) -> bool:
        """Saves ``items`` at ``step`` if ``save_every`` steps passed since the last save
        (or ``force``); returns whether it saved."""
        last = self._last_saved or 0
        if not force and step - last < self.save_every:
            return False
        if step == self._last_saved:
            return False
        unknown = sorted(set(items) - set(self.items))
        if unknown:
            raise ValueError(
                f"unknown checkpoint item(s) {', '.join(unknown)}; known: {self.items}"
            )
        self._write_config()
        args = ocp.args.Composite(
            **{name: ocp.args.StandardSave(_without_empty(tree)) for name, tree in items.items()}
        )
        self._manager.save(step, args=args, force=True)
        self._last_saved = step
        return True

    def restore(
        self,
        targets: Mapping[str, Any],
        step: int | None = None,
        optional: Sequence[str] = (),
    ) -> dict[str, Any]:
        """Restores the items named in ``targets`` (pytrees of arrays or ShapeDtypeStructs,
        with shardings to restore onto) from ``step`` (default: latest). Items in
        ``optional`` that the checkpoint lacks are left out of the result."""
        step, where, metadata = self._open_step(step)
        present = {name for name in targets if metadata.get(name) is not None}
        missing = sorted(set(targets) - present - set(optional))
        if missing:
            raise CheckpointError(f"{where} lacks item(s) {', '.join(missing)}")
        stored = {name: _without_empty(targets[name]) for name in sorted(present)}
        for name, tree in stored.items():
            self._check_item(where, name, _metadata_specs(metadata[name]), _leaf_specs(tree))
        args = ocp.args.Composite(
            **{name: ocp.args.StandardRestore(tree) for name, tree in stored.items()}
        )
        try:
            restored = self._manager.restore(step, args=args)
        except Exception as error:
            raise _unreadable(where, error) from error
        return {name: _with_empty(restored[name], targets[name]) for name in sorted(present)}

    def restore_subtree(self, item: str, path: Sequence[str], step: int | None = None) -> Any:
        """The subtree at ``path`` (keys, e.g. ``("learner", "actor_params")``) of ``item`` as
        saved at ``step`` (default latest), on the default device, without knowing the rest
        of the item's structure (e.g. the env state a simulator left in a training state)."""
        step, where, metadata = self._open_step(step)
        tree = getattr(metadata[item], "tree", None)
        node = tree
        for key in path:  # before reading any array: the path must exist
            if not isinstance(node, Mapping) or key not in node:
                raise CheckpointError(f"{where}: item '{item}' has no {'.'.join(path)}")
            node = node[key]
        # The whole item as saved (its structure from its metadata), then the subtree.
        device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
        target = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=device),
                              tree)
        args = ocp.args.Composite(**{item: ocp.args.StandardRestore(target)})
        try:
            restored = self._manager.restore(step, args=args)[item]
        except Exception as error:
            raise _unreadable(where, error) from error
        for key in path:
            restored = restored[key]
        return restored

    def _open_step(self, step: int | None) -> tuple[int, str, Any]:
        """``(step, where, item metadata)`` of ``step`` (default latest), its config checked."""
        step = self.latest_step() if step is None else step
        if step is None or step not in self.all_steps():
            raise CheckpointError(f"no checkpoint at step {step} in {self.directory}")
        self.check_config()
        where = f"checkpoint step {step} in {self.directory}"
        _drop_late_read_callbacks()  # every read of a step starts here
        try:
            return step, where, self._manager.item_metadata(step)
        except Exception as error:
            raise _unreadable(where, error) from error

    def restore_newest(
        self, targets: Mapping[str, Any], optional: Sequence[str] = ()
    ) -> tuple[int, dict[str, Any]]:
        """``(step, items)`` of the newest readable checkpoint (see ``restore``). An unreadable
        step is moved into ``corrupt/`` beside the steps, with a warning on stderr, and the one
        before it is tried; a config or structure mismatch is an error at once."""
        unreadable = []
        for step in sorted(self.all_steps(), reverse=True):
            try:
                return step, self.restore(targets, step, optional)
            except UnreadableCheckpoint as error:
                aside = self.directory / CORRUPT_DIR / str(step)
                aside.parent.mkdir(exist_ok=True)
                shutil.rmtree(aside, ignore_errors=True)
                (self.directory / str(step)).rename(aside)
                self._manager.reload()
                unreadable.append(step)
                print(f"warning: {error}; moved it to {aside}, trying the checkpoint before it",
                      file=sys.stderr)
        if unreadable:
            raise CheckpointError(f"no readable checkpoint in {self.directory}: step(s) "
                                  f"{', '.join(map(str, unreadable))} unreadable, moved to "
                                  f"{self.directory / CORRUPT_DIR}")
        raise CheckpointError(f"no checkpoint in {self.directory}")

    @staticmethod
    def _check_item(where: str, name: str, saved: dict, expected: dict) -> None:
        if saved.keys() != expected.keys():
            extra = sorted(saved.keys() - expected.keys())[:3]
            lacking = sorted(expected.keys() - saved.keys())[:3]
            raise CheckpointError(
                f"{where}: item '{name}' has a different structure (unexpected {extra}, "
                f"missing {lacking})"
            )
        for key in sorted(expected):
            if saved[key] != expected[key]:
                raise CheckpointError(
                    f"{where}: item '{name}' leaf {key} is {saved[key][1]}{list(saved[key][0])}, "
                    f"this run expects {expected[key][1]}{list(expected[key][0])}"
                )

    def close(self) -> None:
        # Orbax's clean-up of temporary directories runs in the background from the start; a
        # process that exits right after (a refused run) must let it finish first.
        self._manager.wait_until_finished()
        self._manager.close()
