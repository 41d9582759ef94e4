"""Soft Actor-Critic in JAX: one pure step, jitted over chunks, sharded over devices."""

from ddhrl.sac.config import SACConfig
from ddhrl.sac.losses import Transition
from ddhrl.sac.networks import make_policy
from ddhrl.sac.train import (
    SAC,
    Auxiliary,
    NonFiniteError,
    TrainingState,
    TrainResult,
    make_pure_train,
    make_sac,
    make_train,
)

__all__ = [
    "SAC",
    "Auxiliary",
    "NonFiniteError",
    "SACConfig",
    "TrainResult",
    "TrainingState",
    "Transition",
    "make_policy",
    "make_pure_train",
    "make_sac",
    "make_train",
]
