"""The arms a Stroker can move: each is its scene (``xml/<arm>_pen.xml``) plus this small spec.

The Stroker's state is joint angles (paper §III-D), so any arm can be a Stroker: everything the
env, the rollout, the sync and the export need to know of an arm beyond its MuJoCo model is an
``Arm``, found by name in ``ARMS`` (``StrokerConfig.robot``). Its kinematics come from the model
itself (``ddhrl.stroker.robot``); its nine start poses are solved from this spec when the arm is
first used, not typed in.

What every arm shares: the workbench and the pen. The table top (with the paper) is the world's
``z = SURFACE_Z``; the world frame is the arm's base frame, z up; the pen is the same spring pen,
``PEN_TRAVEL`` of travel, mounted at the flange along its +z. The drawing area is a 21 x 21 cm
square on the table centred at the arm's ``drawing_centre``, with canvas x along world +x and
canvas y (down) along world -y, so the arm stands at the page's bottom edge like a person sitting
at a desk. This module imports neither JAX nor MuJoCo: configs read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SURFACE_Z = 0.0
"""Height of the drawing surface (the table top with the paper on it)."""
PEN_TRAVEL = 0.015
"""How far the pen can slide back into its case (m); beyond it the case itself hits the paper."""
LIFT = 0.015
"""Height of a lifted pen tip above the surface (m); the initial poses' tip height."""
INITIAL_POSE_GRID = 0.07
"""Spacing of the initial poses' 3 x 3 grid of tip positions (m)."""
INITIAL_POSE_COUNT = 9
CENTRE_POSE = INITIAL_POSE_COUNT // 2
"""The initial pose whose tip hovers over the drawing area's centre."""


@dataclass(frozen=True)
class Arm:
    """One arm: what its scene does not say, and where each number comes from (its scene's
    header says where the model's come from)."""

    name: str
    title: str
    """The arm in words, for messages and file headers."""
    scene: str
    """Its scene, a file in ``ddhrl.stroker.config.XML_DIR``."""
    joint_names: tuple[str, ...]
    """The arm's hinges from base to flange, as named in the scene (joints and servos); their
    qpos come first, the pen's slide right after."""
    joint_lower: tuple[float, ...]
    joint_upper: tuple[float, ...]
    """Joint position limits (rad); the scene's ranges and servo control ranges are these."""
    joint_speed: tuple[float, ...]
    """rad/s, per joint: the export's check."""
    joint_acceleration: tuple[float, ...]
    """rad/s^2, per joint: the export's check."""
    joint_jerk: tuple[float, ...] | None
    """rad/s^3, per joint, or None where the maker publishes none (then not checked)."""
    tcp_speed: float
    """m/s: the export's check on the pen tip's speed."""
    limits_source: str
    """Where the limits above come from, in words (the export's messages cite it)."""
    tip_offset: float
    """Flange-to-pen-tip distance along the flange's z axis with the spring relaxed (m); the
    scene's pen-tip site must sit there (``ddhrl.stroker.robot`` checks)."""
    safety: tuple[tuple[str, float], ...]
    """``(name, radius)``: points that must stay ``radius`` above the surface, each a body's
    origin or a site of the scene (the links around the joints, the tool's lowest part)."""
    preferred_pen_angles: tuple[float, float]
    """The pen's preferred Euler angles ``(gamma, psi)`` (``ddhrl.stroker.robot.pen_angles``)."""
    drawing_centre: tuple[float, float]
    """World (x, y) of the drawing area's centre."""
    seed_pose: tuple[float, ...]
    """Joint angles the initial poses' inverse kinematics starts from and, where the arm is
    redundant, stays as near as the pen allows: it picks the branch (elbow up, wrist out)."""
    programs: tuple[str, ...] = ()
    """Robot program formats its controller runs (``ddhrl.cli.export``), e.g. "urscript"."""
    flange_site: str = "flange"
    tip_site: str = "pen_tip"
    pen_joint: str = "pen_slide"

    @property
    def joint_count(self) -> int:
        return len(self.joint_names)

    def __post_init__(self):
        n = self.joint_count
        per_joint = [self.joint_lower, self.joint_upper, self.joint_speed,
                     self.joint_acceleration, self.seed_pose, self.joint_jerk]
        if any(len(values) != n for values in per_joint if values is not None):
            raise ValueError(f"arm {self.name}: every per-joint tuple needs {n} values")
        if not all(lo < hi for lo, hi in zip(self.joint_lower, self.joint_upper, strict=True)):
            raise ValueError(f"arm {self.name}: a joint's lower limit is not below its upper")


_DEG = math.pi / 180.0

UR5E = Arm(
    name="ur5e",
    title="UR5e",
    scene="ur5e_pen.xml",
    joint_names=("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3"),
    # Working range +-360 deg; the scene's elbow +-180 deg (UR's own elbow range, which the
    # upper arm and forearm cannot pass without colliding).
    joint_lower=(-2 * math.pi, -2 * math.pi, -math.pi, -2 * math.pi, -2 * math.pi, -2 * math.pi),
    joint_upper=(2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi),
    joint_speed=(180 * _DEG,) * 6,
    # UR publishes no joint acceleration limit: ours, with room above what the Stroker's servo
    # ramps ask where a stroke starts.
    joint_acceleration=(80.0,) * 6,
    joint_jerk=None,
    tcp_speed=1.0,
    limits_source="Universal Robots, UR5e technical specifications (e-Series): +-360 deg, "
                  "180 deg/s, TCP 1 m/s; the acceleration limit is ours",
    # The 2F-85 with its coupling reaches 0.15 m, the pen case ends at 0.19 m and the pen sticks
    # out of the case by PEN_TRAVEL.
    tip_offset=0.205,
    # The link radii around the joint frames 1..6 (DH frames: the origins of the bodies after
    # the shoulder, and the flange) and the gripper's closed fingertips.
    safety=(("upper_arm_link", 0.075), ("forearm_link", 0.06), ("wrist_1_link", 0.06),
            ("wrist_2_link", 0.05), ("wrist_3_link", 0.05), ("flange", 0.05),
            ("fingertips", 0.012)),
    # The pen leans 15 degrees back towards the robot, as a person's pen leans towards the
    # writer, and is not tilted sideways.
    preferred_pen_angles=(15 * _DEG, 0.0),
    # 0.5 m in front of the base axis: the arm reaches every corner with its elbow up and its
    # wrist well clear of the table.
    drawing_centre=(0.0, 0.5),
    seed_pose=(-1.9, -1.45, 2.3, -2.7, -1.5, -0.3),
    programs=("urscript",),
)

PANDA = Arm(
    name="panda",
    title="Franka Emika Panda",
    scene="panda_pen.xml",
    joint_names=tuple(f"joint{i}" for i in range(1, 8)),
    joint_lower=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
    joint_upper=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
    joint_speed=(2.175,) * 4 + (2.61,) * 3,
    joint_acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
    joint_jerk=(7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
    tcp_speed=1.7,
    limits_source="Franka Control Interface documentation, robot and interface "
                  "specifications: joint position, velocity, acceleration and jerk limits, "
                  "Cartesian translation 1.7 m/s",
    # The pen holder's adapter and clamp reach 0.05 m, the pen case ends at 0.12 m and the pen
    # sticks out of the case by PEN_TRAVEL (xml/panda_pen.xml).
    tip_offset=0.135,
    # The link radii around the upper arm's end, the elbow, the wrist (joints 5 and 6 share
    # its origin), link 7 and the flange, and the holder's clamp.
    safety=(("link3", 0.06), ("link4", 0.06), ("link5", 0.06), ("link7", 0.05),
            ("flange", 0.045), ("holder_end", 0.02)),
    preferred_pen_angles=UR5E.preferred_pen_angles,
    # 0.6 m in front of the base axis along +y, the page's bottom edge towards the arm as the
    # UR5e's: nearer, the elbow folds and the wrist bends towards their limits (0.5 m: 0.31 and
    # 0.40 rad left at the initial poses; here 0.62 and 0.58, every other joint 1 rad or more).
    drawing_centre=(0.0, 0.6),
    # Joint 1 turned to face +y, elbow up, the flange's x axis along the page's x.
    seed_pose=(math.pi / 2, 0.3, 0.0, -2.2, 0.0, 2.5, math.pi / 2),
)

ARMS: dict[str, Arm] = {arm.name: arm for arm in (UR5E, PANDA)}
DEFAULT = UR5E.name
"""The arm of a Stroker whose config names none (every run saved before arms had names)."""


def get(name: str) -> Arm:
    if name not in ARMS:
        raise ValueError(f"unknown robot {name!r}; known: {', '.join(ARMS)}")
    return ARMS[name]
