"""Types shared by the data loaders.

A *drawing* is a list of strokes, each stroke an ``(n, 2)`` float array of ``(x, y)`` points
(x right, y down) in the source's own units; consecutive points of a stroke are joined by ink.
A stroke of one point is a dot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Drawing = list[np.ndarray]

MAX_COORDINATE = 1e12
"""Largest coordinate magnitude a drawing may have, in any units. Far beyond every format's
range (screen pixels, font units, 0..255), and small enough that differences, sums and scales
of coordinates stay finite: bigger values are damage, refused rather than rendered as a dot."""


class DataError(ValueError):
    """Bad data or a bad data spec; the message is one line naming the file and the problem."""

    def __init__(self, message: str):
        # File names and the names a file quotes may hold line breaks: the message stays one
        # line, with each break written as \n.
        super().__init__("\\n".join(str(message).splitlines()))


MESSAGE_CHARS = 200
"""Longest error text quoted from a library (some quote the bytes they choked on)."""


def first_line(error: BaseException) -> str:
    """``"TypeName: first line of the message"``, shortened, for one-line error reports."""
    text = (str(error).splitlines() or [""])[0][:MESSAGE_CHARS]
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


@dataclass(frozen=True, eq=False)
class Drawings:
    """A loaded set of target images.

    Attributes:
      images: ``(N, size, size)`` float32 in [0, 1], ink = 1, blank paper = 0.
      labels: ``(N,)`` str array (category, character, ...) where the source has labels, else None.
      source: the spec this was loaded from.
      available: non-empty drawings in the source; ``N == available`` unless ``limit`` cut it.
      dropped: empty drawings (no ink) skipped in the source.
      skipped: files of a directory spec that are not drawings (their suffix), by name.
    """

    images: np.ndarray
    labels: np.ndarray | None
    source: str
    available: int
    dropped: int
    skipped: tuple[str, ...] = ()

    def __len__(self) -> int:
        return len(self.images)
