"""The Stroker's settings: its env (``StrokerConfig``, with the scene's physics overrides
``PhysicsOptions`` and Eq. 2's ``RewardScales``), its training runs (``StrokerTrainConfig``,
``PRESETS``), the scene file it simulates and who simulates it (``SIMS``, ``default_sim``).

They live apart from the env so that deployment, the command line and saved runs can read and
check a Stroker's settings without building an env or importing MJX's machinery; every run saves
its ``StrokerTrainConfig`` as ``config.json``, so a field's meaning must not change under it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import jax
import mujoco

from ddhrl.core.geometry import GEOMETRY, Geometry
from ddhrl.core.geometry import check as check_geometry
from ddhrl.sac import SACConfig
from ddhrl.stroker import arms

XML_DIR = Path(__file__).resolve().parents[2] / "xml"
"""The repository's scene files; ``StrokerConfig.xml_path`` is relative to it."""
SCENE = arms.UR5E.scene
"""The UR5e holding the spring pen: the default arm's scene."""
XML_PATH = XML_DIR / SCENE


def scene_file(xml_path: str | Path) -> Path:
    """The scene file ``xml_path`` names (``StrokerConfig.xml_path``): a path relative to
    ``XML_DIR``, or an absolute one; an absolute one that is not here (a run saved on another
    machine, whose configs recorded absolute paths) falls back to ``XML_DIR``'s file of its
    name. Raises ``FileNotFoundError`` where neither exists."""
    path = Path(xml_path)
    candidates = [path, XML_DIR / path.name] if path.is_absolute() else [XML_DIR / path]
    for candidate in candidates:
        try:
            if candidate.is_file():
                return candidate
        except (OSError, ValueError):  # a path no file can have, e.g. with a NUL byte
            continue
    raise FileNotFoundError(f"Stroker scene {str(xml_path)!r} not found (relative paths are "
                            f"to {XML_DIR})")

MODES = ("kinematic", "physics")

ACTIONS = ("joint_delta", "ik_residual")

RAMP_PROFILES = ("linear", "smooth")

SIMS = ("mjx", "mujoco", "kinematic")
"""Who executes a stroke: MJX (jitted, vmapped; any device), native MuJoCo
(``ddhrl.stroker.native``: the host's cores, a host loop over strokes) or forward kinematics (no
dynamics)."""

def default_sim() -> str:
    """The physics simulator for this process, where none is named (``DEFAULT_SIM`` in words):
    MJX where JAX has a GPU, native MuJoCo otherwise (``slow_sim_note``)."""
    return "mjx" if jax.default_backend() == "gpu" else "mujoco"


DEFAULT_SIM = "mjx where JAX has a GPU, native mujoco elsewhere"
"""``default_sim``'s rule, as the command lines' help says it."""


def slow_sim_note(sim: str) -> str | None:
    """Why ``sim`` is a slow choice on this process's device, or None: MJX on a CPU runs its
    scan of small steps far slower than MuJoCo's C engine does."""
    if sim == "mjx" and jax.default_backend() != "gpu":
        return ("MJX on a CPU runs many times slower than native MuJoCo (--sim mujoco, the "
                "default here): expect a long run")
    return None

_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}

INTEGRATORS = tuple(_INTEGRATORS)

def integrator_name(model: mujoco.MjModel) -> str:
    """``model``'s integrator as ``PhysicsOptions.integrator`` names it."""
    names = {int(v): k for k, v in _INTEGRATORS.items()}
    return names.get(int(model.opt.integrator), mujoco.mjtIntegrator(model.opt.integrator).name)

GOAL_SIZE = 3
"""The Commander's action ``(down, dx, dy)``, the goal after the joint angles in an observation."""

FEATURES_SIZE = 15

@dataclass(frozen=True)
class RewardScales:
    """Eq. 2's weights: ``reward = sum(scale * term)`` over the terms of ``reward_terms``."""

    distance: float = -10.0
    direction: float = 5.0
    orientation: float = -1.0
    tilt_excess: float = 0.0
    """Not in Eq. 2 (0: off): the pen's Euler error beyond ``StrokerConfig.tilt_tolerance_deg``
    (rad). Eq. 2's weak orientation term lets the tilt drift over a sketch until the flange
    nears the table; a band costs nothing inside, the paper's "slight amount of flexibility",
    and much outside."""

SOLVER_LOOPS = ("while", "fixed")

@dataclass(frozen=True)
class PhysicsOptions:
    """Overrides of the scene XML's solver settings; ``None`` keeps the XML's value.

    The XML holds the defaults and says why; these exist so that a deployment can change them
    (``ddhrl.deploy.rollout.RolloutConfig.physics``) and ``experiments/bench/mjx.py`` measure
    what each setting costs, without editing the scene.
    """

    impl: str = "jax"
    """MJX implementation: "jax" (pure JAX, any device) or "warp" (needs warp-lang and
    mujoco-warp on a CUDA GPU)."""
    solver: str | None = None
    iterations: int | None = None
    ls_iterations: int | None = None
    integrator: str | None = None
    timestep: float | None = None
    contact: bool = True
    """False disables contacts altogether (the pen then passes through the paper: bench only)."""
    joint_limits: bool = True
    """False drops the arm's 6 joint-limit constraint rows (the env still flags limits)."""
    tip_condim: int | None = None
    """Contact dimensionality of the pen tip: 3 (with friction, the XML's) or 1 (frictionless)."""
    solver_loop: str = "while"
    """How MJX runs the Newton iterations (``SOLVER_LOOPS``): "while", ``mjx.step``'s loop that
    stops once converged, or "fixed", all ``iterations`` as straight-line code
    (``ddhrl.stroker.mjx_fixed``): the same physics, without the loop's wait on the host at each
    turn on a GPU. Native MuJoCo always loops (on the CPU the loop costs nothing)."""
    substep_unroll: int = 1
    """Physics steps a turn of the loop over a stroke's substeps (``lax.scan``'s ``unroll``):
    the same physics up to float rounding; on a GPU each turn of the loop waits on the host, so
    fewer turns wait less, at the cost of a longer compile."""

    def __post_init__(self):
        if self.substep_unroll < 1:
            raise ValueError(f"substep_unroll must be >= 1, got {self.substep_unroll}")
        if self.impl not in ("jax", "warp"):
            raise ValueError(f"impl must be 'jax' or 'warp', got {self.impl!r}")
        if self.solver_loop not in SOLVER_LOOPS:
            raise ValueError(f"solver_loop must be one of {SOLVER_LOOPS}, got "
                             f"{self.solver_loop!r}")
        if self.solver is not None and self.solver not in _SOLVERS:
            raise ValueError(f"solver must be one of {sorted(_SOLVERS)}, got {self.solver!r}")
        if self.integrator is not None and self.integrator not in _INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {sorted(_INTEGRATORS)}, got {self.integrator!r}"
            )
        if self.tip_condim not in (None, 1, 3):
            raise ValueError(f"tip_condim must be 1 or 3, got {self.tip_condim}")
        for name in ("iterations", "ls_iterations"):  # MuJoCo holds them as C ints
            if getattr(self, name) is not None and not 1 <= getattr(self, name) < 2**31:
                raise ValueError(f"{name} must be in [1, 2**31) or None, got "
                                 f"{getattr(self, name)}")
        if self.timestep is not None and not self.timestep > 0:
            raise ValueError(f"timestep must be > 0 or None, got {self.timestep}")

@dataclass(frozen=True)
class StrokerConfig:
    """The Stroker env's settings (defaults: the paper's, or ours where it is silent)."""

    mode: str = "kinematic"
    """"kinematic" (forward kinematics, no dynamics) or "physics" (MJX)."""
    n_substeps: int = 100
    """Physics steps per stroke (2 ms each: 0.2 s, about 12 cm/s for a 5 px stroke). Fewer
    leave the torque-limited joints short of a 0.1 rad target (``kinematic_physics_disagreement``
    measures by how much)."""
    target_ramp: float = 0.5
    """Fraction of the substeps over which the position targets ramp from the previous
    targets to ``q + dq`` (a servo's trajectory interpolation); the rest lets the arm settle.
    0 steps the targets at once."""
    target_profile: str = "linear"
    """How the targets move over the ramp (``RAMP_PROFILES``): "linear", at constant speed, so
    each joint's velocity jumps where a stroke starts and ends and the servo turns the jump
    into an acceleration spike; or "smooth", a smoothstep (velocity zero at both ends, the
    acceleration bounded by 6 * dq / ramp time^2), at 1.5 times the linear peak speed."""
    max_joint_delta: float = 0.1
    """Largest joint change per stroke (rad): ``dq = max_joint_delta * action``."""
    action: str = "joint_delta"
    """What the policy's action is (``ACTIONS``): "joint_delta", the paper's joint changes, or
    "ik_residual", a correction of ``residual_scale * max_joint_delta * action`` added to the
    analytic inverse-kinematics step ``ddhrl.stroker.ik.ik_dq`` towards the goal, the sum clipped to
    the box: forward kinematics cannot know the servos' lag and sag, the policy can learn them."""
    residual_scale: float = 0.1
    """Largest residual of "ik_residual" as a fraction of the box (0: the IK step alone)."""
    ik_iterations: int = 4
    """Gauss-Newton iterations of the "ik_residual" IK step."""
    geometry: Geometry = GEOMETRY
    """The canvas on the table and the Commander's stroke square (``ddhrl.core.geometry``)."""
    lift_height: float = arms.LIFT
    """Target tip height above the surface for a pen-up goal (m)."""
    press_depth: float = 0.002
    """Target free tip height below the surface for a pen-down goal (m): 2 mm of spring
    compression, so a millimetre of height error still leaves the pen on the paper."""
    goals_per_block: int = 100
    """Goals between re-initialisations to a random initial pose (paper §III-D)."""
    distance_unit_m: float = 0.01
    """Unit of Eq. 2's distance term (m): centimetres, see the module docstring."""
    z_weight: float = 5.0
    """Weight of dz^2 inside Eq. 2's distance."""
    reward_scales: RewardScales = field(default_factory=RewardScales)
    tilt_tolerance_deg: float = 10.0
    """Half-width of the tilt band of ``RewardScales.tilt_excess`` (degrees of Euler error)."""
    preferred_pen_angles: tuple[float, float] | None = None
    """The pen's Euler angles Eq. 2 rewards; None: the arm's (``arms.Arm.preferred_pen_angles``,
    ``pen_angles``). The arm's own angles are stored as None, so that a run saved with them
    before arms had specs is the same run."""
    contact_tolerance: float = 5e-4
    """A tip within this height of the surface (m) marks the paper (``tip_contact``)."""
    nonfinite_reward: float = -100.0
    """Reward of a stroke whose reached state is not finite (as bad as missing by 10 cm)."""
    kinematic_features: bool = False
    """Append ``FEATURES_SIZE`` features of the state to the observation (``observe``).
    False: the paper's observation."""
    goal_linear_head: bool = False
    """Give the actor ``ddhrl.stroker.networks.GoalLinearHead``: a joint change linear in the
    goal's displacement, with gains the actor learns from the pose (no kinematics in it)."""
    goal_action_critic: bool = False
    """Give each critic ``ddhrl.stroker.networks.GoalActionInteraction``: learned features
    linear in the action and the goal's displacement, gains from the pose."""
    physics: PhysicsOptions = field(default_factory=PhysicsOptions)
    xml_path: str | None = None
    """The scene, relative to ``XML_DIR`` (or absolute; ``scene_file`` resolves it): relative,
    so a saved run loads on any checkout; None: the arm's own (``scene_path``), which is also
    how its name is stored."""
    robot: str = arms.DEFAULT
    """The arm that holds the pen (``ddhrl.stroker.arms.ARMS``); runs saved before arms had
    names were the UR5e's (``LEGACY_VALUES``)."""

    LEGACY_VALUES: ClassVar[dict[str, object]] = {"robot": arms.UR5E.name}
    """What a saved config that lacks a field meant by it (``ddhrl.core.checkpoint``)."""

    @property
    def arm(self) -> arms.Arm:
        return arms.get(self.robot)

    @property
    def scene_path(self) -> Path:
        """The scene file simulated: ``xml_path``, or the arm's own."""
        return scene_file(self.xml_path or self.arm.scene)

    @property
    def pen_angles(self) -> tuple[float, float]:
        """The preferred pen angles in effect: ``preferred_pen_angles`` or the arm's."""
        return self.preferred_pen_angles or self.arm.preferred_pen_angles

    @property
    def joint_count(self) -> int:
        return self.arm.joint_count

    @property
    def goal_slice(self) -> slice:
        """Where the goal sits in an observation: after the joint angles."""
        return slice(self.joint_count, self.joint_count + GOAL_SIZE)

    @property
    def action_size(self) -> int:
        """One joint change a joint."""
        return self.joint_count

    @property
    def observation_size(self) -> int:
        return self.joint_count + GOAL_SIZE + (FEATURES_SIZE if self.kinematic_features else 0)

    @property
    def canvas_px(self) -> int:
        return self.geometry.canvas_px

    @property
    def metres_per_px(self) -> float:
        return self.geometry.metres_per_px

    @property
    def half_size_px(self) -> float:
        return self.geometry.half_size_px

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if self.n_substeps < 1:
            raise ValueError(f"n_substeps must be >= 1, got {self.n_substeps}")
        if not 0.0 <= self.target_ramp <= 1.0:
            raise ValueError(f"target_ramp must be in [0, 1], got {self.target_ramp}")
        if self.target_profile not in RAMP_PROFILES:
            raise ValueError(f"target_profile must be one of {RAMP_PROFILES}, got "
                             f"{self.target_profile!r}")
        if self.max_joint_delta <= 0:
            raise ValueError(f"max_joint_delta must be > 0, got {self.max_joint_delta}")
        if self.action not in ACTIONS:
            raise ValueError(f"action must be one of {ACTIONS}, got {self.action!r}")
        if not 0.0 <= self.residual_scale <= 1.0:
            raise ValueError(f"residual_scale must be in [0, 1], got {self.residual_scale}")
        if self.ik_iterations < 1:
            raise ValueError(f"ik_iterations must be >= 1, got {self.ik_iterations}")
        if self.goals_per_block < 1:
            raise ValueError(f"goals_per_block must be >= 1, got {self.goals_per_block}")
        if not 0.0 <= self.press_depth < arms.PEN_TRAVEL:
            raise ValueError(
                f"press_depth must be in [0, PEN_TRAVEL={arms.PEN_TRAVEL}), got {self.press_depth}"
            )
        arm = arms.get(self.robot)
        # One way to say "the arm's own": a saved run that named it is the same run.
        if self.xml_path == arm.scene:
            object.__setattr__(self, "xml_path", None)
        if self.preferred_pen_angles is not None and \
                tuple(self.preferred_pen_angles) == arm.preferred_pen_angles:
            object.__setattr__(self, "preferred_pen_angles", None)
        if self.tilt_tolerance_deg < 0:
            raise ValueError(f"tilt_tolerance_deg must be >= 0, got {self.tilt_tolerance_deg}")
        check_geometry(self.geometry, "StrokerConfig")
        if self.distance_unit_m <= 0:
            raise ValueError("distance_unit_m must be > 0")

def default_config() -> StrokerConfig:
    return StrokerConfig()


ERROR_KEYS = ("tip_error_mm", "angle_error_deg", "euler_error_deg")


SELECT = "eval/tip_error_mm"
"""The validation metric whose best actor a run keeps in ``<run>/best/``: the mean tip error
on the evaluation's goals (their own seed: not the goals of
``experiments.paper.strokers.goal_windows``)."""


@dataclasses.dataclass(frozen=True)
class StrokerTrainConfig:
    """One Stroker run; saved as ``config.json`` beside its checkpoints."""

    seed: int = 0
    eval_envs: int = 256
    """Arms in each physics evaluation."""
    eval_strokes: int = 8
    """Consecutive random goals per arm in each physics evaluation."""
    save_every: int = 250_000
    """Env steps between checkpoints (the last one is always saved)."""
    keep: int = 3
    save_replay: bool = True
    """Save the replay buffer too (72 bytes a transition: exact resume is cheap here)."""
    env: StrokerConfig = StrokerConfig(mode="physics")
    sac: SACConfig = SACConfig()
    hindsight: float = 0.0
    """Fraction of each sampled batch relabelled with the goal its stroke reached
    (``ddhrl.stroker.hindsight``); 0: off, the paper's SAC."""
    sim: str | None = None
    """Who simulates the training's physics (``env.mode == "physics"``): "mjx" or "mujoco"
    (native, on the host's cores); None: ``default_sim()``, MJX on a GPU, native MuJoCo
    elsewhere."""
    eval_sim: str | None = "mujoco"
    """Who simulates the evaluations' strokes: native MuJoCo on the host's cores by default, on
    every device. An evaluation is ``eval_strokes`` consecutive strokes of ``env.n_substeps``
    physics steps for only ``eval_envs`` arms: on MJX thousands of small sequential kernels
    that leave a GPU waiting, on the host's threads a short loop in C, and the same strokes
    (``tests/test_native.py``) as the test goals' native evaluation. "mjx", or None: the
    training's ``sim``."""

    LEGACY_VALUES: ClassVar[dict[str, object]] = {"eval_sim": None}
    """Runs saved before ``eval_sim`` evaluated with their training's ``sim``."""

    def __post_init__(self):
        for name in ("sim", "eval_sim"):
            if getattr(self, name) not in (None, "mjx", "mujoco"):
                raise ValueError(f"StrokerTrainConfig.{name} must be 'mjx', 'mujoco' or None, "
                                 f"got {getattr(self, name)!r}")
        if not 0.0 <= self.hindsight <= 1.0:
            raise ValueError(f"StrokerTrainConfig.hindsight must be in [0, 1], got "
                             f"{self.hindsight}")
        if self.hindsight and self.env.kinematic_features:
            raise ValueError("StrokerTrainConfig.hindsight relabels the goal alone: it cannot "
                             "keep env.kinematic_features (which depend on it) consistent")
        for name in ("eval_envs", "eval_strokes", "save_every", "keep"):
            if getattr(self, name) < 1:
                raise ValueError(f"StrokerTrainConfig.{name} must be >= 1, got "
                                 f"{getattr(self, name)}")
        # The observation is a vector: no image for a CNN, no env features for "ego".
        if self.sac.encoder != "mlp":
            raise ValueError(f"StrokerTrainConfig.sac.encoder must be 'mlp' for the Stroker, got "
                             f"{self.sac.encoder!r}")


def _sac(**overrides) -> SACConfig:
    # gamma 0: one-step episodes (paper); a block of 100 goals is the env's episode.
    base = dict(episode_length=100, encoder="mlp", gamma=0.0)
    return SACConfig(**(base | overrides))


PRESETS: dict[str, StrokerTrainConfig] = {
    # The paper: SAC, 5M steps, physics. Sizes are ours (the paper is silent): 4,096 arms
    # (fewer leave the GPU waiting on each MJX substep's launches), 1 update per 16 strokes,
    # batch 512, hidden 256x256, 1M replay, initial temperature 0.1. The evaluation draws 50
    # consecutive goals per arm, a sketch's worth, and the drift that fewer would hide. The
    # observation is the paper's, joint angles and goal; ``env.kinematic_features`` adds the
    # forward-kinematics features (``StrokerEnv.observe``), which every shipped Stroker sees
    # (what they buy: ``experiments/results/stroker_observation_tiny300k.md``).
    "paper": StrokerTrainConfig(
        eval_strokes=50,
        env=StrokerConfig(mode="physics"),
        sac=_sac(
            num_timesteps=5_000_000, num_envs=4096, updates_per_step=256, batch_size=512,
            hidden=(256, 256), replay_size=1_000_000, min_replay_size=20_000,
            log_every=204_800, eval_every=500_000, num_eval_envs=64, init_alpha=0.1,
        ),
    ),
    # ~90 s on 2 CPU cores: kinematic training, evaluated in physics on 1,024 validation goals
    # (64 arms x 16), about a second natively.
    "tiny": StrokerTrainConfig(
        eval_envs=64,
        eval_strokes=16,
        save_every=20_000,
        env=StrokerConfig(mode="kinematic", kinematic_features=True),
        sac=_sac(
            num_timesteps=60_000, num_envs=64, updates_per_step=8, batch_size=128,
            hidden=(128, 128), replay_size=60_000, min_replay_size=2_000, log_every=2_560,
            eval_every=60_000, num_eval_envs=16, fused_passes=False,
            # Faster learning rates and a small initial temperature: at the defaults (3e-4, 1)
            # a run this short barely starts to reach for its goals.
            actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, init_alpha=0.1,
        ),
    ),
}
# The shipped Stroker's recipe (tiny's networks and learning rates, the tilt band) with the
# policy's action a residual on the inverse-kinematics step (``StrokerConfig.action``), trained
# in native physics because what the residual can add to forward-kinematics IK is the servos'
# dynamics. A residual of a tenth of the box is up to 10 mrad a joint, ~5 mm at the tip: far
# more than IK misses by in physics, little enough that a policy still learning cannot throw a
# stroke far off. The smooth servo ramp: IK keeps the pen's angles exactly, which asks the wrists
# for steps whose linear ramps spike past the export's acceleration check. Validation on 4,096
# goals (256 arms x 16): the actor kept is chosen on them.
PRESETS["residual"] = dataclasses.replace(
    PRESETS["tiny"],
    eval_envs=256,
    save_every=100_000,
    env=StrokerConfig(mode="physics", kinematic_features=True, action="ik_residual",
                      residual_scale=0.1, target_profile="smooth",
                      reward_scales=RewardScales(tilt_excess=-20.0)),
    sac=dataclasses.replace(PRESETS["tiny"].sac, num_timesteps=300_000, replay_size=100_000,
                            eval_every=30_000),
)
