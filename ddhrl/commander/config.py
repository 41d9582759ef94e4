"""The Commander's configs: its env (``CommanderConfig``), its discriminator reward
(``DiscriminatorConfig``), one training run (``CommanderTrainConfig``) and the ``PRESETS``.

Presets: ``paper`` (the paper's setting, with our picks where it is silent), ``ego`` (the
shipped Commander's recipe) and ``tiny`` (minutes on a CPU, for tests and the demo). The
env's design choices are argued in ``ddhrl.commander.env``, the discriminator's in
``ddhrl.commander.discriminator``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar, Literal

from ddhrl.core.geometry import GEOMETRY, Geometry
from ddhrl.core.geometry import check as check_geometry
from ddhrl.sac import SACConfig

CANVAS, PEN, TARGET = 0, 1, 2
"""Channel indices of the canvas, pen-position and target planes in an observation."""

ACTION_SIZE = 3
"""``(down, dx, dy)`` in [-1, 1] (``paper_action`` maps it to the paper's units)."""

EGO_SURROUNDS = ("ink_difference", "raw", "learned", "learned_signed")
"""The choices of ``CommanderConfig.ego_surround``."""

@dataclasses.dataclass(frozen=True)
class CommanderConfig:
    """Commander env settings; defaults follow the paper where it says, else the choices
    argued in ``ddhrl.commander.env``."""

    geometry: Geometry = GEOMETRY
    """Canvas size, stroke square and pen width (``ddhrl.core.geometry``: the Stroker's too)."""
    episode_length: int = 50
    """Strokes per episode (paper: 50)."""
    pen_sigma: float = 1.0
    """Width in pixels of the pen-position channel's Gaussian bump."""
    coord_channels: bool = False
    """Append x/W and y/H planes to the observation."""
    step_channel: bool = False
    """Append a constant t / episode_length plane to the observation."""
    pen_start: str = "centre"
    """Where ``reset`` puts the pen: "centre", or "ink" (a random pixel where the target has
    ink >= 0.5). ``reset_to`` always uses the centre."""
    ego_surround: str = "ink_difference"
    """Planes of the "ego" encoder's pooled surround (``egocentric_features``):
    "ink_difference" (missing and excess ink, made by hand from canvas and target), "raw"
    (the canvas and target themselves: what the paper's encoder sees, re-centred on the pen) or
    "learned" (``LearnedSurround``: per-pixel maps of canvas and target learned with the
    networks, in place of the hand-made pair) or "learned_signed" (the same, each learned map
    beside its opposite)."""
    reward_blur_weight: float = 0.0
    """Weight of the fall of the blurred rel-L2 (``ddhrl.core.quality.blurred_relative_l2``, a
    1 px Gaussian: the refinement's second loss term and ``eval/rel_l2_blur``) added to the L2
    reward's fall of rel-L2 (``stroke_reward``; 0: the plain L2 reward). Unblurred, a 1.5 px
    line a pixel beside the target's shares little ink with it, so a near miss is paid little
    more than a far one; blurred, it is paid by how near it came."""
    end_point_head: bool = False
    """Place pen-down strokes' end points with ``EndPointHead`` (a convolutional head on the
    pen-centred fovea) after the actor's MLP; a network choice the env holds, like the "ego"
    features, so that a checkpoint's config rebuilds its actor."""

    LEGACY_VALUES: ClassVar[dict[str, object]] = {"reward_blur_weight": 0.0}
    """What a saved config that lacks a field meant by it (``ddhrl.core.checkpoint``): runs
    saved before the blurred term were paid the plain L2 reward."""

    def __post_init__(self):
        check_geometry(self.geometry, "CommanderConfig")
        if self.episode_length < 1:
            raise ValueError(
                f"CommanderConfig.episode_length must be >= 1, got {self.episode_length}"
            )
        if self.pen_start not in ("centre", "ink"):
            raise ValueError(
                f"CommanderConfig.pen_start must be 'centre' or 'ink', got {self.pen_start!r}"
            )
        if self.ego_surround not in EGO_SURROUNDS:
            raise ValueError(f"CommanderConfig.ego_surround must be one of {EGO_SURROUNDS}, "
                             f"got {self.ego_surround!r}")
        if self.pen_sigma <= 0.0:
            raise ValueError("CommanderConfig.pen_sigma must be positive")
        if not (math.isfinite(self.reward_blur_weight) and self.reward_blur_weight >= 0.0):
            raise ValueError("CommanderConfig.reward_blur_weight must be finite and >= 0, got "
                             f"{self.reward_blur_weight}")

    @property
    def size(self) -> int:
        """Canvas height = width in pixels (paper: 42)."""
        return self.geometry.canvas_px

    @property
    def half_size(self) -> float:
        """Half-size in pixels of the square around the pen that holds a stroke's end point."""
        return self.geometry.half_size_px

    @property
    def pen_width(self) -> float:
        return self.geometry.pen_width_px

    @property
    def shape(self) -> tuple[int, int]:
        return self.geometry.shape

    @property
    def num_channels(self) -> int:
        return 3 + 2 * self.coord_channels + self.step_channel

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """Shape ``(H, W, C)`` of one observation."""
        return (*self.shape, self.num_channels)

def default_config() -> CommanderConfig:
    return CommanderConfig()


REWARDS = ("discriminator", "l2")


@dataclasses.dataclass(frozen=True)
class DiscriminatorConfig:
    channels: tuple[int, ...] = (32, 64, 128, 128)
    """Output channels of the stride-2 4x4 conv layers."""
    loss: Literal["hinge", "wgan", "wgan-gp"] = "hinge"
    learning_rate: float = 3e-4
    b1: float = 0.5
    b2: float = 0.999
    reward_params: Literal["polyak", "online"] = "polyak"
    """Which weights score the reward: the Polyak average or the ones being trained."""
    tau: float = 0.001
    """Polyak rate of the reward network: ``avg <- (1 - tau) avg + tau online`` per update."""
    power_iterations: int = 1
    """Power-iteration steps per training call of each spectral-norm layer."""
    gp_weight: float = 10.0
    """Weight of the gradient penalty (``loss="wgan-gp"`` only; Learning to Paint's 10)."""
    input_blur: float = 0.0
    """Sigma (px) of a Gaussian blur of the canvas and target planes before the first conv (0:
    none). Unblurred 1.5-px lines one pixel apart share little ink, so ``d`` can tell
    ``V != I`` exactly without grading how close ``V`` is; blurred, a near miss stays near
    (results: ``experiments/results/discriminator_probe_input_blur.md``)."""

    def __post_init__(self):
        if self.loss not in ("hinge", "wgan", "wgan-gp"):
            raise ValueError("DiscriminatorConfig.loss must be 'hinge', 'wgan' or 'wgan-gp', "
                             f"got {self.loss!r}")
        if not self.input_blur >= 0.0:
            raise ValueError(f"DiscriminatorConfig.input_blur must be >= 0, got {self.input_blur}")
        if not self.gp_weight >= 0.0:
            raise ValueError(f"DiscriminatorConfig.gp_weight must be >= 0, got {self.gp_weight}")
        if self.reward_params not in ("polyak", "online"):
            raise ValueError(
                "DiscriminatorConfig.reward_params must be 'polyak' or 'online', "
                f"got {self.reward_params!r}"
            )
        if not 0.0 <= self.tau <= 1.0:
            raise ValueError(f"DiscriminatorConfig.tau must be in [0, 1], got {self.tau}")
        if not self.channels or min(self.channels) < 1:
            raise ValueError(f"DiscriminatorConfig.channels must be positive, got {self.channels}")
        if self.power_iterations < 1:
            raise ValueError("DiscriminatorConfig.power_iterations must be >= 1")
        if not self.learning_rate > 0:
            raise ValueError(f"DiscriminatorConfig.learning_rate must be > 0, got "
                             f"{self.learning_rate}")


@dataclasses.dataclass(frozen=True)
class CommanderTrainConfig:
    """One Commander run; saved as ``config.json`` beside its checkpoints."""

    data: str = "builtin:train"
    """Training targets (any ``ddhrl.data.load`` spec)."""
    eval_data: str = "builtin:test"
    """Held-out targets for evaluation and the sketch PNGs."""
    data_limit: int | None = None
    """Keep at most this many training targets."""
    eval_limit: int = 256
    """Held-out targets per evaluation."""
    sketches: int = 16
    """Targets drawn in each ``sketches_<step>.png``."""
    reward: str = "discriminator"
    """"discriminator" (paper Eq. 1) or "l2" (decrease of L2 to the target; the ablation)."""
    seed: int = 0
    save_every: int = 100_000
    """Env steps between checkpoints (the last one is always saved)."""
    keep: int = 3
    """Checkpoints kept."""
    save_replay: bool = False
    """Save the replay buffer too (exact resume; ~40 KB per transition). Without it a resumed
    run refills ``min_replay_size`` transitions first."""
    hindsight: float = 0.0
    """Share of each SAC batch whose target is relabelled with a canvas drawn later in the same
    episode (``ddhrl.commander.hindsight``; the L2 reward only); 0: off."""
    n_step: int = 1
    """Steps of each SAC transition's return before it bootstraps (``ddhrl.sac.nstep``; the L2
    reward only); 1: the paper's one-step SAC."""
    env: CommanderConfig = CommanderConfig()
    sac: SACConfig = SACConfig()
    discriminator: DiscriminatorConfig = DiscriminatorConfig()

    def __post_init__(self):
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        for name in ("eval_limit", "save_every", "keep"):
            if getattr(self, name) < 1:
                raise ValueError(f"CommanderTrainConfig.{name} must be >= 1, got "
                                 f"{getattr(self, name)}")
        if self.sketches < 0:
            raise ValueError(f"CommanderTrainConfig.sketches must be >= 0, got {self.sketches}")
        if not 0.0 <= self.hindsight <= 1.0:
            raise ValueError(f"CommanderTrainConfig.hindsight must be in [0, 1], got "
                             f"{self.hindsight}")
        if self.n_step < 1:
            raise ValueError(f"CommanderTrainConfig.n_step must be >= 1, got {self.n_step}")
        if self.n_step > 1 and (self.reward != "l2" or self.hindsight):
            raise ValueError("CommanderTrainConfig.n_step > 1 needs reward 'l2' and no "
                             "hindsight: both would rescore the steps inside a window")
        if self.env.reward_blur_weight and self.reward != "l2":
            raise ValueError("CommanderConfig.reward_blur_weight weighs a term of the L2 reward: "
                             f"it needs reward='l2', got {self.reward!r}")
        if self.hindsight and self.reward != "l2":
            raise ValueError("CommanderTrainConfig.hindsight needs reward 'l2': the "
                             "discriminator's reward cannot score a relabelled target")
        if self.data_limit is not None and self.data_limit < 1:
            raise ValueError(f"CommanderTrainConfig.data_limit must be >= 1 or None, got "
                             f"{self.data_limit}")
        if self.sac.episode_length != self.env.episode_length:
            raise ValueError(
                f"sac.episode_length {self.sac.episode_length} != env.episode_length "
                f"{self.env.episode_length}"
            )


def _sac(**overrides) -> SACConfig:
    base = dict(episode_length=50, encoder="cnn", gamma=0.95, batch_size=64)
    return SACConfig(**(base | overrides))


# The paper: SAC, 3M steps, 50 strokes, Quick, Draw! targets, Eq. 1, a CNN on canvas, pen and
# target. Parallelism, replay ratio and replay size are ours (the paper is silent): 256 envs, 1
# update per 16 env steps, 200k transitions (~8 GB of float32 observations). The training-time
# evaluation, which picks ``best/``, reads the validation split: the test split is for reporting.
_PAPER = CommanderTrainConfig(
    data="data:quickdraw/quickdraw_345cat_stroke3.npz:train",
    eval_data="data:quickdraw/quickdraw_345cat_stroke3.npz:valid",
    sac=_sac(
        num_timesteps=3_000_000, num_envs=256, updates_per_step=16, replay_size=200_000,
        min_replay_size=10_000, log_every=25_600, eval_every=250_000, num_eval_envs=256,
    ),
)


PRESETS: dict[str, CommanderTrainConfig] = {
    "paper": _PAPER,
    # The shipped Commander's recipe: the paper preset with the L2 reward (decrease of L2 to the
    # target), the "ego" encoder (pen-centred crop and pooled surround with missing- and
    # excess-ink maps), reward scale 50, initial temperature 0.1, and training episodes
    # starting on the target's ink. What each of these changes buys: the controlled ablation
    # (``ddhrl.recipes.registry``, ``experiments/paper/commander_ablation.py``).
    "ego": dataclasses.replace(
        _PAPER, reward="l2",
        env=dataclasses.replace(_PAPER.env, pen_start="ink"),
        sac=dataclasses.replace(_PAPER.sac, encoder="ego", reward_scale=50.0, init_alpha=0.1),
    ),
    # Minutes on 2 CPU cores with builtin targets: small replay, few envs, and an MLP encoder
    # (XLA's convolutions on a CPU make the CNN far slower per update).
    "tiny": CommanderTrainConfig(
        data="builtin:train",
        eval_data="builtin:test",
        data_limit=500,
        eval_limit=64,
        sac=_sac(
            num_timesteps=12_000, num_envs=16, updates_per_step=4, replay_size=12_000,
            min_replay_size=1_000, log_every=1_600, eval_every=4_000, num_eval_envs=32,
            encoder="mlp", hidden=(256, 256), fused_passes=False,
        ),
        discriminator=DiscriminatorConfig(channels=(8, 16, 16, 16)),
        save_every=4_000,
        save_replay=True,
    ),
}
