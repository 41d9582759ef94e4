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
points are removed, so an empty drawing is an empty list. Fitting to the canvas happens later,
in :mod:`ddhrl.data.raster`.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ddhrl.data.base import DataError, Drawing

STROKE3_SPLITS = ("train", "valid", "test")
GOOGLE_EXTENT = 255.0
"""Simplified Quick, Draw! drawings span 0..255 along their longer side."""
GOOGLE_RDP_EPSILON = 2.0
"""Ramer-Douglas-Peucker tolerance of Google's simplification, in 0..255 units."""


def from_stroke3(rows: np.ndarray) -> Drawing:
    """Stroke-3 rows ``(n, 3)`` -> drawing in absolute coordinates."""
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
    """
    points = np.concatenate(drawing)
    low = points.min(axis=0)
    extent = float((points.max(axis=0) - low).max())
    scale = GOOGLE_EXTENT / extent if extent > 0 else 1.0
    return [np.round(rdp(resample((s - low) * scale, 1.0), GOOGLE_RDP_EPSILON)) for s in drawing]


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
        except (TypeError, ValueError):
            raise DataError(f"{where}: stroke {k} has non-numeric or unequal x/y lists") from None
        if xy.ndim != 2 or not np.isfinite(xy).all():
            raise DataError(f"{where}: stroke {k} has non-numeric or unequal x/y lists")
        is_raw |= len(stroke) == 3
        if xy.shape[1]:
            drawing.append(xy.T)
    return drawing, is_raw


def read_ndjson(path: Path) -> tuple[list[Drawing], np.ndarray | None]:
    """Google simplified or raw ndjson -> (drawings, words or None)."""
    drawings, words = [], []
    try:
        with open(path, encoding="utf-8") as f:
            for lineno, line in enumerate(f, start=1):
                if not line.strip():
                    continue
                where = f"{path}:{lineno}"
                try:
                    record = json.loads(line)
                except json.JSONDecodeError as e:
                    raise DataError(
                        f"{where}: malformed ndjson line: {e.msg} at column {e.colno}"
                    ) from None
                drawing, is_raw = _ndjson_drawing(record, where)
                drawings.append(simplify_like_google(drawing) if is_raw and drawing else drawing)
                words.append(record.get("word"))
    except UnicodeDecodeError:
        raise DataError(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise DataError(f"{path}: cannot read: {e.strerror or e}") from None
    has_words = all(isinstance(w, str) for w in words)
    return drawings, np.asarray(words, dtype=str) if has_words else None


def _stroke3_drawings(arrays: np.ndarray, where: str) -> list[Drawing]:
    drawings = []
    for i, rows in enumerate(arrays):
        rows = np.asarray(rows)
        if rows.ndim != 2 or rows.shape[1] != 3 or not np.issubdtype(rows.dtype, np.number):
            raise DataError(f"{where}: drawing {i} has shape {rows.shape}, expected (n, 3) rows")
        if not np.isfinite(rows).all():
            raise DataError(f"{where}: drawing {i} has non-finite coordinates")
        drawing = from_stroke3(rows) if len(rows) else []
        # Finite offsets can still sum past the float range.
        if not all(np.isfinite(stroke).all() for stroke in drawing):
            raise DataError(f"{where}: drawing {i}'s coordinates overflow (offsets too large)")
        drawings.append(drawing)
    return drawings


def read_stroke3_npz(path: Path, split: str | None) -> tuple[list[Drawing], np.ndarray | None]:
    """sketch-rnn stroke-3 ``.npz`` -> (drawings, labels or None); ``split`` defaults to train."""
    # Object arrays need pickle; only ever unpickle members of a real .npz (zip) archive.
    if not zipfile.is_zipfile(path):
        raise DataError(f"{path}: unreadable .npz: not a zip archive")
    try:
        with np.load(path, allow_pickle=True, encoding="latin1") as npz:
            arrays = {k: npz[k] for k in npz.files}
    except Exception as e:  # a damaged archive fails in zipfile, zlib, pickle or NumPy alike
        first = (str(e).splitlines() or [""])[0]
        raise DataError(f"{path}: unreadable .npz: {type(e).__name__}: {first}") from None
    if "strokes" in arrays:
        if split is not None:
            raise DataError(f"{path}: has no splits (one 'strokes' array), but {split!r} given")
        key, label_keys = "strokes", ("labels", "glyphs")
    elif any(s in arrays for s in STROKE3_SPLITS):
        key = split or "train"
        if key not in STROKE3_SPLITS or key not in arrays:
            have = [s for s in STROKE3_SPLITS if s in arrays]
            raise DataError(f"{path}: no split {key!r}; it has {', '.join(have)}")
        label_keys = (f"{key}_word",)
    else:
        raise DataError(
            f"{path}: not a stroke-3 .npz (keys {sorted(arrays)}; want 'strokes' or "
            f"{'/'.join(STROKE3_SPLITS)})"
        )
    if arrays[key].ndim != 1:
        raise DataError(f"{path}: '{key}' has shape {arrays[key].shape}, expected (N,) drawings")
    drawings = _stroke3_drawings(arrays[key], f"{path}:{key}")
    if "fonts" in arrays and "chars" in arrays:  # Hershey: a glyph is a character of a font
        arrays["glyphs"] = np.char.add(
            np.char.add(arrays["fonts"].astype(str), ":"), arrays["chars"]
        )
    labels = next((arrays[k].astype(str) for k in label_keys if k in arrays), None)
    if labels is not None and labels.shape != (len(drawings),):
        raise DataError(f"{path}: {labels.shape} labels for {len(drawings)} drawings")
    return drawings, labels
