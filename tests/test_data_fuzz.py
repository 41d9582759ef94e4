"""Fuzzing every file loader with hypothesis: whatever a file holds, ``data.load`` returns finite
float32 images in [0, 1] of the requested shape, or raises ``DataError`` with one line; never
another exception, never a numeric-overflow warning, and never a pickled payload run.

Inputs: arbitrary bytes under each suffix; valid files cut short or with bytes changed;
structurally valid files with hostile content (extreme, NaN and infinite coordinates, wrong
shapes and dtypes, odd image modes and sizes, nested and huge JSON); ``.npz`` members with
malformed NumPy headers, arbitrary pickles (of arrays, Python values and random opcode streams)
and payloads whose ``__reduce__`` runs code. Every test is marked ``fuzz``; the hypothesis
profile in ``tests/conftest.py`` sets how many examples each property gets (a few dozen in
``make test``, hundreds in ``make test-slow``), derandomised so a failure reproduces.
"""

from __future__ import annotations

import builtins
import io
import json
import pickle
import pickletools
import zipfile

import numpy as np
import pytest
from hypothesis import event, example, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from npz_members import (
    FLAG,
    ROWS,
    Payload,
    hostile_calls,
    npy_bytes,
    object_header,
    objects,
    write_zip,
)
from numpy.lib import format as npy_format
from PIL import Image, ImageDraw

from ddhrl.data import DataError, load

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow is a bug here

SIZE = 16
SUFFIXES = (".ndjson", ".npz", ".npy", ".png", ".jpg")
SQUARE = {"word": "square", "drawing": [[[0, 100, 100, 0, 0], [0, 0, 100, 100, 0]]]}
RAW = {"word": "zig", "drawing": [[[300, 340, 310, 390], [20, 90, 60, 80], [0, 5, 9, 14]]]}
"""Set on ``builtins`` by a payload that ran; no test may ever see it."""


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """One folder for every example (hypothesis runs many examples per test function)."""
    return tmp_path_factory.mktemp("fuzz")


def check(path, spec: str | None = None) -> str:
    """'ok' or 'error' for what ``load`` did with ``path``; anything else fails the test."""
    try:
        d = load(spec or str(path), size=SIZE)
    except DataError as error:
        assert "\n" not in str(error), str(error)
        event("DataError")  # hypothesis statistics tell how often each outcome came
        return "error"
    event("loaded")
    assert d.images.shape == (len(d), SIZE, SIZE) and d.images.dtype == np.float32
    assert len(d) >= 1 and np.isfinite(d.images).all()
    assert d.images.min() >= 0.0 and d.images.max() <= 1.0
    assert d.labels is None or d.labels.shape == (len(d),)
    return "ok"


def valid_bytes(suffix: str, variant: int) -> bytes:
    """A small valid file of ``suffix``, one of a few variants of each format."""
    if suffix == ".ndjson":
        records = [(SQUARE, RAW)[variant % 2], SQUARE]
        return "".join(json.dumps(r) + "\n" for r in records).encode()
    buffer = io.BytesIO()
    if suffix == ".npz":
        if variant % 2:
            np.savez_compressed(buffer, strokes=objects(ROWS, ROWS[:2]),
                                fonts=np.array(["a", "b"]), chars=np.array(["x", "y"]))
        else:
            np.savez(buffer, train=objects(ROWS, ROWS[:3]), train_word=np.array(["p", "q"]))
    elif suffix == ".npy":
        np.save(buffer, np.random.default_rng(variant).integers(0, 256, (2, 784), np.uint8))
    else:
        image = Image.new(("L", "RGB", "RGBA", "P")[variant % (4 if suffix == ".png" else 2)],
                          (20, 12), "white")
        ImageDraw.Draw(image).rectangle((5, 5, 15, 7), fill="black")
        image.save(buffer, format="PNG" if suffix == ".png" else "JPEG")
    return buffer.getvalue()


# --- bytes ---------------------------------------------------------------------------------------


@pytest.mark.fuzz
@given(suffix=st.sampled_from(SUFFIXES), blob=st.binary(max_size=1024))
@example(suffix=".npz", blob=b"PK\x05\x06" + bytes(18))  # an empty zip archive
@example(suffix=".npy", blob=b"\x93NUMPY\x01\x00\x10\x00{'descr': '|O'}")
def test_arbitrary_bytes(workdir, suffix, blob):
    path = workdir / f"arbitrary{suffix}"
    path.write_bytes(blob)
    check(path)


EDITS = st.lists(st.tuples(st.sampled_from(["cut", "set", "insert"]),
                           st.integers(0, 2**20), st.binary(min_size=1, max_size=6)),
                 min_size=1, max_size=4)


def edited(data: bytes, edits) -> bytes:
    for kind, at, new in edits:
        at %= max(len(data), 1)
        if kind == "cut":
            data = data[:at]
        elif kind == "set":
            data = data[:at] + new + data[at + len(new):]
        else:
            data = data[:at] + new + data[at:]
    return data


@pytest.mark.fuzz
@given(suffix=st.sampled_from(SUFFIXES), variant=st.integers(0, 3), edits=EDITS)
def test_valid_files_cut_short_or_changed(workdir, suffix, variant, edits):
    path = workdir / f"damaged{suffix}"
    path.write_bytes(valid_bytes(suffix, variant))
    assert check(path) == "ok"
    path.write_bytes(edited(valid_bytes(suffix, variant), edits))
    check(path)


# --- ndjson --------------------------------------------------------------------------------------

EXTREME_COORDS = [1e308, -1e308, 1e30, 1e13, 1e-300, 5e-324, 0.0, -5.0, 2**63, 10**400,
                  float("nan"), float("inf"), -float("inf"), True, None, "7", "x"]
JSON = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                  max_size=4),
    max_leaves=16,
)
ORDINARY = st.integers(0, 255) | st.floats(-1e4, 1e4)
COORD = ORDINARY | st.sampled_from(EXTREME_COORDS)


@st.composite
def strokes(draw):
    """A stroke: mostly well formed and ordinary (one hostile value refuses a whole file, and
    loads should succeed often enough to test what they return), else with extreme values,
    unequal lists or the wrong structure."""
    n = draw(st.integers(0, 8))
    hostile = draw(st.integers(0, 3)) == 0
    coords = COORD if hostile else ORDINARY
    xs = draw(st.lists(coords, min_size=n, max_size=n))
    ys = draw(st.lists(coords, min_size=n, max_size=n + int(hostile)))
    times = list(range(n))
    if not hostile:
        return draw(st.sampled_from([[xs, ys], [xs, ys, times]]))  # simplified or raw
    return draw(st.sampled_from([[xs, ys], [xs, ys, times], [xs], [xs, ys, ys, ys], xs]))


DRAWING = st.fixed_dictionaries({"word": st.text(max_size=6),
                                 "drawing": st.lists(strokes(), min_size=1, max_size=3)})
HOSTILE_RECORD = st.one_of(
    st.fixed_dictionaries({"word": JSON, "drawing": st.lists(strokes() | JSON, max_size=3)}),
    st.fixed_dictionaries({"drawing": JSON}),
    JSON,
)


@pytest.mark.fuzz
@given(records=st.lists(DRAWING, min_size=1, max_size=3), hostile=st.none() | HOSTILE_RECORD,
       at=st.integers(0, 3), blank_lines=st.booleans())
def test_ndjson_with_hostile_records(workdir, records, hostile, at, blank_lines):
    path = workdir / "records.ndjson"
    if hostile is not None:
        records.insert(at, hostile)
    # json writes NaN / Infinity as Python's json reads them: hostile but parseable.
    lines = [json.dumps(r, allow_nan=True) for r in records]
    path.write_text(("\n\n" if blank_lines else "\n").join(lines) + "\n")
    check(path)


@pytest.mark.fuzz
@given(depth=st.integers(1, 200_000), brackets=st.sampled_from(["[]", "{}"]),
       digits=st.integers(1, 20_000), where=st.sampled_from(["nested", "number", "string"]))
@example(depth=100_000, brackets="[]", digits=1, where="nested")
@example(depth=1, brackets="[]", digits=5000, where="number")
def test_nested_and_huge_json(workdir, depth, brackets, digits, where):
    path = workdir / "huge.ndjson"
    if where == "nested":
        opening = '{"a":' if brackets == "{}" else "["
        value = opening * depth + "1" + brackets[1] * depth
        line = f'{{"drawing": {value}}}'
    elif where == "number":
        line = f'{{"drawing": [[[{"9" * digits}, 1], [1, 2]]]}}'
    else:
        line = f'{{"word": "{"w" * digits}", "drawing": [[[1, 2], [3, 4]]]}}'
    path.write_text(line + "\n")
    check(path)


# --- stroke-3 .npz -------------------------------------------------------------------------------

BIG = np.finfo(np.float32).max
EXTREME_ROWS = [
    np.array([[BIG, BIG, 0], [BIG, BIG, 0], [BIG, BIG, 1]], np.float32),  # the sum overflows
    np.array([[1e308, 0, 0], [-1e308, 0, 0], [-1e308, 0, 1]]),  # the extent overflows
    np.array([[np.nan, 0, 0], [1, 1, 1]], np.float32),
    np.array([[np.inf, 0, 0], [1, 1, 1]], np.float64),
    np.array([[2**62, -(2**62), 0], [2**62, 2**62, 1]], np.int64),
    np.array([[0, 0, 0], [1e-310, 1e-310, 1]]),  # a subnormal extent
    np.zeros((0, 3), np.int16),
    np.zeros((5, 2), np.int16),
    np.array([[1, 1, 7], [2, 2, -3]], np.int16),
    np.array([["a", "b", "c"]]),
    np.zeros((2, 3), bool),
    np.zeros((2, 3), complex),
]
STROKE_DTYPES = st.sampled_from([np.int16, np.int32, np.uint8, np.float16, np.float32,
                                 np.float64, np.int64, np.uint64, bool, np.complex64, "<U2",
                                 "|S2", "M8[s]"])
ROW_ARRAYS = st.one_of(
    hnp.arrays(np.int16, st.tuples(st.integers(0, 10), st.just(3)),
               elements=st.integers(-300, 300)),
    hnp.arrays(STROKE_DTYPES, hnp.array_shapes(min_dims=0, max_dims=3, max_side=4)),
    st.sampled_from(EXTREME_ROWS),
)
NUMERIC_ROWS = hnp.arrays(
    st.sampled_from([np.int16, np.int64, np.uint8, np.uint64, np.float16, np.float32, np.float64]),
    st.tuples(st.integers(1, 10), st.just(3)))
"""Rows of every numeric dtype and any values: huge, NaN and infinite ones included."""
ELEMENTS = st.one_of(ROW_ARRAYS, JSON, st.builds(np.float64, st.floats()),
                     st.builds(np.str_, st.text(max_size=3)))
LABELS = st.one_of(hnp.arrays(st.sampled_from(["<U3", "|S2", np.int64, bool, np.float32]),
                              hnp.array_shapes(min_dims=0, max_dims=2, max_side=4)),
                   st.lists(JSON, max_size=4).map(lambda items: objects(*items)))


@pytest.mark.fuzz
@given(key=st.sampled_from(["train", "test", "strokes", "images"]),
       drawings=st.lists(NUMERIC_ROWS, min_size=1, max_size=3).map(lambda r: objects(*r))
       | st.lists(ELEMENTS, max_size=4).map(lambda items: objects(*items))
       | hnp.arrays(STROKE_DTYPES, hnp.array_shapes(max_dims=3, max_side=3)),
       labels=st.just({}) | st.dictionaries(st.sampled_from(["train_word", "labels", "fonts",
                                                               "chars"]), LABELS, max_size=3),
       split=st.sampled_from([None, "train", "test", "valid"]))
def test_stroke3_npz_with_hostile_arrays(workdir, key, drawings, labels, split):
    path = workdir / "arrays.npz"
    np.savez(path, **{key: drawings}, **labels)
    check(path, f"{path}:{split}" if split else None)


OPCODES = [op.code.encode("latin1") for op in pickletools.opcodes]
DESCRS = ["|O", "<i2", ">f8", "|b1", "<U3", "|S0", "|V0", "<c16", "<M8[s]", "|V8", "<i2 ",
          [("a", "<i2")], [("a", "|O")], "(2,3)<f4", "i2,f8", "<f8"]
SHAPES = st.lists(st.integers(-2, 10**12) | st.integers(0, 6), max_size=3).map(tuple)


@st.composite
def member_bytes(draw) -> bytes:
    """A .npz member: a header of any descr and shape with any data after it, a valid array,
    a pickle of Python values, or an object header followed by random pickle opcodes."""
    kind = draw(st.sampled_from(["header", "array", "pickle", "opcodes", "bytes"]))
    if kind == "header":
        header = io.BytesIO()
        npy_format.write_array_header_1_0(header, {"descr": draw(st.sampled_from(DESCRS)),
                                                   "fortran_order": draw(st.booleans()),
                                                   "shape": draw(SHAPES)})
        return header.getvalue() + draw(st.binary(max_size=64))
    if kind == "array":
        return npy_bytes(draw(ROW_ARRAYS | LABELS))
    if kind == "pickle":
        items = draw(st.lists(ELEMENTS, max_size=3))
        data = pickle.dumps(objects(*items), protocol=draw(st.integers(0, 5)))
        return object_header((len(items),)) + data
    if kind == "opcodes":
        ops = draw(st.lists(st.sampled_from(OPCODES) | st.binary(min_size=1, max_size=4),
                            max_size=24))
        return object_header((draw(st.integers(0, 3)),)) + b"\x80\x04" + b"".join(ops) + b"."
    return draw(st.binary(max_size=256))


MEMBER_NAMES = st.sampled_from(["train", "valid", "test", "train_word", "strokes", "labels",
                                "fonts", "chars"]).map(lambda n: f"{n}.npy")


@pytest.mark.fuzz
@given(members=st.dictionaries(MEMBER_NAMES | st.just("notes.txt"), member_bytes(),
                               min_size=1, max_size=3),
       with_drawings=st.booleans(),
       compression=st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED]))
def test_npz_with_malformed_members(workdir, members, with_drawings, compression):
    path = workdir / "members.npz"
    valid = {"train.npy": npy_bytes(objects(ROWS, ROWS[:2]))} if with_drawings else {}
    write_zip(path, {**valid, **members}, compression)  # so label members are read too
    check(path)
    check(path, f"{path}:test")
    assert not hasattr(builtins, FLAG)


# --- pickled payloads ----------------------------------------------------------------------------


def placed(payload: Payload, placement: str):
    if placement == "member":
        return payload
    if placement == "element":
        return objects(ROWS, payload)
    if placement == "in a list":
        return objects([1, [2, payload]])
    return objects({"key": (payload,)})


@pytest.mark.fuzz
@given(k=st.integers(0, 11), protocol=st.integers(0, 5),
       placement=st.sampled_from(["member", "element", "in a list", "in a dict"]),
       name=MEMBER_NAMES)
def test_pickled_payloads_never_run(workdir, k, protocol, placement, name):
    sentinel = workdir / "sentinel"
    obj = placed(hostile_calls(sentinel)[k], placement)
    data = pickle.dumps(obj, protocol=protocol)
    path = workdir / "payload.npz"
    member = object_header(getattr(obj, "shape", (1,))) + data
    write_zip(path, {"train.npy": npy_bytes(objects(ROWS)), name: member})  # name may be train
    for spec in (str(path), f"{path}:test"):
        check(path, spec)
    assert not hasattr(builtins, FLAG) and not list(workdir.glob("sentinel*"))
    assert np.dtype(np.int16).byteorder == "=" and np.dtype("i2").str == "<i2"


# --- numpy_bitmap .npy ---------------------------------------------------------------------------

BITMAP_DTYPES = st.sampled_from([np.uint8, np.uint8, np.int32, np.float64, bool, "<U2", "|S4",
                                 np.complex64])


@pytest.mark.fuzz
@given(array=st.one_of(
    hnp.arrays(np.uint8, st.tuples(st.integers(0, 3), st.just(784))),
    hnp.arrays(BITMAP_DTYPES, hnp.array_shapes(min_dims=0, max_dims=3, max_side=30)),
    st.lists(JSON, max_size=3).map(lambda items: objects(*items)),
), fortran=st.booleans())
@example(array=np.full((2, 784), 300, np.int32), fortran=False)
@example(array=np.zeros(784, np.uint8), fortran=False)
def test_bitmap_npy_of_any_dtype_and_shape(workdir, array, fortran):
    path = workdir / "bitmap.npy"
    np.save(path, np.asfortranarray(array) if fortran else array, allow_pickle=True)
    check(path)


# --- images --------------------------------------------------------------------------------------

IMAGE_MODES = ["1", "L", "LA", "P", "RGB", "RGBA", "I;16", "I;16B", "CMYK"]
JPEG_MODES = ("L", "RGB", "CMYK")


@st.composite
def images(draw) -> tuple[Image.Image, str, dict]:
    """An image of any mode PNG or JPEG holds, of odd sizes (long and thin ones too), with
    random or flat pixels and, sometimes, a transparent colour."""
    mode = draw(st.sampled_from(IMAGE_MODES))
    size = draw(st.tuples(st.integers(1, 48), st.integers(1, 48))
                | st.tuples(st.integers(1, 3), st.integers(1, 5000)).map(lambda s: s[::-1])
                | st.tuples(st.integers(1, 3), st.integers(1, 5000)))
    if mode == "1":
        nbytes = (size[0] + 7) // 8 * size[1]  # rows of packed bits
    else:
        nbytes = len(Image.new(mode, (1, 1)).tobytes()) * size[0] * size[1]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    data = (rng.integers(0, 256, nbytes, dtype=np.uint8) if draw(st.booleans())
            else np.full(nbytes, draw(st.integers(0, 255)), np.uint8))
    image = Image.frombytes(mode, size, data.tobytes())
    if mode == "P":
        image.putpalette(rng.integers(0, 256, 768, dtype=np.uint8).tobytes())
    fmt = "JPEG" if mode == "CMYK" or (mode in JPEG_MODES and draw(st.booleans())) else "PNG"
    options = {}
    if fmt == "PNG" and mode in ("L", "P", "I;16") and draw(st.booleans()):
        options["transparency"] = draw(st.integers(0, 255))
    return image, fmt, options


@pytest.mark.fuzz
@given(image=images())
@example(image=(Image.new("L", (1, 1)), "PNG", {}))
@example(image=(Image.new("RGB", (3000, 2)), "PNG", {}))
def test_images_of_any_mode_and_size(workdir, image):
    picture, fmt, options = image
    path = workdir / ("image.png" if fmt == "PNG" else "image.jpg")
    picture.save(path, format=fmt, **options)
    check(path)
