"""Target drawings for the Commander: ``load(spec) -> Drawings`` of ``(N, size, size)`` images.

Specs:
  * ``builtin``, ``builtin:train``, ``builtin:test`` -- the procedural set
    (:mod:`ddhrl.data.builtin`; ``seed`` picks the set, train and test are disjoint).
  * ``quickdraw:cat,dog`` -- Quick, Draw! categories, downloaded once into a cache
    (:mod:`ddhrl.data.quickdraw`).
  * ``data:RELATIVE`` -- a file or directory spec below the data root (``root()``:
    ``$DDHRL_DATA``, else the ``shared/data`` folder beside this checkout), e.g.
    ``data:quickdraw/quickdraw_345cat_stroke3.npz:test`` or ``data:eval/unipen_digits.npz``.
    A path that leaves the root (``..``, an absolute path, a symbolic link pointing outside,
    also a directory's file linking outside) is refused.
  * a file: Google simplified or raw ``.ndjson``, sketch-rnn stroke-3 ``.npz`` (``PATH.npz:valid``
    picks a split, default ``train``), Google numpy_bitmap ``.npy``, or a ``.png`` / ``.jpg``.
  * a directory: every such file directly inside it (not in sub-directories), in name order;
    ``DIR:test`` passes the split on to its ``.npz`` files. Its other files are not loaded;
    ``Drawings.skipped`` names them.

Stroke data is fitted and rasterised as :mod:`ddhrl.data.raster` documents (bounding box
fitted with a 2 px margin, aspect kept, centred, one pen width); raster data is resampled as
:mod:`ddhrl.data.images` documents. Empty drawings (no ink) are dropped and counted. Bad input
raises :class:`DataError` with a one-line message naming the file (and line) and the problem.

Modules: ``base`` (the types and ``DataError``), ``builtin`` (the procedural set),
``quickdraw`` (the download cache), ``strokes`` (ndjson and stroke-3 parsing), ``npyfile``
(``.npy``/``.npz`` read without trusting them), ``images`` (bitmaps and PNG/JPG), ``raster``
(fitting and rasterising stroke drawings), ``preprocess`` (a photo or line art of any size as one
target: contrast, edges, inversion, each stage pictured; ``ddhrl.eval`` and ``ddhrl.export``'s
image options).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ddhrl.core.geometry import GEOMETRY
from ddhrl.data import builtin, images, quickdraw, raster, strokes
from ddhrl.data.base import DataError, Drawing, Drawings

__all__ = ["DataError", "Drawings", "load", "root"]

ROOT_VARIABLE = "DDHRL_DATA"
ROOT_PREFIX = "data:"


def root() -> Path:
    """The data root of ``data:`` specs: ``$DDHRL_DATA``, else ``../shared/data`` beside this
    checkout (the Quick, Draw! files under ``quickdraw/``, the held-out sets under ``eval/``)."""
    where = os.environ.get(ROOT_VARIABLE)
    return Path(where) if where else Path(__file__).resolve().parents[3] / "shared" / "data"

FILE_SUFFIXES = (".ndjson", ".npz", ".npy", *images.IMAGE_SUFFIXES)
MIN_SIZE = 8


@dataclass(frozen=True, eq=False)
class _Part:
    """One source's drawings before selection: stroke drawings, or images already at size."""

    items: list[Drawing] | np.ndarray
    labels: np.ndarray | None
    fit: bool = True  # stroke drawings: fit the bounding box; False = unit-square coordinates

    def empty(self) -> np.ndarray:
        if isinstance(self.items, np.ndarray):
            return images.is_blank(self.items)
        return np.array([len(d) == 0 for d in self.items], dtype=bool)


def load(spec: str, size: int = GEOMETRY.canvas_px, *, limit: int | None = None,
         seed: int = 0) -> Drawings:
    """Load target drawings as ``(N, size, size)`` float32 ink in [0, 1] (ink = 1).

    Args:
      spec: what to load (see the module docstring).
      size: canvas side in pixels (default: the envs', ``ddhrl.core.geometry.GEOMETRY``).
      limit: keep at most this many drawings, evenly spaced through the source's order (so a
        file sorted by category still yields a spread of categories); only these are rendered.
      seed: seed of the builtin set (files ignore it).
    """
    if not isinstance(size, int) or size < MIN_SIZE:
        raise DataError(f"size must be an int >= {MIN_SIZE}, got {size!r}")
    if limit is not None and (not isinstance(limit, int) or limit < 1):
        raise DataError(f"limit must be a positive int or None, got {limit!r}")
    parts, skipped = _read(spec, size, seed)
    empties = [p.empty() for p in parts]
    kept = [np.flatnonzero(~e) for e in empties]
    available, dropped = sum(len(k) for k in kept), int(sum(e.sum() for e in empties))
    if available == 0:
        raise DataError(f"{spec}: no drawings with ink ({dropped} empty ones dropped)")
    wanted = available if limit is None else min(limit, available)
    chosen = (np.arange(wanted) * available) // wanted  # evenly spaced, increasing
    picks, offset = [], 0
    for k in kept:
        mine = chosen[(chosen >= offset) & (chosen < offset + len(k))] - offset
        picks.append(k[mine])
        offset += len(k)
    has_labels = all(p.labels is not None for p in parts)
    rendered = _render(parts, picks, size)
    bad = np.flatnonzero(~np.isfinite(rendered).all(axis=(1, 2)))
    if bad.size:
        raise DataError(f"{spec}: drawing {int(bad[0])} of those loaded renders to non-finite ink")
    return Drawings(
        images=rendered,
        labels=np.concatenate([p.labels[i] for p, i in zip(parts, picks, strict=True)])
        if has_labels
        else None,
        source=spec,
        available=available,
        dropped=dropped,
        skipped=skipped,
    )


def _render(parts: list[_Part], picks: list[np.ndarray], size: int) -> np.ndarray:
    """Images of the picked drawings, in order; all stroke drawings rasterised in one call."""
    is_raster = [isinstance(p.items, np.ndarray) for p in parts]
    in_pixels = [
        raster.fit_to_canvas(part.items[i], size) if part.fit else [s * size for s in part.items[i]]
        for part, pick, r in zip(parts, picks, is_raster, strict=True)
        if not r
        for i in pick
    ]
    rendered, cursor, out = raster.rasterise(in_pixels, size), 0, []
    for part, pick, r in zip(parts, picks, is_raster, strict=True):
        if r:
            out.append(part.items[pick])
        else:
            out.append(rendered[cursor : cursor + len(pick)])
            cursor += len(pick)
    return np.concatenate(out)


def _read(spec: str, size: int, seed: int) -> tuple[list[_Part], tuple[str, ...]]:
    """The spec's sources, and the names of a directory's files that are not drawings."""
    if not isinstance(spec, str) or not spec:
        raise DataError(f"data spec must be a non-empty string, got {spec!r}")
    if spec == "builtin" or spec.startswith("builtin:"):
        split = spec.partition(":")[2] or "train"
        if split not in builtin.SPLIT_SIZES:
            raise DataError(f"builtin has splits {'/'.join(builtin.SPLIT_SIZES)}, not {split!r}")
        drawings, labels = builtin.generate(split, seed)
        return [_Part(drawings, labels, fit=False)], ()
    if spec.startswith("quickdraw:"):
        categories = quickdraw.parse_categories(spec.removeprefix("quickdraw:"))
        return [_Part(*strokes.read_ndjson(quickdraw.category_file(c))) for c in categories], ()
    below_root = spec.startswith(ROOT_PREFIX)
    path, split = _path_and_split(spec.removeprefix(ROOT_PREFIX) if below_root else spec)
    if below_root:
        path = below_data_root(path)
    if path.is_dir():
        everything = _directory_files(path)
        files = [p for p in everything if p.suffix.lower() in FILE_SUFFIXES]
        if not files:
            raise DataError(f"{path}: no {'/'.join(FILE_SUFFIXES)} files in this directory")
        if below_root:  # a file of the directory may itself link out of the root
            files = [below_data_root(f) for f in files]
        skipped = tuple(p.name for p in everything if p.suffix.lower() not in FILE_SUFFIXES)
        return [_read_file(f, split, size) for f in files], skipped
    if path.is_file():
        return [_read_file(path, split, size)], ()
    if below_root:
        raise DataError(f"no {path} under the data root (set {ROOT_VARIABLE} to the folder "
                        "that holds quickdraw/ and eval/)")
    raise DataError(
        f"unknown data spec {spec!r}: not builtin[:train|test], quickdraw:<categories>, "
        "or an existing file or directory"
    )


def below_data_root(relative: Path) -> Path:
    """``root() / relative``, or DataError if it resolves (``..`` and symbolic links followed)
    to a path outside the data root: ``data:`` specs name files below it and nothing else."""
    path = root() / relative
    try:
        base, resolved = root().resolve(), path.resolve()
    except (OSError, RuntimeError) as e:  # a symbolic link loop
        raise DataError(f"data:{relative}: cannot resolve {path}: {e}") from None
    if not resolved.is_relative_to(base):
        raise DataError(f"data:{relative} leaves the data root {base} (it is {resolved}); "
                        "data: paths must stay below it")
    return path


def _directory_files(path: Path) -> list[Path]:
    """The files directly inside ``path``, in name order."""
    try:
        return sorted(p for p in path.iterdir() if p.is_file())
    except OSError as e:
        raise DataError(f"{path}: cannot list this directory: {e.strerror or e}") from None


def _path_and_split(spec: str) -> tuple[Path, str | None]:
    """``"a.npz:test"`` -> ``(Path("a.npz"), "test")``; no known split suffix -> ``None``."""
    head, _, tail = spec.rpartition(":")
    if head and tail in strokes.STROKE3_SPLITS:
        return Path(head).expanduser(), tail
    return Path(spec).expanduser(), None


def _read_file(path: Path, split: str | None, size: int) -> _Part:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _Part(*strokes.read_stroke3_npz(path, split))
    if split is not None:
        raise DataError(f"{path}: split {split!r} given, but only stroke-3 .npz files have splits")
    if suffix == ".ndjson":
        return _Part(*strokes.read_ndjson(path))
    if suffix == ".npy":
        return _Part(*images.read_bitmap_npy(path, size))
    if suffix in images.IMAGE_SUFFIXES:
        return _Part(images.read_image(path, size)[None], None)
    want = "/".join(FILE_SUFFIXES)
    raise DataError(f"{path}: unsupported file type {suffix or '(none)'}; want {want}")
