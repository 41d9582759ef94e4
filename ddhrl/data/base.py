"""Types shared by the data loaders.

A *drawing* is a list of strokes, each stroke an ``(n, 2)`` float array of ``(x, y)`` points
(x right, y down) in the source's own units; consecutive points of a stroke are joined by ink.
A stroke of one point is a dot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

Drawing = list[np.ndarray]


class DataError(ValueError):
    """Bad data or a bad data spec; the message is one line naming the file and the problem."""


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
