"""Deployment reads a run's ``config.json`` and ``actor.msgpack`` exactly or not at all.

A field the file lacks is refused, not filled with today's default (the actor was trained with
what the file says); a value of the wrong type is refused naming its dotted field; actor
parameters that the config's networks do not have, or lack, are refused naming the parameter.
Every refusal is one ``CheckpointError`` line naming the file. The fuzz suites (``fuzz``) edit
one field of a shipped config, or the bytes of its actor, and check that nothing else ever
comes out.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
import types
import typing
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest
from flax import serialization
from hypothesis import event, given
from hypothesis import strategies as st

from ddhrl.commander.config import CommanderTrainConfig
from ddhrl.core.checkpoint import (
    ACTOR_FILE,
    CONFIG_FILE,
    Checkpointer,
    CheckpointError,
    from_json_value,
    from_jsonable,
    to_jsonable,
)
from ddhrl.deploy import policy
from ddhrl.stroker.config import XML_PATH, StrokerTrainConfig, scene_file

ROOT = Path(__file__).resolve().parents[1]
KINDS = {"commander": (CommanderTrainConfig, policy.load_commander),
         "stroker": (StrokerTrainConfig, policy.load_stroker)}
NETWORK_FIELDS = {
    "sac.hidden", "sac.encoder", "sac.cnn_channels", "sac.cnn_kernels", "sac.cnn_strides",
    "env.end_point_head", "env.ego_surround", "env.kinematic_features", "env.coord_channels",
    "env.step_channel", "env.goal_linear_head",
}
"""Fields that shape the actor: a change may be refused for the parameters rather than by name."""


def _copy(kind: str, dest: Path) -> Path:
    """The shipped ``kind`` policy's config and actor in ``dest``: what a test edits."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in (CONFIG_FILE, ACTOR_FILE):
        shutil.copyfile(policy.PRETRAINED / kind / name, dest / name)
    return dest


def _saved(kind: str) -> dict:
    return json.loads((policy.PRETRAINED / kind / CONFIG_FILE).read_text())


def _edit(data: dict, dotted: str, value: Any = None, delete: bool = False) -> dict:
    data = json.loads(json.dumps(data))
    *head, last = dotted.split(".")
    node = data
    for key in head:
        node = node[key]
    if delete:
        del node[last]
    else:
        node[last] = value
    return data


def _refusal(kind: str, folder: Path, data: dict) -> str:
    (folder / CONFIG_FILE).write_text(json.dumps(data))
    with pytest.raises(CheckpointError) as error:
        KINDS[kind][1](folder)
    message = str(error.value)
    assert "\n" not in message and str(folder) in message, message
    return message


# ----------------------------------------------------------------------------- missing fields


@pytest.mark.parametrize("kind, field", [("stroker", "env.action"),
                                         ("stroker", "env.target_profile"),
                                         ("commander", "env.end_point_head"),
                                         ("commander", "sac.hidden"), ("commander", "seed")])
def test_a_config_lacking_a_field_is_refused(tmp_path, kind, field):
    folder = _copy(kind, tmp_path / kind)
    message = _refusal(kind, folder, _edit(_saved(kind), field, delete=True))
    assert message.endswith(f"{CONFIG_FILE}: lacks field {field}")


def test_from_jsonable_fills_in_defaults_only_when_asked():
    saved = _edit(_saved("stroker"), "env.action", delete=True)
    with pytest.raises(ValueError, match="^lacks field env.action$"):
        from_jsonable(StrokerTrainConfig, saved)
    assert from_jsonable(StrokerTrainConfig, saved, fill_defaults=True).env.action == "joint_delta"


def test_every_tracked_config_is_complete():
    tracked = subprocess.run(["git", "ls-files", "*config.json"], capture_output=True,
                             text=True, cwd=ROOT, check=True).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    for name in tracked:
        run = (ROOT / name).parent
        # A pair's Stroker of another arm is stroker_<arm>/ (policy.stroker_dir).
        stroker = run.name == "stroker" or run.name.startswith("stroker_")
        cls = StrokerTrainConfig if stroker else CommanderTrainConfig
        policy.read_config(run, cls, run.name)


def test_resuming_fills_a_field_added_since_but_checks_types(tmp_path):
    @dataclasses.dataclass(frozen=True)
    class Settings:
        width: int = 4
        added: bool = False

    (tmp_path / CONFIG_FILE).write_text('{"width": 4}')
    Checkpointer(tmp_path, Settings(), items=("state",)).check_config()
    (tmp_path / CONFIG_FILE).write_text('{"width": 4.0}')
    with pytest.raises(CheckpointError, match=r"does not fit this run: .*width: expected int"):
        Checkpointer(tmp_path, Settings(), items=("state",)).check_config()


# ----------------------------------------------------------------------------- actor parameters


def _actor(folder: Path) -> dict:
    return serialization.msgpack_restore((folder / ACTOR_FILE).read_bytes())


def _write_actor(folder: Path, tree: Any) -> None:
    (folder / ACTOR_FILE).write_bytes(serialization.msgpack_serialize(tree))


def test_parameters_the_networks_lack_are_refused(tmp_path):
    folder = _copy("commander", tmp_path / "commander")
    params = _actor(folder)
    # Without the end-point head the config's networks lack the head's parameters, which flax
    # would drop without a word.
    headless = _edit(_saved("commander"), "env.end_point_head", False)
    message = _refusal("commander", folder, headless)
    assert "has parameter params/head/" in message and "lack" in message
    (folder / CONFIG_FILE).write_text(json.dumps(_saved("commander")))
    extra = {"params": {**params["params"], "Extra_0": {"kernel": np.zeros(2, np.float32)}}}
    _write_actor(folder, extra)
    message = _refusal("commander", folder, _saved("commander"))
    assert "has parameter params/Extra_0/kernel" in message
    del params["params"]["MLP_0"]["dense_1"]["bias"]
    _write_actor(folder, params)
    assert "lacks parameter params/MLP_0/dense_1/bias" in _refusal("commander", folder,
                                                                    _saved("commander"))


def test_parameters_of_other_shapes_dtypes_or_values_are_refused(tmp_path):
    folder = _copy("stroker", tmp_path / "stroker")
    kernel = _actor(folder)["params"]["MLP_0"]["dense_0"]["kernel"]
    for leaf, expected in [(kernel[:-1], "is float32"), (kernel.astype(np.float64), "float64"),
                           (np.full_like(kernel, np.nan), "non-finite"), ("text", "not an array")]:
        params = _actor(folder)
        params["params"]["MLP_0"]["dense_0"]["kernel"] = leaf
        _write_actor(folder, params)
        message = _refusal("stroker", folder, _saved("stroker"))
        assert "params/MLP_0/dense_0/kernel" in message and expected in message, message


# ----------------------------------------------------------------------------- value types


@pytest.mark.parametrize("kind, field, value, expected", [
    ("commander", "sac.hidden", [128.0, 128.0], "sac.hidden[0]: expected int, got 128.0"),
    ("commander", "env.geometry.canvas_px", 42.0,
     "env.geometry.canvas_px: expected int, got 42.0"),
    ("commander", "seed", True, "seed: expected int, got true"),
    ("commander", "sac.gamma", "0.95", 'sac.gamma: expected float, got "0.95"'),
    ("commander", "sac.max_grad_norm", "x", 'sac.max_grad_norm: expected float or null'),
    ("commander", "discriminator.loss", "l1", "discriminator.loss: expected one of"),
    ("commander", "env", [1], "env: expected a JSON object, got [1]"),
    ("stroker", "env.preferred_pen_angles", [0.1], "env.preferred_pen_angles: expected a list "
                                                   "of 2 items"),
    ("stroker", "save_replay", 1, "save_replay: expected bool, got 1"),
    ("stroker", "sim", 3, "sim: expected str or null, got 3"),
])
def test_values_of_the_wrong_type_are_refused_naming_the_field(tmp_path, kind, field, value,
                                                               expected):
    folder = _copy(kind, tmp_path / kind)
    assert expected in _refusal(kind, folder, _edit(_saved(kind), field, value))


@pytest.mark.parametrize("kind, field, value, expected", [
    ("commander", "env.pen_start", "left", "env.pen_start must be 'centre' or 'ink'"),
    ("commander", "sac.replay_size", 100, "exceeds sac.replay_size 100"),
    ("commander", "env.episode_length", 40, "env.episode_length 40"),
    ("commander", "env.geometry.half_size_px", 4.0, "env.geometry.half_size_px 4.0 is not this "
                                                    "build's"),
    ("stroker", "env.physics.tip_condim", 2, "env.physics.tip_condim must be 1 or 3"),
    ("stroker", "env.mode", "dynamic", "env.mode must be one of"),
    ("stroker", "sac.encoder", "cnn", "sac.encoder must be 'mlp'"),
    ("stroker", "env.xml_path", "/nowhere/arm.xml", "env.xml_path: Stroker scene"),
])
def test_invalid_values_are_refused_naming_the_dotted_field(tmp_path, kind, field, value,
                                                            expected):
    folder = _copy(kind, tmp_path / kind)
    assert expected in _refusal(kind, folder, _edit(_saved(kind), field, value))


def test_from_json_value_checks_types_only_when_strict():
    assert from_json_value(tuple[int, ...], [1, 2], strict=True) == (1, 2)
    assert from_json_value(float, 1, strict=True) == 1.0
    assert type(from_json_value(float, 1, strict=True)) is float
    for annotation, value in [(int, 1.5), (int, False), (float, float("nan")), (str, None),
                              (tuple[float, float], [1.0]), (bool | None, "yes")]:
        with pytest.raises(ValueError, match="^field: expected"):
            from_json_value(annotation, value, "field", strict=True)
    # ``training.override`` converts leniently and words its own type errors.
    assert from_json_value(int, "big") == "big"
    assert from_json_value(tuple[int, ...], "x") == "x"


# ----------------------------------------------------------------------------- fuzz


def _fields(cls: type, prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted field, annotation)`` of every field of ``cls``, sections and their fields."""
    out = []
    for name, annotation in typing.get_type_hints(cls).items():
        out.append((prefix + name, annotation))
        if dataclasses.is_dataclass(annotation):
            out.extend(_fields(annotation, f"{prefix}{name}."))
    return out


def _conforms(annotation: Any, value: Any) -> bool:
    """Whether ``value`` is of ``annotation``'s type, as a loaded config must be."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if dataclasses.is_dataclass(annotation):
        return isinstance(value, annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(a, value) for a in args)
    if origin is typing.Literal:
        return value in args
    if origin is tuple:
        items = args[:1] * len(value) if args[-1] is Ellipsis else args
        return (isinstance(value, tuple) and len(items) == len(value)
                and all(_conforms(a, v) for a, v in zip(items, value, strict=True)))
    return type(value) is annotation


def _get(config: Any, dotted: str) -> Any:
    for name in dotted.split("."):
        config = getattr(config, name)
    return config


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=6),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner,
                                                                 max_size=3),
    max_leaves=5,
)
CHOICES = st.sampled_from(["mlp", "cnn", "ego", "ink", "centre", "raw", "learned", "physics",
                           "kinematic", "smooth", "ik_residual", "hinge", "mujoco", "cg"])


def _typed(annotation: Any) -> st.SearchStrategy:
    """Values of ``annotation``'s type (many fail the config's own checks, some load)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*map(_typed, args))
    if origin is typing.Literal:
        return st.sampled_from(args)
    if origin is tuple:
        if args[-1] is Ellipsis:
            return st.lists(_typed(args[0]), max_size=3)
        return st.tuples(*map(_typed, args)).map(list)
    scalars = {bool: st.booleans(), int: st.integers(-1, 300), float: st.floats(-1.0, 300.0),
               str: CHOICES | st.text(max_size=6), type(None): st.none()}
    return scalars.get(annotation, JSON)


def _edits(annotation: Any) -> st.SearchStrategy:
    typed = st.tuples(st.just("replace"), _typed(annotation))
    return st.one_of(
        typed, typed, st.tuples(st.just("replace"), JSON),
        st.tuples(st.just("delete"), st.none()),
        st.tuples(st.just("add"), st.from_regex(r"[a-z_]{1,8}", fullmatch=True)),
    )


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("fuzz")
    return {kind: _copy(kind, base / kind) for kind in KINDS}


def _check_edit(kind: str, folder: Path, dotted: str, annotation: Any, edit: tuple) -> None:
    action, value = edit
    saved = _saved(kind)
    parent, _, leaf = dotted.rpartition(".")
    if action == "add":  # an unknown field beside ``dotted``
        siblings = _get_json(saved, parent)
        if not isinstance(siblings, dict) or value in siblings:
            return
        dotted = f"{parent}.{value}" if parent else value
        edited = _edit(saved, dotted, 1)
    else:
        if action == "delete" and leaf not in _get_json(saved, parent):
            return  # a legacy field the shipped file predates (e.g. env.robot): nothing to delete
        edited = _edit(saved, dotted, value, delete=action == "delete")
    (folder / CONFIG_FILE).write_text(json.dumps(edited))
    try:
        loaded = KINDS[kind][1](folder)
    except CheckpointError as error:
        message = str(error)
        assert "\n" not in message and str(folder) in message, message
        named = dotted in message or (parent in message and leaf in message)
        by_parameters = dotted in NETWORK_FIELDS and (ACTOR_FILE in message
                                                      or "networks" in message)
        assert named or by_parameters, (dotted, message)
        event("refused by the parameters" if not named else "refused by name")
        return
    event("loaded")
    assert action == "replace", (action, dotted)  # a missing or unknown field never loads
    got = _get(loaded.config, dotted)
    assert _conforms(annotation, got), (dotted, got)
    if dotted == "env.xml_path" and got != value:  # a scene of this checkout's, by name
        assert scene_file(got or XML_PATH.name) == XML_PATH and Path(value).name == XML_PATH.name
    else:
        assert to_jsonable(got) == value, (dotted, got, value)


def _get_json(data: dict, dotted: str) -> Any:
    for name in filter(None, dotted.split(".")):
        data = data[name]
    return data


@pytest.mark.fuzz
@pytest.mark.parametrize("kind", list(KINDS))
@given(data=st.data())
def test_fuzz_one_config_field_loads_exactly_or_is_refused_by_name(folders, kind, data):
    dotted, annotation = data.draw(st.sampled_from(_fields(KINDS[kind][0])), label="field")
    edit = data.draw(_edits(annotation), label="edit")
    _check_edit(kind, folders[kind], dotted, annotation, edit)


def _mutated_tree(params: dict, data) -> tuple[Any, str | None]:
    """A tree like ``params`` with one leaf changed, dropped or renamed, or one added, and the
    parameter path the refusal must name; or another tree altogether (``None``: any refusal)."""
    leaves = sorted(_paths(params))
    path = data.draw(st.sampled_from(leaves), label="leaf")
    how = data.draw(st.sampled_from(["shape", "dtype", "nan", "drop", "rename", "add",
                                     "scalar", "other"]), label="how")
    if how == "other":
        return data.draw(JSON, label="tree"), None
    tree = _copied(params)
    *head, last = path
    node = tree
    for key in head:
        node = node[key]
    leaf = node[last]
    named = "/".join(path)
    if how == "shape":
        node[last] = np.zeros((*leaf.shape, 1), leaf.dtype)
    elif how == "dtype":
        node[last] = leaf.astype(np.float16)
    elif how == "nan":
        node[last] = leaf.copy()
        node[last].reshape(-1)[0] = np.nan
    elif how == "scalar":
        node[last] = data.draw(st.integers() | st.text(max_size=4), label="scalar")
    elif how == "drop":
        del node[last]
    elif how == "rename":
        node[last + "_"] = node.pop(last)
    else:
        node[last + "_extra"] = leaf
        named = "/".join((*head, last + "_extra"))
    return tree, named


def _paths(tree: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for key, value in tree.items():
        out.extend(_paths(value, (*prefix, key)) if isinstance(value, dict)
                   else [(*prefix, key)])
    return out


def _copied(tree: Any) -> Any:
    if isinstance(tree, dict):
        return {k: _copied(v) for k, v in tree.items()}
    return np.array(tree)


@pytest.mark.fuzz
@given(data=st.data())
def test_fuzz_actor_bytes_load_or_are_refused_in_one_line(folders, data):
    folder = folders["commander"]
    (folder / CONFIG_FILE).write_text(json.dumps(_saved("commander")))
    original = (policy.PRETRAINED / "commander" / ACTOR_FILE).read_bytes()
    kind = data.draw(st.sampled_from(["truncate", "flip", "tree"]), label="kind")
    named = None
    if kind == "truncate":
        blob = original[:data.draw(st.integers(0, len(original) - 1), label="length")]
    elif kind == "flip":
        blob = bytearray(original)
        # Most of the file is float data: half the flips land in its first bytes, the keys.
        where = st.integers(0, 400) | st.integers(0, len(original) - 1)
        for at, mask in data.draw(st.lists(st.tuples(where, st.integers(1, 255)), min_size=1,
                                           max_size=4), label="flips"):
            blob[at] ^= mask
        blob = bytes(blob)
    else:
        tree, named = _mutated_tree(serialization.msgpack_restore(original), data)
        try:
            blob = serialization.msgpack_serialize(tree)
        except (TypeError, ValueError, OverflowError):  # not a tree msgpack can hold
            return
    (folder / ACTOR_FILE).write_bytes(blob)
    try:
        loaded = policy.load_commander(folder)
    except CheckpointError as error:
        message = str(error)
        assert "\n" not in message and ACTOR_FILE in message, message
        assert named is None or named in message, (named, message)
        event(f"{kind}: refused")
        return
    event(f"{kind}: loaded")
    assert kind == "flip", kind  # only flipped float bits still make an actor
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(loaded.actor_params))


def test_the_loaders_are_strict_from_the_command_line(tmp_path):
    """``ddhrl.eval`` turns a refused config into one line and exit 2."""
    pair = tmp_path / "pair"
    for kind in KINDS:
        _copy(kind, pair / kind)
    data = _edit(_saved("stroker"), "env.action", delete=True)
    (pair / "stroker" / CONFIG_FILE).write_text(json.dumps(data))
    result = subprocess.run(
        [sys.executable, "-m", "ddhrl.eval", "--ckpt", str(pair), "--targets", "builtin:test",
         "--limit", "1", "--sim", "kinematic", "--out", str(tmp_path / "out")],
        capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 2, result.stderr
    assert "lacks field env.action" in result.stderr and result.stderr.count("\n") == 1
