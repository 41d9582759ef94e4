"""The Commander's training (paper §III-C, §IV-A): SAC on the imaginary canvas with the SN-GAN
reward.

``run(config, options)`` trains one Commander (``PRESETS`` or any ``CommanderTrainConfig``);
``python -m ddhrl.train_commander`` is its command line. Evaluation reports the paper's Fig. 4a
quantity, the mean L2 between target and canvas (``eval/l2``), and ``eval/rel_l2`` = L2 /
L2(blank canvas), with the pixel-forgiving ``eval/rel_l2_blur`` and ``eval/chamfer_px``
(``ddhrl.quality``), and draws ``sketches_<step>.png`` (rows: target | sketch).

The discriminator trains inside SAC's jitted gradient step (``ddhrl.sac.Auxiliary``): every
gradient step relabels its sampled transitions with ``d(V_t, I) - d(V_{t-1}, I)`` from the
reward network (a Polyak copy by default) and takes one discriminator step on real pairs
``(I, I)`` and the sampled fake pairs ``(V_t, I)``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl import discriminator as D
from ddhrl import quality, training, viz
from ddhrl.data import load
from ddhrl.envs.commander import CommanderConfig, CommanderEnv
from ddhrl.protocol import State
from ddhrl.sac import Auxiliary, SACConfig
from ddhrl.sac.networks import deterministic_action

REWARDS = ("discriminator", "l2")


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
    env: CommanderConfig = CommanderConfig()
    sac: SACConfig = SACConfig()
    discriminator: D.DiscriminatorConfig = D.DiscriminatorConfig()

    def __post_init__(self):
        if self.reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {self.reward!r}")
        for name in ("eval_limit", "save_every", "keep"):
            if getattr(self, name) < 1:
                raise ValueError(f"CommanderTrainConfig.{name} must be >= 1, got "
                                 f"{getattr(self, name)}")
        if self.sketches < 0:
            raise ValueError(f"CommanderTrainConfig.sketches must be >= 0, got {self.sketches}")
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
# update per 16 env steps, 200k transitions (~8 GB of float32 observations).
_PAPER = CommanderTrainConfig(
    data="data:quickdraw/quickdraw_345cat_stroke3.npz:train",
    eval_data="data:quickdraw/quickdraw_345cat_stroke3.npz:test",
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
    # starting on the target's ink. What each of these changes buys: issue 29's ablation
    # (``experiments/recipes.py``, ``experiments/commander_ablation.py``).
    "ego": dataclasses.replace(
        _PAPER, reward="l2",
        env=dataclasses.replace(_PAPER.env, pen_start="ink"),
        sac=dataclasses.replace(_PAPER.sac, encoder="ego", reward_scale=50.0, init_alpha=0.1),
    ),
    # Minutes on 2 CPU cores with builtin targets: small replay, few envs, and an MLP encoder
    # (XLA's CPU convolutions made the CNN ~10x slower per update).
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
        discriminator=D.DiscriminatorConfig(channels=(8, 16, 16, 16)),
        save_every=4_000,
        save_replay=True,
    ),
}


def load_targets(spec: str, size: int, limit: int | None) -> np.ndarray:
    return load(spec, size=size, limit=limit).images


def make_auxiliary(config: CommanderTrainConfig, axis_name: str) -> Auxiliary | None:
    """The discriminator as a learner beside SAC (``None`` for the L2 reward)."""
    if config.reward == "l2":
        return None
    dcfg = config.discriminator

    def init(key):
        return D.init(dcfg, key, config.env.shape)

    def relabel(state, batch):
        return batch.replace(reward=D.reward_from_obs(dcfg, state, batch.obs, batch.next_obs))

    def update(state, batch, key):
        del key  # the discriminator step is deterministic given the batch
        return D.update_from_obs(dcfg, state, batch.next_obs, axis_name=axis_name)

    return Auxiliary(init=init, relabel=relabel, update=update)


def play_episode(env: CommanderEnv, actor, params, target: jax.Array,
                 pen: jax.Array | None = None) -> tuple[State, jax.Array]:
    """``(final State, actions (T, 3))`` of one deterministic episode of the actor on
    ``target``, the pen starting at ``pen`` (default ``env.reset_to``'s)."""

    def body(state, _):
        loc, _ = actor.apply(params, state.obs[None])
        action = deterministic_action(loc)[0]
        return env.step(state, action), action

    return jax.lax.scan(body, env.reset_to(target, pen), length=env.config.episode_length)


def make_sketcher(env: CommanderEnv, actor):
    """``sketch(actor_params, targets (N, H, W)) -> (canvases (N, H, W), quality)``: one
    deterministic episode per target, jitted; ``quality`` maps ``ddhrl.quality.KEYS`` to
    ``(N,)`` arrays."""

    def one(params, target):
        sketch = play_episode(env, actor, params, target)[0].pipeline_state
        return sketch.canvas, quality.sketch_quality(sketch.canvas, sketch.target)

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


class BestOnValidation:
    """The actor parameters whose policy alone has scored the lowest mean rel-L2 on held-out
    ``targets`` so far, from ``params`` on; ``measures`` are their ``ddhrl.quality`` means
    under ``valid/``."""

    def __init__(self, env: CommanderEnv, actor, targets, params):
        self._sketch, self._targets = make_sketcher(env, actor), jnp.asarray(targets)
        self.params, self.measures = params, self._measure(params)

    def _measure(self, params) -> dict[str, float]:
        scores = self._sketch(params, self._targets)[1]
        return {f"valid/{k}": float(np.mean(v)) for k, v in scores.items()}

    def offer(self, params, loss_name: str, loss, step: int) -> dict[str, float]:
        """Validate ``params``, reached with training ``loss`` (named ``loss_name``; a
        non-finite one raises), and keep them if they are the best: the row to log."""
        loss = float(loss)
        if not np.isfinite(loss):
            raise FloatingPointError(f"{loss_name} is {loss} at step {step}")
        measures = self._measure(params)
        if measures["valid/rel_l2"] < self.measures["valid/rel_l2"]:
            self.params, self.measures = params, measures
        return {loss_name: loss, **measures, "valid/best_rel_l2": self.measures["valid/rel_l2"]}


def make_on_eval(config: CommanderTrainConfig, eval_env: CommanderEnv, run_dir):
    """Eval hook: mean L2 and ``ddhrl.quality`` measures on all held-out targets, and a sketch
    grid PNG."""
    targets = eval_env.targets
    blank_l2 = jnp.linalg.norm(targets.reshape(targets.shape[0], -1), axis=-1)
    n = min(config.sketches, targets.shape[0])

    def for_sac(sac):
        sketch = make_sketcher(eval_env, sac.networks.actor)

        def on_eval(step: int, state) -> dict[str, float]:
            canvases, scores = sketch(state.learner.actor_params, targets)
            rel = scores["rel_l2"]
            viz.save_grid(
                np.stack([np.asarray(targets[:n]), np.asarray(canvases[:n])]),
                run_dir / f"sketches_{step:09d}.png", row_labels=["target", "sketch"],
            )
            return {**{f"eval/{k}": float(jnp.mean(v)) for k, v in scores.items()},
                    "eval/l2": float(jnp.mean(rel * blank_l2))}

        return on_eval

    return for_sac


def run(config: CommanderTrainConfig, options: training.RunOptions):
    """Train one Commander; returns the ``TrainResult``."""
    env = CommanderEnv(load_targets(config.data, config.env.size, config.data_limit), config.env)
    # Evaluation uses the L2 reward: its episode return is 1 - rel-L2 of the final canvas.
    eval_env = CommanderEnv(
        load_targets(config.eval_data, config.env.size, config.eval_limit), config.env
    )
    return training.train_sac(
        "commander", config, env, options, eval_env=eval_env,
        show=("eval/rel_l2", "training/rel_l2", "training/discriminator/loss"),
        auxiliary_fn=lambda axis: make_auxiliary(config, axis),
        on_eval=make_on_eval(config, eval_env, options.out / "commander"),
    )
