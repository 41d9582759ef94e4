"""The built-in procedural target set: simple doodles that need no files and no network.

Shapes: lines, polylines, polygons, circles/ellipses, arcs, spirals, zigzags, stars, and the
digits 0-9 and capitals A-Z of a small stroke font (:data:`FONT`, polylines on a 4 x 6 grid).
Each drawing gets a random rotation (glyphs only a slight tilt and slant, so they stay
readable), a size whose longer side spans 60-92 % of the usable canvas, and a random position
that keeps it inside ``PLACE_MARGIN`` of the edges. Drawings are made in unit-square
coordinates (x right, y down) and scaled to the canvas by the loader, not fitted, so size and
position vary. Labels are the kind (``"circle"``, ...) or the character.

Splits: ``train`` (2000 drawings) and ``test`` (200) come from independent random streams of
the same seed, so they are deterministic and (with continuous random parameters) disjoint.
"""

from __future__ import annotations

import numpy as np

from ddhrl.data.base import Drawing

SPLIT_SIZES = {"train": 2000, "test": 200}
_SPLIT_STREAM = {"train": 0, "test": 1}
PLACE_MARGIN = 0.06
"""Unit-square margin kept free of the drawing's bounding box (2.5 px on a 42 px canvas)."""
EXTENT = (0.6, 0.92)
"""Range of the longer bounding-box side, as a fraction of the usable canvas."""

# Stroke font on a grid x 0..4 (right), y 0..6 (down). Strokes are separated by "|", points by
# spaces. Digits are narrower than letters so that 0 and O differ.
FONT = {
    "0": "1.2,0 2.8,0 3.6,1 3.6,5 2.8,6 1.2,6 0.4,5 0.4,1 1.2,0",
    "1": "1,1.2 2.2,0 2.2,6 | 1,6 3.4,6",
    "2": "0.3,1 1.2,0 2.8,0 3.7,1 3.7,2.2 0.3,6 3.9,6",
    "3": "0.3,0.8 1.2,0 2.8,0 3.7,0.9 3.7,2.1 2.8,3 1.4,3 | "
    "2.8,3 3.8,3.9 3.8,5.1 2.8,6 1.2,6 0.2,5.2",
    "4": "2.9,6 2.9,0 0.2,4.2 3.9,4.2",
    "5": "3.7,0 0.6,0 0.3,2.8 2.8,2.6 3.8,3.6 3.8,5 2.8,6 1.2,6 0.2,5.2",
    "6": "3.4,0.4 2.4,0 1.2,0 0.3,1 0.3,5 1.2,6 2.8,6 3.7,5 3.7,3.8 2.8,2.9 1.2,2.9 0.3,3.8",
    "7": "0.2,0 3.8,0 1.4,6",
    "8": "1.2,0 2.8,0 3.6,0.8 3.6,2.2 2.8,3 1.2,3 0.3,3.9 0.3,5.1 1.2,6 2.8,6 3.7,5.1 3.7,3.9 "
    "2.8,3 1.2,3 0.4,2.2 0.4,0.8 1.2,0",
    "9": "3.7,2.2 2.8,3.1 1.2,3.1 0.3,2.2 0.3,1 1.2,0 2.8,0 3.7,1 3.7,5 2.8,6 1.4,6 0.5,5.5",
    "A": "0,6 2,0 4,6 | 0.7,4 3.3,4",
    "B": "0,3 3,3 3.9,2.2 3.9,0.8 3,0 0,0 0,6 3.1,6 4,5.1 4,3.9 3,3",
    "C": "4,1 3,0 1,0 0,1 0,5 1,6 3,6 4,5",
    "D": "0,0 0,6 2.3,6 4,4.4 4,1.6 2.3,0 0,0",
    "E": "4,0 0,0 0,6 4,6 | 0,3 3,3",
    "F": "4,0 0,0 0,6 | 0,3 3,3",
    "G": "4,1 3,0 1,0 0,1 0,5 1,6 3,6 4,5 4,3.4 2.2,3.4",
    "H": "0,0 0,6 | 4,0 4,6 | 0,3 4,3",
    "I": "1,0 3,0 | 2,0 2,6 | 1,6 3,6",
    "J": "1.2,0 4,0 | 3.2,0 3.2,5 2.3,6 1,6 0.2,5.1",
    "K": "0,0 0,6 | 4,0 0,4 | 1.4,2.6 4,6",
    "L": "0,0 0,6 4,6",
    "M": "0,6 0,0 2,3.4 4,0 4,6",
    "N": "0,6 0,0 4,6 4,0",
    "O": "1.4,0 2.6,0 4,1.4 4,4.6 2.6,6 1.4,6 0,4.6 0,1.4 1.4,0",
    "P": "0,6 0,0 3,0 4,1 4,2.2 3,3.2 0,3.2",
    "Q": "1.4,0 2.6,0 4,1.4 4,4.6 2.6,6 1.4,6 0,4.6 0,1.4 1.4,0 | 2.4,4.4 4,6.2",
    "R": "0,6 0,0 3,0 4,1 4,2.2 3,3.2 0,3.2 | 2,3.2 4,6",
    "S": "4,1 3,0 1,0 0,1 0,2 1,3 3,3 4,4 4,5 3,6 1,6 0,5",
    "T": "0,0 4,0 | 2,0 2,6",
    "U": "0,0 0,5 1,6 3,6 4,5 4,0",
    "V": "0,0 2,6 4,0",
    "W": "0,0 1,6 2,2.4 3,6 4,0",
    "X": "0,0 4,6 | 4,0 0,6",
    "Y": "0,0 2,3 4,0 | 2,3 2,6",
    "Z": "0,0 4,0 0,6 4,6",
}


def glyph(char: str) -> Drawing:
    """The stroke-font glyph of ``char`` in font-grid units."""
    return [
        np.array([[float(v) for v in point.split(",")] for point in stroke.split()])
        for stroke in FONT[char].split("|")
    ]


def _ring(angles: np.ndarray, radii: np.ndarray | float) -> np.ndarray:
    return np.stack([np.cos(angles), np.sin(angles)], axis=1) * np.reshape(radii, (-1, 1))


def _line(rng: np.random.Generator) -> Drawing:
    return [np.array([[-1.0, 0.0], [1.0, 0.0]])]


def _polyline(rng: np.random.Generator) -> Drawing:
    heading, points = rng.uniform(0, 2 * np.pi), [np.zeros(2)]
    for _ in range(rng.integers(2, 5)):
        step = rng.uniform(0.6, 1.2) * np.array([np.cos(heading), np.sin(heading)])
        points.append(points[-1] + step)
        # Turns of 35-145 degrees: sharp enough to read as corners, never folding back.
        heading += rng.choice([-1, 1]) * np.radians(rng.uniform(35, 145))
    return [np.array(points)]


def _polygon(rng: np.random.Generator) -> Drawing:
    n = int(rng.integers(3, 7))
    ring = _ring(np.linspace(0, 2 * np.pi, n + 1) + rng.uniform(0, 2 * np.pi), 1.0)
    return [ring * [1.0, rng.uniform(0.65, 1.0)]]


def _circle(rng: np.random.Generator) -> Drawing:
    return [_ring(np.linspace(0, 2 * np.pi, 33), 1.0) * [1.0, rng.uniform(0.7, 1.0)]]


def _arc(rng: np.random.Generator) -> Drawing:
    span = np.radians(rng.uniform(150, 300))
    return [_ring(np.linspace(0, span, int(span / np.radians(11)) + 2), 1.0)]


def _spiral(rng: np.random.Generator) -> Drawing:
    turns = rng.uniform(1.5, 2.2)
    angles = np.linspace(0, 2 * np.pi * turns, int(24 * turns) + 1)
    return [_ring(angles, np.linspace(0.1, 1.0, len(angles))) * [1.0, rng.choice([-1.0, 1.0])]]


def _zigzag(rng: np.random.Generator) -> Drawing:
    k = int(rng.integers(5, 8))
    ys = np.where(np.arange(k) % 2 == 0, 1.0, -1.0) * rng.uniform(0.25, 0.55)
    return [np.stack([np.linspace(-1, 1, k), ys], axis=1)]


def _star(rng: np.random.Generator) -> Drawing:
    style = rng.integers(3)
    if style == 0:  # pentagram, drawn as one crossing stroke
        return [_ring(np.radians(np.arange(6) * 144.0 - 90.0), 1.0)]
    points = 5 if style == 1 else 6
    angles = np.linspace(0, 2 * np.pi, 2 * points + 1) - np.pi / 2
    radii = np.where(np.arange(2 * points + 1) % 2 == 0, 1.0, rng.uniform(0.38, 0.5))
    return [_ring(angles, radii)]


SHAPES = {
    "line": _line,
    "polyline": _polyline,
    "polygon": _polygon,
    "circle": _circle,
    "arc": _arc,
    "spiral": _spiral,
    "zigzag": _zigzag,
    "star": _star,
}
GLYPH_SHARE = 1 / 3
"""Fraction of the set that are font glyphs (the rest is spread evenly over SHAPES)."""


def _glyph_transform(rng: np.random.Generator) -> np.ndarray:
    tilt, slant = np.radians(rng.uniform(-10, 10)), rng.uniform(-0.2, 0.2)
    c, s = np.cos(tilt), np.sin(tilt)
    return np.array([[c, -s], [s, c]]) @ np.array([[1.0, slant], [0.0, 1.0]])


def _place(drawing: Drawing, linear: np.ndarray, rng: np.random.Generator) -> Drawing:
    """Apply ``linear`` (2x2), then scale and move the bounding box to a random spot."""
    drawing = [s @ linear.T for s in drawing]
    points = np.concatenate(drawing)
    low, high = points.min(axis=0), points.max(axis=0)
    usable = 1.0 - 2.0 * PLACE_MARGIN
    scale = rng.uniform(*EXTENT) * usable / float((high - low).max())
    room = usable - (high - low) * scale
    corner = PLACE_MARGIN + rng.uniform(0.0, 1.0, 2) * room
    return [(s - low) * scale + corner for s in drawing]


def generate(split: str = "train", seed: int = 0) -> tuple[list[Drawing], np.ndarray]:
    """The ``split`` drawings for ``seed`` in unit-square coordinates, and their labels."""
    rng = np.random.default_rng([seed, _SPLIT_STREAM[split]])
    drawings, labels = [], []
    for _ in range(SPLIT_SIZES[split]):
        if rng.uniform() < GLYPH_SHARE:
            label = str(rng.choice(list(FONT)))
            shape, linear = glyph(label), _glyph_transform(rng)
        else:
            label = str(rng.choice(list(SHAPES)))
            angle = rng.uniform(0, 2 * np.pi)
            c, s = np.cos(angle), np.sin(angle)
            shape, linear = SHAPES[label](rng), np.array([[c, -s], [s, c]])
        drawings.append(_place(shape, linear, rng))
        labels.append(label)
    return drawings, np.array(labels)
