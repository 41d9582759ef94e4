"""An image of any size and colour (a photo or line art) as one target of ``size x size`` ink.

``prepare(path, size, Preprocess(...))`` runs these stages, each kept as a picture
(``save_stages`` writes them, ``NN_<stage>.png``, into an output folder):

1. ``grey``: the file decoded as ``ddhrl.data.images`` decodes a target, and with its safety:
   only Pillow's PNG and JPEG decoders, at most ``images.MAX_PIXELS`` pixels, a decompression
   bomb refused, colour to grey by Pillow's luma, transparent pixels white paper.
2. ``contrast`` (``contrast = p`` > 0): the grey levels stretched so that the ``p``-th
   percentile becomes black and the ``100 - p``-th white (clipped between): a grey pencil
   line on a grey scan, or a hazy photo, spans the whole range. ``0`` (the default) skips it.
3. ``edges`` (``edges=True``, for photos): the grey image resized so its longer side is
   ``EDGE_SCALE * size`` px, then a Canny-like edge map in numpy: Gaussian blur of ``sigma``
   px, Sobel gradient, thinning to the gradient's ridge (non-maximum suppression across the
   edge), and hysteresis (a ridge pixel of at least ``high`` times the strongest gradient is
   an edge, and so is one of at least ``low`` times it joined to an edge through such pixels).
   The 1 px edges are widened to 3 px (``EDGE_SCALE`` = 2 makes that the loaders' 1.5 px line
   at the target's size). A photo's ink is where its brightness changes, not its dark areas:
   without edges a photo becomes a dark blot the 50 strokes of a sketch cannot fill.
4. ``ink``: ink = 1 on blank paper = 0, as every target is (``ddhrl.data``). The edge map is
   ink already. Otherwise the grey levels are inverted by ``invert``: ``"auto"`` (the default)
   as ``ddhrl.data.images`` does (inverted when the median of the border pixels, the paper, is
   light), ``"yes"`` always (dark ink on light paper), ``"no"`` never (light ink on dark).
5. ``canvas``: the ink fitted to ``size x size`` as ``images.fit_square`` fits any image (the
   longer side resized to ``size``, aspect kept, centred on blank paper): the target. For a
   tiled sketch ``size`` is ``42 K``.

With the defaults (no contrast, no edges, ``invert="auto"``) the canvas is exactly the image
``ddhrl.data.load(path, size)`` loads. A file that is not a PNG or JPEG, or that cannot be
decoded, raises ``DataError`` with one line naming it; ``Preprocess.check`` refuses
parameters out of range with a ``ValueError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, NamedTuple

import numpy as np
from PIL import Image

from ddhrl.data import images
from ddhrl.data.base import DataError

INVERT = ("auto", "yes", "no")
EDGE_SCALE = 2
"""The edge map is computed at this many times the target's size, then resized to it."""
PICTURE_SIDE = 512
"""Longest side of a stage's picture: a scan's grey levels are shown shrunk to it."""
MIN_PICTURE_SIDE = 168
"""A stage smaller than this (the 42 px canvas) is shown enlarged, pixels kept square."""


@dataclass(frozen=True)
class Preprocess:
    """The parameters of ``prepare`` (module docstring)."""

    contrast: float = 0.0  # percentile clipped at each end; 0: no stretch
    edges: bool = False
    sigma: float = 1.0  # px at EDGE_SCALE * size: the blur before the gradient
    low: float = 0.1  # hysteresis thresholds, fractions of the strongest gradient
    high: float = 0.3
    invert: str = "auto"

    def check(self) -> Preprocess:
        if not (math.isfinite(self.contrast) and 0.0 <= self.contrast < 50.0):
            raise ValueError(f"--contrast must be a percentile in [0, 50), got {self.contrast}")
        if not (math.isfinite(self.sigma) and 0.0 <= self.sigma <= 16.0):
            raise ValueError(f"--edge-sigma must be in [0, 16] px, got {self.sigma}")
        if not (0.0 < self.low <= self.high <= 1.0):
            raise ValueError(f"--edge-thresholds must be 0 < low <= high <= 1, got "
                             f"{self.low:g},{self.high:g}")
        if self.invert not in INVERT:
            raise ValueError(f"--invert must be one of {'/'.join(INVERT)}, got {self.invert!r}")
        return self


class Prepared(NamedTuple):
    """A prepared target: ``canvas`` ``(size, size)`` float32 ink, and each stage's picture
    ``(name, (h, w) uint8 grey as shown, dark ink on light paper)`` in order."""

    canvas: np.ndarray
    stages: list[tuple[str, np.ndarray]]


def stretch(grey: np.ndarray, percentile: float) -> np.ndarray:
    """Grey levels linearly stretched: the ``percentile``-th level to 0, the
    ``100 - percentile``-th to 1, clipped. An image flat between them is returned as it is."""
    if percentile <= 0:
        return grey
    step = max(1, int(math.sqrt(grey.size / 2**20)))  # percentiles of about a million pixels
    low, high = np.percentile(grey[::step, ::step], [percentile, 100.0 - percentile])
    if high - low < 1e-6:
        return grey
    return np.clip((grey - low) / (high - low), 0.0, 1.0).astype(np.float32)


def resize_longer(grey: np.ndarray, side: int) -> np.ndarray:
    """``(h, w)`` -> its longer side ``side`` px, aspect kept (antialiased when shrinking)."""
    h, w = grey.shape
    scale = side / max(h, w)
    shape = (max(1, round(w * scale)), max(1, round(h * scale)))
    image = Image.fromarray(np.asarray(grey, np.float32))
    return np.asarray(image.resize(shape, Image.Resampling.BILINEAR), np.float32)


def _shifted(padded: np.ndarray, dy: int, dx: int, shape: tuple[int, int]) -> np.ndarray:
    """The ``shape`` window of ``padded`` (padded by 1 on each side) moved by ``(dy, dx)``."""
    h, w = shape
    return padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def gaussian_blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """Separable Gaussian blur of ``sigma`` px, edges reflected (``sigma = 0``: unchanged)."""
    if sigma <= 0:
        return image
    radius = max(1, math.ceil(3 * sigma))
    x = np.arange(-radius, radius + 1, dtype=np.float32)
    kernel = np.exp(-0.5 * (x / sigma) ** 2)
    kernel /= kernel.sum()
    out = image
    for axis in (0, 1):
        pad = [(0, 0), (0, 0)]
        pad[axis] = (radius, radius)
        padded = np.pad(out, pad, mode="reflect" if out.shape[axis] > radius else "edge")
        n = out.shape[axis]
        out = sum(k * np.take(padded, np.arange(i, i + n), axis=axis)
                  for i, k in enumerate(kernel))
    return out.astype(np.float32)


def sobel(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(gx, gy)``: the Sobel gradient of ``image`` (edges replicated), +x right, +y down."""
    p = np.pad(image, 1, mode="edge")
    s = lambda dy, dx: _shifted(p, dy, dx, image.shape)  # noqa: E731
    gx = (s(-1, 1) + 2 * s(0, 1) + s(1, 1)) - (s(-1, -1) + 2 * s(0, -1) + s(1, -1))
    gy = (s(1, -1) + 2 * s(1, 0) + s(1, 1)) - (s(-1, -1) + 2 * s(-1, 0) + s(-1, 1))
    return gx, gy


def thin(magnitude: np.ndarray, gx: np.ndarray, gy: np.ndarray) -> np.ndarray:
    """Non-maximum suppression: ``magnitude`` where it is a ridge across the edge (no smaller
    than both neighbours along the gradient, its direction rounded to 45 degrees), else 0."""
    angle = (np.rad2deg(np.arctan2(gy, gx)) + 180.0) % 180.0
    sector = (np.round(angle / 45.0).astype(int)) % 4  # 0: along x, 1: 45, 2: along y, 3: 135
    p = np.pad(magnitude, 1)
    steps = {0: (0, 1), 1: (1, 1), 2: (1, 0), 3: (1, -1)}
    ridge = np.zeros(magnitude.shape, bool)
    for index, (dy, dx) in steps.items():
        forward = _shifted(p, dy, dx, magnitude.shape)
        backward = _shifted(p, -dy, -dx, magnitude.shape)
        ridge |= (sector == index) & (magnitude >= forward) & (magnitude >= backward)
    return np.where(ridge, magnitude, 0.0)


def dilate(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one pixel in its 8 neighbours."""
    p = np.pad(mask, 1)
    out = mask.copy()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            out |= _shifted(p, dy, dx, mask.shape)
    return out


def hysteresis(strength: np.ndarray, low: float, high: float) -> np.ndarray:
    """Pixels of at least ``high``, and those of at least ``low`` joined to them (8-connected)
    through such pixels."""
    weak = strength >= low
    edges = strength >= high
    while True:
        grown = dilate(edges) & weak
        if np.array_equal(grown, edges):
            return edges
        edges = grown


def edge_map(grey: np.ndarray, sigma: float = 1.0, low: float = 0.1,
             high: float = 0.3) -> np.ndarray:
    """Canny-like edges of grey levels ``grey`` (module docstring, stage 3) as ink in {0, 1},
    edges 3 px wide; all 0 where the image has no gradient."""
    gx, gy = sobel(gaussian_blur(grey, sigma))
    magnitude = np.hypot(gx, gy)
    strongest = float(magnitude.max(initial=0.0))
    if strongest < 1e-6:
        return np.zeros_like(grey, np.float32)
    ridge = thin(magnitude, gx, gy) / strongest
    return dilate(hysteresis(ridge, low, high)).astype(np.float32)


def picture(stage: np.ndarray, is_ink: bool) -> np.ndarray:
    """A stage as the uint8 grey picture saved of it: grey levels as they are, ink dark on
    white paper; shrunk to ``PICTURE_SIDE`` or enlarged (nearest) to ``MIN_PICTURE_SIDE``."""
    shown = 1.0 - stage if is_ink else stage
    side = max(stage.shape)
    if side > PICTURE_SIDE:
        shown = resize_longer(shown, PICTURE_SIDE)
    elif side < MIN_PICTURE_SIDE:
        k = math.ceil(MIN_PICTURE_SIDE / side)
        shown = np.repeat(np.repeat(shown, k, axis=0), k, axis=1)
    return np.round(np.clip(shown, 0.0, 1.0) * 255).astype(np.uint8)


def prepare(source: Path | BinaryIO, size: int, options: Preprocess = Preprocess(), *,
            name: str | None = None, max_pixels: int = images.MAX_PIXELS) -> Prepared:
    """The target of ``size`` px of the image ``source`` (a path or an open binary file) and
    the picture of each stage (module docstring); ``name`` is what errors call it."""
    options.check()
    grey = images.decode_grey(source, name=name, max_pixels=max_pixels)
    stages = [("grey", picture(grey, False))]
    grey = stretch(grey, options.contrast)
    if options.contrast > 0:
        stages.append(("contrast", picture(grey, False)))
    if options.edges:
        ink = edge_map(resize_longer(grey, EDGE_SCALE * size), options.sigma, options.low,
                       options.high)
        stages.append(("edges", picture(ink, True)))
    elif options.invert == "auto":
        ink = images.ink_from_grey(grey)
    else:
        ink = 1.0 - grey if options.invert == "yes" else grey
    if not options.edges:
        stages.append(("ink", picture(ink, True)))
    canvas = images.fit_square(ink, size)
    stages.append(("canvas", picture(canvas, True)))
    return Prepared(canvas, stages)


def save_stages(prepared: Prepared, folder: Path) -> list[Path]:
    """Each stage's picture as ``folder/NN_<stage>.png`` (the folder is created)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (stage, pixels) in enumerate(prepared.stages, 1):
        path = folder / f"{i:02d}_{stage}.png"
        Image.fromarray(pixels).save(path)
        paths.append(path)
    return paths


def image_file(spec: str) -> Path | None:
    """The file a target spec names (a path, or a ``data:`` path below the data root) if it
    is one, else None (``builtin:test``, a directory, a stroke file's split...)."""
    from ddhrl import data  # the package imports this module's siblings

    if not isinstance(spec, str) or spec.startswith(("builtin", "quickdraw:")):
        return None
    path = Path(spec.removeprefix(data.ROOT_PREFIX)).expanduser()
    if spec.startswith(data.ROOT_PREFIX):
        path = data.below_data_root(path)
    return path if path.is_file() else None


def is_image_name(path: Path) -> bool:
    return path.suffix.lower() in images.IMAGE_SUFFIXES


__all__ = ["DataError", "Preprocess", "Prepared", "edge_map", "image_file", "prepare",
           "save_stages", "stretch"]
