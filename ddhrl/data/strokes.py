"""Stroke-format parsing and Google's Quick, Draw! normalisation.

Formats read here (all in image coordinates, x right, y down):
  * Google ndjson, one JSON object a line with ``drawing`` = list of strokes. *Simplified*
    strokes are ``[[x...], [y...]]`` in 0..255; *raw* strokes carry a third list of timestamps,
    ``[[x...], [y...], [t...]]`` in screen pixels. A drawing is raw when its strokes carry
    timestamps, and raw drawings are normalised the way Google made the simplified set
    (:func:`simplify_like_google`). Labels are the ``word`` field.
  * sketch-rnn stroke-3 ``.npz``: object arrays of ``(n, 3)`` rows ``[dx, dy, pen_lift]``; the
    first row is an offset from (0, 0), and ``pen_lift = 1`` marks the last point of a stroke.
    Either split keys ``train`` / ``valid`` / ``test`` (labels ``<split>_word`` if present) or
    one key ``strokes`` (labels ``labels``, as in the UNIPEN files, or ``"<font>:<char>"`` from
    ``fonts`` and ``chars``, as in the Hershey file).

Parsers return drawings in the source's units (see :mod:`ddhrl.data.base`); strokes with no
points are removed, so an empty drawing is an empty list. Coordinates beyond
``base.MAX_COORDINATE`` are refused, so that no later extent or scale overflows. Fitting to the
canvas happens later, in :mod:`ddhrl.data.raster`. ``.npz`` files are read by
:mod:`ddhrl.data.npyfile`, which unpickles nothing but NumPy arrays.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ddhrl.data import npyfile
from ddhrl.data.base import MAX_COORDINATE, DataError, Drawing, first_line

STROKE3_SPLITS = ("train", "valid", "test")
GOOGLE_EXTENT = 255.0
"""Simplified Quick, Draw! drawings span 0..255 along their longer side."""
GOOGLE_RDP_EPSILON = 2.0
"""Ramer-Douglas-Peucker tolerance of Google's simplification, in 0..255 units."""
BOUND = f"{MAX_COORDINATE:.0e} in magnitude".replace("e+", "e")
"""``MAX_COORDINATE`` as messages name it."""


def from_stroke3(rows: np.ndarray) -> Drawing:
    """Stroke-3 rows ``(n, 3)`` -> drawing in absolute coordinates.

    Finite offsets can sum past the float range (to inf, silently: callers check the points).
    """
    with np.errstate(over="ignore", invalid="ignore"):
        points = np.cumsum(rows[:, :2].astype(np.float64), axis=0)
    # A stroke ends at each point whose pen_lift is set; the last point always ends one.
    ends = np.flatnonzero(rows[:-1, 2] > 0) + 1
    return [s for s in np.split(points, ends) if len(s)]


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each of ``points (n, 2)`` to the segment ``a -> b`` (a dot if a == b)."""
    ab = b - a
    denom = float(ab @ ab)
    t = np.zeros(len(points)) if denom == 0.0 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * ab), axis=1)


def rdp(points: np.ndarray, epsilon: float) -> np.ndarray:
    """Ramer-Douglas-Peucker simplification of a polyline ``(n, 2)``.

    Keeps the end points and, recursively, every point farther than ``epsilon`` from the chord
    of its span. Distances are to the chord *segment*, so closed strokes (first point == last)
    are simplified too. Iterative, so long strokes cannot hit the recursion limit.
    """
    n = len(points)
    keep = np.zeros(n, dtype=bool)
    keep[[0, n - 1]] = True
    spans = [(0, n - 1)]
    while spans:
        i, j = spans.pop()
        if j - i < 2:
            continue
        d = point_segment_distance(points[i + 1 : j], points[i], points[j])
        k = int(np.argmax(d))
        if d[k] > epsilon:
            m = i + 1 + k
            keep[m] = True
            spans += [(i, m), (m, j)]
    return points[keep]


def resample(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` units of arc length along a polyline, end point included."""
    step = np.linalg.norm(np.diff(points, axis=0), axis=1)
    points = points[np.concatenate([[True], step > 0])]
    if len(points) < 2:
        return points
    arc = np.concatenate([[0.0], np.cumsum(step[step > 0])])
    at = np.append(np.arange(0.0, arc[-1], spacing), arc[-1])
    return np.stack([np.interp(at, arc, points[:, 0]), np.interp(at, arc, points[:, 1])], axis=1)


def simplify_like_google(drawing: Drawing) -> Drawing:
    """Normalise a raw drawing as Google made the simplified Quick, Draw! set.

    Align to the top-left (minimum 0), scale uniformly so the longer side spans 0..255, resample
    every stroke at 1-unit spacing, simplify it with RDP (epsilon 2.0) and round to integers.
    Dividing by the extent before multiplying keeps a tiny extent from overflowing the scale.
    """
    points = np.concatenate(drawing)
    low = points.min(axis=0)
    extent = float((points.max(axis=0) - low).max())
    if extent <= 0:
        return [np.round(rdp(resample(s - low, 1.0), GOOGLE_RDP_EPSILON)) for s in drawing]
    return [
        np.round(rdp(resample((s - low) / extent * GOOGLE_EXTENT, 1.0), GOOGLE_RDP_EPSILON))
        for s in drawing
    ]


def within_bounds(points: np.ndarray) -> bool:
    """Whether every coordinate is finite and at most ``MAX_COORDINATE`` from 0."""
    if not np.isfinite(points).all():
        return False
    return float(np.abs(points).max(initial=0.0)) <= MAX_COORDINATE


def _ndjson_drawing(record: object, where: str) -> tuple[Drawing, bool]:
    """One ndjson record -> (drawing, is_raw); raises DataError naming ``where``."""
    if not isinstance(record, dict) or not isinstance(record.get("drawing"), list):
        raise DataError(f"{where}: expected a JSON object with a 'drawing' list")
    drawing, is_raw = [], False
    for k, stroke in enumerate(record["drawing"]):
        if not (isinstance(stroke, list) and len(stroke) in (2, 3)):
            raise DataError(f"{where}: stroke {k} is not [[x...], [y...]] or [[x...], [y...], [t]]")
        try:
            xy = np.asarray(stroke[:2], dtype=np.float64)
        except OverflowError:  # an integer past the float range
            raise DataError(f"{where}: stroke {k} has coordinates beyond {BOUND}") from None
        except (TypeError, ValueError, RecursionError):
            raise DataError(f"{where}: stroke {k} has non-numeric or unequal x/y lists") from None
        if xy.ndim != 2 or not np.isfinite(xy).all():
            raise DataError(f"{where}: stroke {k} has non-numeric or unequal x/y lists")
        if not within_bounds(xy):
            raise DataError(f"{where}: stroke {k} has coordinates beyond {BOUND}")
        is_raw |= len(stroke) == 3
        if xy.shape[1]:
            drawing.append(xy.T)
    return drawing, is_raw


def _json_record(line: str, where: str) -> object:
    """One ndjson line's value; malformed, too deeply nested or too long numbers -> DataError."""
    try:
        return json.loads(line)
    except json.JSONDecodeError as e:
        raise DataError(f"{where}: malformed ndjson line: {e.msg} at column {e.colno}") from None
    except RecursionError:
        raise DataError(f"{where}: malformed ndjson line: nested too deeply") from None
    except ValueError as e:  # e.g. an integer of more digits than Python converts
        raise DataError(f"{where}: malformed ndjson line: {first_line(e)}") from None


def read_ndjson(path: Path) -> tuple[list[Drawing], np.ndarray | None]:
    """Google simplified or raw ndjson -> (drawings, words or None)."""
    drawings, words = [], []
    try:
        with open(path, encoding="utf-8") as f:
            for lineno, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                where = f"{path}:{lineno}"
                record = _json_record(line, where)
                drawing, is_raw = _ndjson_drawing(record, where)
                drawings.append(simplify_like_google(drawing) if is_raw and drawing else drawing)
                words.append(record.get("word"))
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read: {e.strerror or e}") from None
    has_words = all(isinstance(w, str) for w in words)
    return drawings, np.asarray(words, dtype=str) if has_words else None


def _stroke3_rows(item: object, i: int, where: str) -> np.ndarray:
    """Drawing ``i`` of a stroke-3 array as ``(n, 3)`` real numbers, else DataError."""
    try:
        rows = np.asarray(item)
    except (TypeError, ValueError, RecursionError, OverflowError):  # ragged or odd lists
        raise DataError(f"{where}: drawing {i} is not an (n, 3) array of numbers") from None
    if rows.dtype.kind not in "iuf":
        raise DataError(f"{where}: drawing {i} has dtype {rows.dtype}, expected numbers")
    if rows.ndim != 2 or rows.shape[1] != 3:
        raise DataError(f"{where}: drawing {i} has shape {rows.shape}, expected (n, 3) rows")
    if not np.isfinite(rows).all():
        raise DataError(f"{where}: drawing {i} has non-finite coordinates")
    return rows


def _stroke3_drawings(arrays: np.ndarray, where: str) -> list[Drawing]:
    drawings = []
    for i, item in enumerate(arrays):
        rows = _stroke3_rows(item, i, where)
        drawing = from_stroke3(rows) if len(rows) else []
        if not all(within_bounds(stroke) for stroke in drawing):
            raise DataError(f"{where}: drawing {i}'s coordinates overflow: offsets sum beyond "
                            f"{BOUND}")
        drawings.append(drawing)
    return drawings


def _label_strings(array: np.ndarray, name: str, n: int, where: str) -> np.ndarray:
    """Labels ``(n,)`` as str: strings, or numbers written as numbers; else DataError."""
    if array.shape != (n,):
        raise DataError(f"{where}: '{name}' has shape {array.shape} for {n} drawings")
    plain = array.dtype.kind in "USiubf"
    if not plain and not (array.dtype.kind == "O" and all(
            isinstance(x, str | int | float | np.str_ | np.number) for x in array)):
        raise DataError(f"{where}: '{name}' holds {array.dtype} values, not labels")
    try:
        return array.astype(str)
    except UnicodeDecodeError:  # bytes labels that are not ASCII
        raise DataError(f"{where}: '{name}' holds bytes that are not ASCII text") from None


def _stroke3_labels(arrays: dict[str, np.ndarray], key: str, n: int, where: str):
    """The labels of split ``key``: ``<split>_word``, ``labels``, or ``"<font>:<char>"``."""
    if key != "strokes":
        word = f"{key}_word"
        return _label_strings(arrays[word], word, n, where) if word in arrays else None
    if "labels" in arrays:
        return _label_strings(arrays["labels"], "labels", n, where)
    if "fonts" in arrays and "chars" in arrays:  # Hershey: a glyph is a character of a font
        fonts = _label_strings(arrays["fonts"], "fonts", n, where)
        chars = _label_strings(arrays["chars"], "chars", n, where)
        return np.char.add(np.char.add(fonts, ":"), chars)
    return None


def _stroke3_key(names: list[str], split: str | None, path: Path) -> str:
    """The member holding the drawings: ``strokes``, or the split (default ``train``)."""
    if "strokes" in names:
        if split is not None:
            raise DataError(f"{path}: has no splits (one 'strokes' array), but {split!r} given")
        return "strokes"
    if any(s in names for s in STROKE3_SPLITS):
        key = split or "train"
        if key not in STROKE3_SPLITS or key not in names:
            have = [s for s in STROKE3_SPLITS if s in names]
            raise DataError(f"{path}: no split {key!r}; it has {', '.join(have)}")
        return key
    raise DataError(
        f"{path}: not a stroke-3 .npz (keys {sorted(names)}; want 'strokes' or "
        f"{'/'.join(STROKE3_SPLITS)})"
    )


def read_stroke3_npz(path: Path, split: str | None) -> tuple[list[Drawing], np.ndarray | None]:
    """sketch-rnn stroke-3 ``.npz`` -> (drawings, labels or None); ``split`` defaults to train.

    Only the members needed are read: the drawings and their labels.
    """
    names = npyfile.npz_names(path)
    key = _stroke3_key(names, split, path)
    labels = ("labels", "fonts", "chars") if key == "strokes" else (f"{key}_word",)
    arrays = npyfile.read_npz(path, [key, *(n for n in labels if n in names)])
    if arrays[key].ndim != 1:
        raise DataError(f"{path}: '{key}' has shape {arrays[key].shape}, expected (N,) drawings")
    drawings = _stroke3_drawings(arrays[key], f"{path}:{key}")
    return drawings, _stroke3_labels(arrays, key, len(drawings), f"{path}")
