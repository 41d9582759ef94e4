"""The one canvas geometry that the Commander, the Stroker, the data and deployment share.

The Commander draws on ``canvas_px`` x ``canvas_px`` pixels, each stroke ending inside the square
of half-size ``half_size_px`` around its pen, with a pen ``pen_width_px`` wide; the Stroker's arm
draws the same canvas on the table, ``metres_per_px`` a pixel (paper §IV-A: 42 px on a 21 cm
drawing area). Both envs' configs hold it as ``geometry``, which must be ``GEOMETRY``: a
Commander and a Stroker built here always agree, a checkpoint's ``config.json`` records the
geometry it was trained on, and one trained on another geometry is refused when it is loaded.
"""

from __future__ import annotations

import dataclasses

from ddhrl.core import canvas

DRAWING_HALF_SIZE = 0.105
"""Half the side of the 21 x 21 cm drawing area on the table (m): the paper's canvas."""


@dataclasses.dataclass(frozen=True)
class Geometry:
    canvas_px: int = 42
    """Canvas height = width in pixels (paper: 42)."""
    half_size_px: float = 5.0
    """Half-size in pixels of the square around the pen that holds a stroke's end point."""
    pen_width_px: float = canvas.PEN_WIDTH
    """Stroke diameter in pixels (the one the target data is rasterised with)."""
    metres_per_px: float = 0.005
    """The canvas on the table: 0.5 cm a pixel, the 42 px canvas is the 21 cm drawing area."""

    def __post_init__(self):
        if self.canvas_px < 2:
            raise ValueError(f"canvas_px must be >= 2, got {self.canvas_px}")
        if not 0.0 < self.half_size_px <= self.canvas_px:
            raise ValueError(f"half_size_px must be in (0, {self.canvas_px}], got "
                             f"{self.half_size_px}")
        if self.pen_width_px <= 0.0 or self.metres_per_px <= 0.0:
            raise ValueError("pen_width_px and metres_per_px must be positive")
        area = self.canvas_px * self.metres_per_px
        if abs(area - 2 * DRAWING_HALF_SIZE) > 1e-9:
            raise ValueError(f"canvas_px * metres_per_px = {area} m must be the drawing area's "
                             f"side, {2 * DRAWING_HALF_SIZE} m")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.canvas_px, self.canvas_px)


GEOMETRY = Geometry()
"""The geometry of every env, dataset and deployment in this build."""


def check(geometry: Geometry, owner: str) -> None:
    """Raises ``ValueError`` naming the first field in which ``geometry`` is not ``GEOMETRY``."""
    if isinstance(geometry, Geometry):
        for field in dataclasses.fields(Geometry):
            ours, built = getattr(geometry, field.name), getattr(GEOMETRY, field.name)
            if ours != built:
                raise ValueError(f"{owner}.geometry.{field.name} {ours} is not this build's "
                                 f"ddhrl.core.geometry.GEOMETRY.{field.name} {built}")
    if geometry != GEOMETRY:
        raise ValueError(f"{owner}.geometry {geometry} is not this build's "
                         f"ddhrl.core.geometry.GEOMETRY {GEOMETRY}")
