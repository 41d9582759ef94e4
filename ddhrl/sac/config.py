"""The one configuration object of our SAC.

Defaults come from the paper where it speaks (SAC, Haarnoja et al. 2018) and from CollageRL
where the paper is silent (gamma 0.95, batch 64, hidden 128). Everything else is our pick and
says so. Step counts are ENVIRONMENT steps (transitions), as in Brax: one vectorised step of
``num_envs`` environments counts ``num_envs`` steps, warm-up steps included.
"""

from __future__ import annotations

import dataclasses
from typing import Any

ENCODERS = ("mlp", "cnn", "ego")


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of one SAC run (frozen; saved as ``config.json`` with checkpoints)."""

    # --- run length and data collection -------------------------------------------------
    num_timesteps: int = 1_000_000
    """Environment steps to train for, warm-up included (paper: Commander 3M, Stroker 5M)."""
    num_envs: int = 64
    """Environments stepped in parallel per iteration (our pick; a multiple of the devices)."""
    episode_length: int = 1000
    """Time limit; reaching it truncates (bootstrapped), unlike termination. Trainers set it
    (Commander: 50 actions per episode; Stroker: 1)."""

    # --- replay -------------------------------------------------------------------------
    replay_size: int = 1_000_000
    """Replay capacity in transitions, rounded down to a multiple of ``num_envs`` (SAC paper)."""
    min_replay_size: int = 10_000
    """Transitions collected with the initial policy before the first gradient step (our
    pick); counted in ``num_timesteps`` like Brax's ``min_replay_size``."""

    # --- optimisation ---------------------------------------------------------------------
    batch_size: int = 64
    """Transitions per gradient step (CollageRL)."""
    updates_per_step: int = 8
    """Gradient steps per iteration of ``num_envs`` env steps (our pick: 1 update per 8 env
    steps with the default ``num_envs``)."""
    gamma: float = 0.95
    """Discount (CollageRL)."""
    tau: float = 0.005
    """Polyak rate of the target critics (SAC paper)."""
    actor_lr: float = 3e-4
    """Adam learning rate of the policy (SAC paper)."""
    critic_lr: float = 3e-4
    """Adam learning rate of the twin critics (SAC paper)."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log(alpha) (SAC paper)."""
    final_lr_fraction: float = 1.0
    """The actor's and critics' learning rates fall linearly from ``*_lr`` to this fraction of
    it over the run's gradient steps; 1 keeps them constant (the SAC paper)."""
    init_alpha: float = 1.0
    """Initial entropy temperature (SAC paper's implementation)."""
    target_entropy: float | None = None
    """Target policy entropy; None means -|A| (SAC paper). Brax uses -|A|/2."""
    reward_scale: float = 1.0
    """Multiplies rewards in the critic target."""
    max_grad_norm: float | None = None
    """Clip each network's gradient to this global norm; None disables clipping."""

    # --- networks -------------------------------------------------------------------------
    hidden: tuple[int, ...] = (128, 128)
    """Hidden widths of the actor and critic MLP heads (CollageRL: 128)."""
    encoder: str = "mlp"
    """Observation encoder: "mlp" (flatten; for joint angles etc.) or "cnn" (conv stack on
    (H, W, C) images, e.g. the Commander's 42x42 canvas) or "ego" (the env's own feature
    function ``env.features``, then the MLP head: the Commander's pen-centred fovea + pooled
    surround, ``ddhrl.commander.encoders.egocentric_features``).
    Each network owns its encoder (but see ``share_critic_encoder``)."""
    share_critic_encoder: bool = False
    """The twin critics read one encoder, trained by both critics' losses, in place of one
    each (their MLP heads stay apart; the actor keeps its own). Only an encoder with
    parameters (a learned ego surround, the CNN) is changed by it."""
    cnn_channels: tuple[int, ...] = (32, 32, 32)
    """Channels per conv layer (our pick; SAC-AE style, sized for 42x42 inputs)."""
    cnn_kernels: tuple[int, ...] = (3, 3, 3)
    """Square kernel size per conv layer."""
    cnn_strides: tuple[int, ...] = (2, 2, 1)
    """Stride per conv layer (42x42 -> 20 -> 9 -> 7 with VALID padding)."""
    min_std: float = 1e-3
    """Floor of the Gaussian's std before tanh (as Brax's NormalTanhDistribution)."""
    fused_passes: bool = True
    """How a gradient step evaluates the networks; same losses, gradients and noise either
    way. True: the twin critics are one stacked module, and one actor pass on (obs,
    next_obs) and one critic pass over stacked (online, target, frozen online) parameters
    serve both losses: fewer, larger matmuls, for GPUs, where small networks are bound by
    kernel launches. False: two critic modules and separate passes, as in Brax, without the
    backward work the fused passes waste on rows and parameters that get no gradient: less
    arithmetic, faster on a CPU."""

    # --- logging, evaluation --------------------------------------------------------------
    log_every: int = 10_000
    """Env steps per jitted chunk: metrics, NaN check and checkpoint decision after each."""
    eval_every: int = 100_000
    """Env steps between deterministic evaluations (checked at chunk ends)."""
    num_eval_envs: int = 128
    """Episodes per evaluation, run in parallel."""

    def __post_init__(self) -> None:
        positive_ints = (
            "num_timesteps num_envs episode_length replay_size batch_size updates_per_step "
            "log_every eval_every num_eval_envs"
        ).split()
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"SACConfig.{name} must be a positive int, got {value!r}")
        if not isinstance(self.min_replay_size, int) or self.min_replay_size < 0:
            raise ValueError(f"SACConfig.min_replay_size must be >= 0, got {self.min_replay_size}")
        if self.min_replay_size > self.replay_size:
            raise ValueError(
                f"SACConfig.min_replay_size {self.min_replay_size} exceeds SACConfig.replay_size "
                f"{self.replay_size}"
            )
        if self.replay_size < self.num_envs:
            raise ValueError(
                f"SACConfig.replay_size {self.replay_size} is smaller than one iteration's "
                f"transitions, SACConfig.num_envs {self.num_envs}"
            )
        if self.min_replay_size >= self.num_timesteps:
            raise ValueError(
                f"SACConfig.min_replay_size {self.min_replay_size} >= SACConfig.num_timesteps "
                f"{self.num_timesteps}: no gradient step would run"
            )
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"SACConfig.gamma must be in [0, 1), got {self.gamma}")
        if not 0.0 < self.tau <= 1.0:
            raise ValueError(f"SACConfig.tau must be in (0, 1], got {self.tau}")
        if not 0.0 < self.final_lr_fraction <= 1.0:
            raise ValueError(f"SACConfig.final_lr_fraction must be in (0, 1], got "
                             f"{self.final_lr_fraction}")
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha", "min_std"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SACConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(
                f"SACConfig.max_grad_norm must be > 0 or None, got {self.max_grad_norm}"
            )
        if self.encoder not in ENCODERS:
            raise ValueError(f"SACConfig.encoder must be one of {ENCODERS}, got {self.encoder!r}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(
                f"SACConfig.hidden must be non-empty positive widths, got {self.hidden}"
            )
        conv = (self.cnn_channels, self.cnn_kernels, self.cnn_strides)
        if len({len(c) for c in conv}) != 1 or not self.cnn_channels:
            raise ValueError(
                "SACConfig.cnn_channels, SACConfig.cnn_kernels and SACConfig.cnn_strides must be "
                f"non-empty and of equal length, got {conv}"
            )
        for name in ("cnn_channels", "cnn_kernels", "cnn_strides"):
            if any(v < 1 for v in getattr(self, name)):
                raise ValueError(f"SACConfig.{name} must be positive, got {getattr(self, name)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists)."""
        items = dataclasses.asdict(self).items()
        return {k: list(v) if isinstance(v, tuple) else v for k, v in items}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SACConfig:
        """Inverse of ``to_dict``; unknown keys are an error."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ValueError(f"unknown SACConfig fields: {', '.join(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
