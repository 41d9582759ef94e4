"""Drawing conditions: a tool on a surface, as the Stroker's physics and the real canvas see it.

The paper draws with a board marker on a whiteboard, a ballpoint pen on A4 paper and a crayon
on drawing paper, each tool in the same spring-mounted case (Fig. 7, 9). A ``DrawingCondition``
says what such a pairing changes; ``None`` (or 0 for the surface offset) keeps the scene's
value, so ``CONDITIONS["sim"]`` is the arm's scene exactly as the Stroker trained on it.

* ``pen_stiffness`` (N/m): the spring of the pen case (the XML's ``pen_slide``, 200 N/m).
* ``contact_friction``: sliding friction of the tip on the surface. MuJoCo gives a contact the
  larger of its two geoms' frictions (and the mean of their ``solref``), so the pen tip and the
  surface both get the value; the unchanged scene's contact has the surface plane's default
  friction 1.0 and time constant 0.012 s (the mean of the tip's 0.004 and the plane's 0.02).
* ``contact_timeconst`` (s): ``solref`` time constant of that contact; larger is a softer
  surface (a pad of drawing paper) that the tip sinks into. At least 2 time steps (4 ms).
* ``surface_height`` (m): where the surface really is, above the plane the Stroker aims at
  (``arms.SURFACE_Z``): a board's thickness or a calibration error; the spring takes it up.
* ``line_width`` (px on the 42 px canvas) and ``ink`` (opacity): how the tool marks the real
  canvas; ``line_width=None`` is the Commander's pen width. The canvas is 0.5 cm per pixel,
  so widths are the Commander's scale (1.5 px = 7.5 mm), thinner or thicker for the tool,
  not a ballpoint's 0.7 mm, which would vanish at this resolution.

The numbers of the three presets are our estimates of the pairings (the paper gives none).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from ddhrl.stroker import arms

MIN_TIMECONST = 0.004


@dataclass(frozen=True)
class DrawingCondition:
    """A drawing tool on a surface (see the module docstring for each field)."""

    description: str = ""
    pen_stiffness: float | None = None
    contact_friction: float | None = None
    contact_timeconst: float | None = None
    surface_height: float = 0.0
    line_width: float | None = None
    ink: float = 1.0

    def __post_init__(self):
        for name in ("pen_stiffness", "contact_friction", "line_width"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"DrawingCondition.{name} must be > 0, got {value}")
        if self.contact_timeconst is not None and self.contact_timeconst < MIN_TIMECONST:
            raise ValueError(
                f"DrawingCondition.contact_timeconst must be >= {MIN_TIMECONST} s (2 time steps),"
                f" got {self.contact_timeconst}"
            )
        if not abs(self.surface_height) < 0.01:
            raise ValueError(
                f"DrawingCondition.surface_height must be within +-1 cm, got {self.surface_height}"
            )
        if not 0.0 < self.ink <= 1.0:
            raise ValueError(f"DrawingCondition.ink must be in (0, 1], got {self.ink}")

    @property
    def changes_physics(self) -> bool:
        return (
            self.pen_stiffness is not None
            or self.contact_friction is not None
            or self.contact_timeconst is not None
            or self.surface_height != 0.0
        )


CONDITIONS: dict[str, DrawingCondition] = {
    "sim": DrawingCondition("the Stroker's training scene, unchanged"),
    # Felt on melamine: slippery and hard; the board lifts the surface 1 mm; a bold line.
    "marker_whiteboard": DrawingCondition(
        "board marker on a whiteboard",
        pen_stiffness=150.0, contact_friction=0.15, contact_timeconst=0.004,
        surface_height=0.001, line_width=2.0,
    ),
    # A ball on paper over a desk: moderate friction, slight give; a thin line.
    "ballpoint_a4": DrawingCondition(
        "ballpoint pen on A4 paper",
        pen_stiffness=250.0, contact_friction=0.3, contact_timeconst=0.008,
        surface_height=0.0, line_width=1.0,
    ),
    # Wax drags on a soft pad of drawing paper, pressed by a stiffer spring; a broad, light line.
    "crayon_paper": DrawingCondition(
        "crayon on drawing paper",
        pen_stiffness=400.0, contact_friction=0.7, contact_timeconst=0.02,
        surface_height=0.0005, line_width=2.0, ink=0.8,
    ),
}


def get(name: str) -> DrawingCondition:
    if name not in CONDITIONS:
        raise ValueError(f"unknown drawing condition {name!r}; known: {', '.join(CONDITIONS)}")
    return CONDITIONS[name]


SCENE_FIELDS = ("jnt_stiffness", "geom_friction", "geom_solref", "geom_pos")
"""The model arrays a condition sets."""


def scene_fields(model: mujoco.MjModel, condition: DrawingCondition) -> dict[str, np.ndarray]:
    """``SCENE_FIELDS`` of the Stroker scene ``model`` with ``condition``'s physics (copies;
    ``model`` is left alone). MuJoCo and MJX models take them alike: ``apply_to_model`` sets them
    in place, and the deployed rollout passes them to MJX as arrays, so that every condition runs
    the same compiled program."""
    fields = {name: np.array(getattr(model, name)) for name in SCENE_FIELDS}
    tip, surface = model.geom("pen_tip").id, model.geom("surface").id
    contact = [tip, surface]
    if condition.pen_stiffness is not None:
        fields["jnt_stiffness"][model.joint("pen_slide").id] = condition.pen_stiffness
    if condition.contact_friction is not None:
        fields["geom_friction"][contact, 0] = condition.contact_friction
    if condition.contact_timeconst is not None:
        fields["geom_solref"][contact, 0] = condition.contact_timeconst
    fields["geom_pos"][surface, 2] += condition.surface_height
    return fields


def set_native_scene(model: mujoco.MjModel, fields: dict[str, np.ndarray]) -> None:
    """Set ``fields`` (``scene_fields``) on ``model`` for native MuJoCo, in place. MuJoCo keeps a
    geom compiled at its body's origin there (its ``geom_sameframe`` shortcut ignores a later
    ``geom_pos``), so the moved surface would stay put: every geom is freed of the shortcut.
    MJX reads ``geom_pos`` as it is and needs no such change."""
    for name, value in fields.items():
        getattr(model, name)[:] = value
    model.geom_sameframe[:] = mujoco.mjtSameFrame.mjSAMEFRAME_NONE


def apply_to_model(model: mujoco.MjModel, condition: DrawingCondition) -> None:
    """Set ``condition``'s physics on the Stroker scene ``model``, in place."""
    for name, value in scene_fields(model, condition).items():
        getattr(model, name)[:] = value


def surface_z(condition: DrawingCondition) -> float:
    """Height of the real drawing surface in the world frame."""
    return float(arms.SURFACE_Z + condition.surface_height)


def physics_summary(model: mujoco.MjModel) -> dict[str, float]:
    """The scene values a condition sets (for reports and tests)."""
    tip, surface = model.geom("pen_tip").id, model.geom("surface").id
    return {
        "pen_stiffness": float(model.jnt_stiffness[model.joint("pen_slide").id]),
        "contact_friction": float(np.max(model.geom_friction[[tip, surface], 0])),
        "contact_timeconst": float(np.mean(model.geom_solref[[tip, surface], 0])),
        "surface_height": float(model.geom_pos[surface, 2]),
    }

