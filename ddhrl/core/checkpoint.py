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
``CheckpointError`` with a one-line message. A saved config that lacks a field added since is
read with the field's default there (``check_config``), but nowhere else (``from_jsonable``).

``write_actor`` writes the small folder deployment loads (config and actor parameters); it
replaces only an absent, empty or earlier such folder unless forced.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import re
import shutil
import sys
import tempfile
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
ABOUT_FILE = "about.json"
ACTOR_DIR_FILES = frozenset({CONFIG_FILE, ACTOR_FILE, ABOUT_FILE})
"""All that a folder ``write_actor`` wrote holds (``ABOUT_FILE`` only when given ``extra``)."""
CORRUPT_DIR = "corrupt"
"""Where ``Checkpointer.restore_newest`` moves unreadable steps (out of orbax's sight)."""


def is_actor_dir(path: str | Path) -> bool:
    """Whether ``path`` is a folder as ``write_actor`` leaves it: ``CONFIG_FILE`` and
    ``ACTOR_FILE``, perhaps ``ABOUT_FILE``, nothing else; replacing it loses only an actor
    that can be written again."""
    path = Path(path)
    if path.is_symlink() or not path.is_dir():
        return False
    entries = list(path.iterdir())
    names = {entry.name for entry in entries}
    plain = all(entry.is_file() and not entry.is_symlink() for entry in entries)
    return plain and {CONFIG_FILE, ACTOR_FILE} <= names <= ACTOR_DIR_FILES


def replace_refusal(dest: Path, replaceable, force: bool = False, hint: str = "") -> str | None:
    """Why ``dest`` must not be replaced by a folder, or ``None``: it is not a folder (always
    refused: a user's file is never what a folder is written over), or it holds something
    for which ``replaceable(dest)`` is false (refused unless ``force``; ``hint`` says how to
    force it). Absent and empty folders may be replaced."""
    if not (dest.exists() or dest.is_symlink()):
        return None
    if not dest.is_dir():
        return f"{dest} exists and is not a folder"
    # What an export writes is listed last: the user's own files are what to name.
    names = sorted((entry.name in ACTOR_DIR_FILES, entry.name) for entry in dest.iterdir())
    entries = [_shown_name(name) for _, name in names]
    if not entries or force or replaceable(dest):
        return None
    listed = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
    return f"{dest} is not empty and not an earlier export (it holds {listed}){hint}"


def _shown_name(name: str) -> str:
    return name if name.isprintable() else repr(name)


def write_actor(dest: str | Path, config: Any, actor_params: Any,
                extra: Mapping[str, Any] | None = None, *, force: bool = False) -> Path:
    """``dest/config.json`` and ``dest/ACTOR_FILE`` (all that deployment loads), plus
    ``extra`` as ``dest/ABOUT_FILE``. ``dest`` is replaced whole: it must be absent, empty or
    an earlier actor (``is_actor_dir``), or ``force`` given, and never a file, so that no
    user's files are deleted. Written in a fresh folder beside ``dest`` and renamed into place:
    a crash never leaves a half-written actor in ``dest``, and a failure leaves nothing
    behind. Refusals and write failures raise ``CheckpointError``."""
    dest = Path(dest)
    try:
        refusal = replace_refusal(dest, is_actor_dir, force)
    except OSError as error:
        raise CheckpointError(f"cannot write {dest}: {_os_reason(error)}") from error
    if refusal:
        raise CheckpointError(refusal)
    params = jax.tree.map(np.asarray, jax.device_get(actor_params))
    files = {
        CONFIG_FILE: json.dumps(to_jsonable(config), indent=2).encode(),
        ACTOR_FILE: serialization.msgpack_serialize(serialization.to_state_dict(params)),
    }
    if extra is not None:
        files[ABOUT_FILE] = json.dumps(dict(extra), indent=2).encode()
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
        _swap_in(dest, files)
    except OSError as error:
        raise CheckpointError(f"cannot write {dest}: {_os_reason(error)}") from error
    return dest


def _swap_in(dest: Path, files: Mapping[str, bytes]) -> None:
    """``dest`` replaced by a folder of ``files``. The staging folder is this call's own
    (``mkdtemp``: no one else's folder of a guessed name is ever deleted), and is removed
    whatever happens; a failed rename puts the earlier ``dest`` back."""
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    try:
        new, old = staging / "new", staging / "old"
        new.mkdir()
        for name, data in files.items():
            (new / name).write_bytes(data)
        if dest.exists() or dest.is_symlink():
            dest.rename(old)  # a symbolic link is moved itself, its target left alone
        try:
            new.rename(dest)
        except OSError:
            if os.path.lexists(old):
                old.rename(dest)
            raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def _os_reason(error: OSError) -> str:
    return error.strerror or str(error).splitlines()[0]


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


def from_jsonable(cls: type, data: Any, path: str = "", *, fill_defaults: bool = False) -> Any:
    """Inverse of ``to_jsonable`` for a (nested) dataclass ``cls``: dicts become the dataclasses
    their fields are annotated with, and every value must be of its field's type
    (``from_json_value``). Every field must be present: a field absent from a saved config
    would take today's default, which its run may never have had; ``fill_defaults`` lets
    absent fields take their defaults where that is safe (``Checkpointer.check_config``), and a
    dataclass's ``LEGACY_VALUES`` (field -> value) say what a field added since meant to every
    run saved before it.
    Unknown or missing fields, values of the wrong type and the dataclasses' own validation
    raise ``ValueError`` naming the field by its dotted path (``path`` is ``cls``'s own)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"{path or cls.__name__}: expected a JSON object, got {_shown(data)}")
    fields = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(_shown_name(str(key)) for key in set(data) - set(fields))
    if unknown:
        raise ValueError(f"unknown field(s) {_listed([_dotted(path, k) for k in unknown])}")
    hints = typing.get_type_hints(cls)
    values = {name: from_json_value(hints[name], data[name], _dotted(path, name), strict=True,
                                    fill_defaults=fill_defaults)
              for name in fields if name in data}
    # A field added after runs were saved may say what every run saved before it meant.
    legacy = getattr(cls, "LEGACY_VALUES", {})
    values |= {name: legacy[name] for name in fields if name not in data and name in legacy}
    missing = [_dotted(path, name) for name in fields if name not in values]
    if missing and not fill_defaults:
        raise ValueError(f"lacks field{'s' if len(missing) > 1 else ''} {_listed(missing)}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as error:
        raise ValueError(_named_fields(cls, path, str(error))) from None


def from_json_value(annotation: Any, value: Any, path: str = "", *, strict: bool = False,
                    fill_defaults: bool = False) -> Any:
    """A JSON value as the type ``annotation`` names: a dataclass (``from_jsonable``, always
    strict), a tuple (fixed length or ``...``) or list, an optional or other union, a
    ``Literal``, or a scalar. ``strict`` also checks the value's type: ``int`` (not a bool),
    ``float`` (an int too, made a float; finite, as JSON has no NaN), ``str``, ``bool``,
    ``None`` only where the annotation allows it; ``Any`` takes anything. A value of another
    type then raises ``ValueError`` naming ``path``, the value's dotted field, e.g.
    "sac.hidden[0]: expected int, got 128.0". Without ``strict`` a mismatched value is returned
    as it is, for callers that check and word it themselves (``ddhrl.sac.driver.override``)."""
    if annotation is Any:
        return value
    if dataclasses.is_dataclass(annotation):
        return from_jsonable(annotation, value, path, fill_defaults=fill_defaults)
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    options = dict(strict=strict, fill_defaults=fill_defaults)
    if origin in (typing.Union, types.UnionType):
        return _from_union(annotation, args, value, path, options)
    if origin in (tuple, list) or annotation in (tuple, list):
        return _from_sequence(annotation, origin or annotation, args, value, path, options)
    if not strict:
        return value
    if origin is typing.Literal:
        if not any(type(value) is type(a) and value == a for a in args):
            raise _wrong(path, _type_name(annotation), value)
        return value
    if annotation in _SCALARS:
        return _from_scalar(annotation, value, path)
    if isinstance(annotation, type) and not isinstance(value, annotation):
        raise _wrong(path, _type_name(annotation), value)
    return value


_SCALARS = (int, float, str, bool, type(None))


def _from_scalar(annotation: type, value: Any, path: str) -> Any:
    if annotation is float and isinstance(value, int | float) and not isinstance(value, bool):
        try:
            number = float(value)
        except OverflowError:  # an integer beyond any float
            number = math.inf
        if not math.isfinite(number):
            raise _wrong(path, "a finite float", value)
        return number
    bool_for_number = isinstance(value, bool) and annotation is not bool
    if not isinstance(value, annotation) or bool_for_number:
        raise _wrong(path, _type_name(annotation), value)
    return value


def _from_union(annotation: Any, args: tuple, value: Any, path: str, options: dict) -> Any:
    if value is None and type(None) in args:
        return None
    choices = [a for a in args if a is not type(None)]
    refused = None
    for choice in choices:
        try:
            return from_json_value(choice, value, path, **options)
        except ValueError as error:
            refused = error
    # An object or list for the one container an optional holds: what is wrong is inside it.
    only = choices[0] if len(choices) == 1 else None
    container = dataclasses.is_dataclass(only) or typing.get_origin(only) in (tuple, list)
    if refused is not None and container and isinstance(value, Mapping | list):
        raise refused
    raise _wrong(path, _type_name(annotation), value)


def _from_sequence(annotation: Any, origin: type, args: tuple, value: Any, path: str,
                   options: dict) -> Any:
    if not isinstance(value, list | tuple):
        if options["strict"]:
            raise _wrong(path, _type_name(annotation), value)
        return value
    if origin is tuple and args and args[-1] is not Ellipsis:
        if len(args) != len(value) and options["strict"]:
            raise _wrong(path, _type_name(annotation), value)
        items = args if len(args) == len(value) else [Any] * len(value)
    else:
        items = [args[0] if args else Any] * len(value)
    converted = [from_json_value(a, v, f"{path}[{i}]", **options)
                 for i, (a, v) in enumerate(zip(items, value, strict=True))]
    return converted if origin is list else tuple(converted)


def _type_name(annotation: Any) -> str:
    """``annotation`` as a message names it: "int", "a list of int", "float or null"."""
    if annotation is type(None):
        return "null"
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in args)
    if origin is typing.Literal:
        return f"one of {', '.join(map(_shown, args))}"
    if origin in (tuple, list):
        if args and args[-1] is not Ellipsis and origin is tuple:
            return f"a list of {len(args)} items"
        return f"a list of {_type_name(args[0])}" if args else "a list"
    if dataclasses.is_dataclass(annotation):
        return "a JSON object"
    return getattr(annotation, "__name__", str(annotation))


def _wrong(path: str, expected: str, value: Any) -> ValueError:
    return ValueError(f"{path + ': ' if path else ''}expected {expected}, got {_shown(value)}")


def _shown(value: Any) -> str:
    """``value`` as one short line of JSON (``repr`` for what JSON cannot write)."""
    try:
        text = json.dumps(value, allow_nan=True)
    except (TypeError, ValueError):
        text = repr(value)
    text = text.replace("\n", "\\n")
    return text if len(text) <= 60 else text[:57] + "..."


def _dotted(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _listed(names: Sequence[str]) -> str:
    return ", ".join(names[:3]) + (", ..." if len(names) > 3 else "")


def _named_fields(cls: type, path: str, message: str) -> str:
    """A message of ``cls``'s own validation with its fields named by their dotted paths: the
    validation names them "Class.field", or begins with a bare field name; anything else is
    prefixed with ``path``. One line."""
    message = " ".join(message.split("\n"))
    prefix = f"{path}." if path else ""
    message = message.replace(f"{cls.__name__}.", prefix)
    head = re.match(r"[A-Za-z_]\w*", message)
    names = {f.name for f in dataclasses.fields(cls)}
    if path and not message.startswith(prefix):
        message = (prefix + message if head and head.group() in names
                   else f"{path}: {message}")
    return message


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
    whose failure nobody retrieved ("Task ..." or "Future exception was never retrieved": a
    TensorStore error of the same step). Those, and only those, are dropped."""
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
    abandoned = (str(record.msg).startswith(("Task exception was never retrieved",
                                             "Future exception was never retrieved"))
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
            # A run saved before a field existed ran with the field's default. Unlike
            # deployment, filling it in cannot go unnoticed: the filled config is compared
            # with this run's complete one, so a run that sets the field otherwise is refused.
            try:
                saved = to_jsonable(from_jsonable(self._config_type, saved, fill_defaults=True))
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
