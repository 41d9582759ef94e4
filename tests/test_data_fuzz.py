"""Fuzzing every file loader: whatever the bytes, ``data.load`` returns finite images in [0, 1]
or raises ``DataError`` (one line), never another exception, never NaN.

Seeded NumPy generators, not hypothesis (not a dependency): arbitrary bytes, valid files with
bytes flipped or cut short, and structurally valid files with extreme content (huge, NaN and
infinite coordinates, wrong shapes and dtypes, odd image modes and sizes).
"""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from PIL import Image

from ddhrl.data import DataError, load

SUFFIXES = (".ndjson", ".npz", ".npy", ".png", ".jpg")
SQUARE = {"word": "square", "drawing": [[[0, 100, 100, 0, 0], [0, 0, 100, 100, 0]]]}


def check(path) -> str:
    """'ok' or 'error' for what ``load`` did with ``path``; anything else fails the test."""
    try:
        d = load(str(path), size=16)
    except DataError as error:
        assert "\n" not in str(error), str(error)
        return "error"
    assert d.images.shape[1:] == (16, 16) and d.images.dtype == np.float32
    assert np.isfinite(d.images).all() and d.images.min() >= 0.0 and d.images.max() <= 1.0
    return "ok"


def drawings(*arrays) -> np.ndarray:
    """A (N,) object array of stroke-3 drawings, as sketch-rnn files hold them."""
    out = np.empty(len(arrays), dtype=object)
    out[:] = list(arrays)
    return out


def valid_bytes(suffix: str) -> bytes:
    if suffix == ".ndjson":
        return (json.dumps(SQUARE) + "\n").encode()
    buffer = io.BytesIO()
    if suffix == ".npz":
        rows = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [-10, 0, 1]], np.int16)
        np.savez(buffer, train=drawings(rows, rows[:3]))
    elif suffix == ".npy":
        np.save(buffer, np.random.default_rng(0).integers(0, 256, (3, 784), dtype=np.uint8))
    else:
        image = Image.new("L", (20, 20), 255)
        image.paste(0, (5, 5, 15, 6))
        image.save(buffer, format="PNG" if suffix == ".png" else "JPEG")
    return buffer.getvalue()


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_arbitrary_and_damaged_bytes(tmp_path, suffix):
    rng = np.random.default_rng(sum(map(ord, suffix)))
    good = valid_bytes(suffix)
    path = tmp_path / f"f{suffix}"
    path.write_bytes(good)
    assert check(path) == "ok"
    outcomes = []
    for trial in range(150):
        if trial < 50:
            blob = rng.integers(0, 256, rng.integers(0, 400), dtype=np.uint8).tobytes()
        elif trial < 100:
            blob = good[: rng.integers(0, len(good))]
        else:
            flipped = np.frombuffer(good, np.uint8).copy()
            where = rng.integers(0, len(flipped), rng.integers(1, 8))
            flipped[where] = rng.integers(0, 256, len(where), dtype=np.uint8)
            blob = flipped.tobytes()
        path.write_bytes(blob)
        outcomes.append(check(path))
    assert "error" in outcomes


EXTREME_COORDS = [1e308, -1e308, 1e30, 1e-300, 0.0, -5.0, 2**63, "NaN", "Infinity", "-Infinity"]


def test_ndjson_with_extreme_content(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "x.ndjson"
    records = [
        {"word": "w", "drawing": []},
        {"word": "w", "drawing": [[[], []]]},
        {"word": "w", "drawing": [[[1, 2], [3]]]},
        {"word": "w", "drawing": [[["a", "b"], [1, 2]]]},
        {"word": "w", "drawing": [[[1, 2]]]},
        {"word": "w", "drawing": "nope"},
        {"drawing": [[[0, 1], [0, 1]]]},
        [1, 2, 3],
        None,
    ]
    for _ in range(30):
        xs, ys = (rng.integers(0, len(EXTREME_COORDS), (2, int(rng.integers(1, 6)))))
        records.append({"word": "w", "drawing": [[[EXTREME_COORDS[i] for i in xs],
                                                  [EXTREME_COORDS[i] for i in ys]]]})
    for record in records:
        # json.dumps writes NaN/Infinity as Python's json reads them; the strings go in bare.
        text = json.dumps(record).replace('"NaN"', "NaN").replace('"Infinity"', "Infinity")
        path.write_text(text.replace('"-Infinity"', "-Infinity") + "\n")
        check(path)


def test_stroke3_npz_with_extreme_content(tmp_path):
    path = tmp_path / "x.npz"
    big = np.finfo(np.float32).max
    cases = [
        np.array([[big, big, 0], [big, big, 0], [big, big, 1]], np.float32),  # the sum overflows
        np.array([[np.nan, 0, 0], [1, 1, 1]], np.float32),
        np.array([[np.inf, 0, 0], [1, 1, 1]], np.float64),
        np.array([[2**62, -(2**62), 0], [2**62, 2**62, 1]], np.int64),
        np.zeros((0, 3), np.int16),
        np.zeros((5, 2), np.int16),
        np.zeros((5, 4), np.int16),
        np.array([[1, 1, 7], [2, 2, -3]], np.int16),
        np.array(["a", "b", "c"]),
    ]
    for rows in cases:
        np.savez(path, train=drawings(rows, rows[:1]))
        check(path)
        np.savez(path, train=rows)
        check(path)
    np.savez(path, test=np.zeros(3))
    assert check(path) == "error"  # no train split


def test_bitmap_npy_and_images_with_extreme_content(tmp_path):
    path = tmp_path / "x.npy"
    for array in [np.zeros((0, 784), np.uint8), np.zeros((2, 783), np.uint8),
                  np.full((2, 784), np.nan), np.full((2, 784), np.inf), np.full((2, 784), -1e30),
                  np.full((2, 784), 1e30), np.full((1, 28, 28), 300, np.int32),
                  np.array([b"x" * 784]), np.zeros((2, 784), bool), np.zeros(784, np.uint8)]:
        np.save(path, array)
        check(path)
    png = tmp_path / "x.png"
    for mode, size in [("L", (1, 1)), ("L", (1, 3000)), ("RGBA", (30, 7)), ("I;16", (12, 12)),
                       ("1", (40, 40)), ("P", (9, 9)), ("F", (10, 10)), ("RGB", (3000, 2))]:
        image = Image.new(mode, size)
        if mode == "F":
            image.putpixel((0, 0), math.nan)
        try:
            image.save(png)
        except OSError:  # a mode PNG cannot hold
            continue
        check(png)
