"""Soft Actor-Critic in JAX, the learner of both agents: one pure step, jitted over chunks,
sharded over devices.

* ``config``: ``SACConfig``, the hyperparameters of a run.
* ``networks``: the tanh-Gaussian actor, the twin critic and their encoders.
* ``losses``: the critic, actor and temperature losses.
* ``buffer``: the on-device replay buffer.
* ``wrappers``: time limit and auto-reset that keep what off-policy learning needs.
* ``train``: the step and its drivers (``make_sac``, ``make_train``, ``make_pure_train``).
* ``driver``: a training run: checkpoints, metrics, best actor, ``--set`` overrides, SIGTERM.
* ``pointmass``, ``probes``: small test environments with known answers.
"""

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
