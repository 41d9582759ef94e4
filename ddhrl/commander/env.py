"""The Commander's imaginary-canvas environment (paper §III-C), batched and jittable.

State ``(V_t, pos_t)`` and goal ``I``: the canvas ``V_t`` (``(H, W)`` ink in [0, 1]), the pen
position ``pos_t`` (``(x, y)`` pixels, ``ddhrl.core.canvas`` conventions) and the target ``I``.
Each step draws one straight stroke; an episode is ``episode_length`` (paper: 50) steps and
ends by truncation (``done = info["truncation"] = 1``), so a learner bootstraps through it.

Design choices (each one a ``CommanderConfig`` field):

* **Action range.** ``step`` takes the policy's action in ``[-1, 1]^3`` (the range of a
  tanh-squashed SAC policy, ours or Brax's) and maps it affinely to the paper's
  ``(down, dx, dy)`` in ``[0, 1]^3`` with ``paper_action``; ``canvas.stroke_end`` then places
  the end point in the square of half-size ``half_size`` around the pen. The Stroker's goals
  are paper actions, so deployment converts with the same ``paper_action``. ``down > 0.5`` in
  paper units is ``action[0] > 0`` in policy units.
* **Square half-size** 5 px (a stroke is at most 5 px per axis, 7 px diagonally; at the
  paper's 0.5 cm/px that is 2.5 cm for the Stroker). 50 strokes then lay up to ~250-350 px of
  line, more than a typical Quick, Draw! doodle scaled to 42 px holds, leaving room for pen-up
  travel; larger squares make each stroke coarser for the same action noise. A greedy search
  over half-sizes finds 5 the smallest on the plateau of sketch quality (see docs/design.md).
* **Pen start**: the canvas centre, like a robot starting from a fixed pose; pen-up moves reach
  any pixel within ``ceil(21 / 5) = 5`` steps. ``pen_start="ink"`` starts training episodes
  (``reset``) on a random inked pixel of the target instead, so that early, near-random
  policies meet target ink under the pen and learn what drawing along it is worth;
  ``reset_to`` (evaluation, deployment) always starts at the centre.
* **Observation** ``(H, W, C)`` float32 channels ``[canvas, pen, target]`` (indices
  ``CANVAS, PEN, TARGET``); the pen channel is ``canvas.pen_channel``'s Gaussian bump. Two
  optional channels, both off by default: ``coord_channels`` (x/W, y/H): the task is nearly
  translation-equivariant (strokes are relative to the pen, which the pen channel shows), so
  absolute position matters only near the border, and an encoder can add CoordConv channels
  itself without costing replay memory; ``step_channel`` (t / T): with truncation bootstrapped
  the learner treats the 50-step limit as outside the task (Pardo et al. 2018), so a time
  input would be inconsistent with that target; it is there for the other formulation.
* **Reward** ``rel_l2(V_{t-1}) - rel_l2(V_t)``: the decrease of the L2 distance to the
  target, divided by ``|I|`` so every target contributes on one scale (an episode's return is
  ``1 - rel_l2(V_T)``). This is the ``--reward l2`` ablation; the paper's discriminator reward
  ``d(V_t, I) - d(V_{t-1}, I)`` changes as ``d`` trains, so the learner relabels transitions
  with ``ddhrl.commander.discriminator.reward`` from the canvases in ``obs`` / ``next_obs``
  (``canvas_and_target``), and ignores this one.

Hindsight (``record_episodes``): ``info["achieved"]`` records each step's episode (a random
id drawn at ``reset``) and the strokes drawn after it, so that a replay buffer can find the
later canvases of the same episode (``ddhrl.commander.hindsight``).

Metrics (raw, per env): ``l2 = |V_t - I|_2`` over pixels, ``rel_l2 = l2 / |I|_2`` (1 for the
blank canvas), ``ink`` (mean ink of the canvas), and the last action's ``pen_down`` flag and
``travel`` (pen displacement in pixels, drawn or not).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ddhrl.commander.config import ACTION_SIZE, CommanderConfig, default_config
from ddhrl.commander.encoders import action_head, ego_features
from ddhrl.core import canvas, quality
from ddhrl.core.protocol import Env, State
from ddhrl.core.quality import l2_distance, relative_l2
from ddhrl.sac.networks import deterministic_action


@struct.dataclass
class Sketch:
    """The env's ``pipeline_state``: everything the next step depends on."""

    canvas: jax.Array  # (H, W) ink in [0, 1]
    pen: jax.Array  # (2,) pen position (x, y) in pixels
    target: jax.Array  # (H, W) goal image I
    step: jax.Array  # () int32, strokes drawn so far


def paper_action(action: jax.Array) -> jax.Array:
    """Policy action in ``[-1, 1]^3`` -> the paper's ``(down, dx, dy)`` in ``[0, 1]^3``."""
    return 0.5 * (jnp.asarray(action) + 1.0)


def check_targets(targets, size: int) -> np.ndarray:
    """Validated float32 copy of a ``(N, size, size)`` target stack with ink in [0, 1]."""
    arr = np.asarray(targets)
    if arr.ndim != 3 or arr.shape[1:] != (size, size) or arr.shape[0] == 0:
        raise ValueError(f"targets must have shape (N>0, {size}, {size}), got {arr.shape}")
    arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        raise ValueError("targets contain non-finite values")
    if arr.min() < 0.0 or arr.max() > 1.0:
        raise ValueError(f"targets must lie in [0, 1], got [{arr.min():.3g}, {arr.max():.3g}]")
    blank = np.flatnonzero(arr.reshape(len(arr), -1).max(axis=1) == 0.0)
    if blank.size:
        raise ValueError(f"{blank.size} target(s) are blank (no ink), first at index {blank[0]}")
    return arr


class CommanderEnv(Env):
    """Draw ``targets`` (``(N, H, W)``, sampled uniformly on each reset) with straight strokes."""

    def __init__(self, targets, config: CommanderConfig | None = None,
                 record_episodes: bool = False):
        self._config = config or default_config()
        self._targets = jnp.asarray(check_targets(targets, self._config.size))
        self._record_episodes = record_episodes

    @property
    def config(self) -> CommanderConfig:
        return self._config

    @property
    def features(self):
        """The env's own observation features, for SAC's "ego" encoder."""
        return ego_features(self._config)

    @property
    def action_head(self):
        """The actor's head for SAC's networks (``CommanderConfig.end_point_head``), or None."""
        return action_head(self._config)

    @property
    def targets(self) -> jax.Array:
        return self._targets

    def reset(self, rng: jax.Array) -> State:
        target_key, pen_key = jax.random.split(rng)
        target = self._targets[jax.random.randint(target_key, (), 0, self._targets.shape[0])]
        pen = None
        if self._config.pen_start == "ink":
            # Targets are never blank, but may hold no pixel >= 0.5: fall back to any ink.
            inked = jnp.where(jnp.any(target >= 0.5), target >= 0.5, target > 0.0).reshape(-1)
            pixel = jax.random.categorical(pen_key, jnp.where(inked, 0.0, -jnp.inf))
            pen = canvas.pixel_centres(self._config.shape).reshape(-1, 2)[pixel]
        if not self._record_episodes:
            return self.reset_to(target, pen)
        # A key of its own, so that recording leaves the targets' and pens' streams as they were.
        episode = jax.random.randint(jax.random.fold_in(rng, 1), (), 0, jnp.iinfo(jnp.int32).max)
        return self.reset_to(target, pen, episode)

    def reset_to(self, target: jax.Array, pen: jax.Array | None = None,
                 episode: jax.Array | int = 0) -> State:
        """Start an episode on a given ``(H, W)`` target (evaluation on a fixed set), the pen at
        ``pen`` (default: the centre); ``episode`` is its recorded id (``record_episodes``)."""
        state = self._start(target, pen)
        if not self._record_episodes:
            return state
        episode = jnp.asarray(episode, jnp.int32)
        return state.replace(info={**state.info, "episode": episode,
                                   "achieved": self._achieved(episode, state.pipeline_state)})

    @staticmethod
    def _achieved(episode: jax.Array, sketch: Sketch) -> dict[str, jax.Array]:
        return {"episode": episode, "step": sketch.step}

    def _start(self, target: jax.Array, pen: jax.Array | None) -> State:
        cfg = self._config
        if pen is None:
            pen = jnp.full((2,), 0.5 * cfg.size, jnp.float32)
        sketch = Sketch(
            canvas=jnp.zeros(cfg.shape, jnp.float32),
            pen=jnp.asarray(pen, jnp.float32),
            target=jnp.asarray(target, jnp.float32),
            step=jnp.zeros((), jnp.int32),
        )
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=sketch,
            obs=self.observe(sketch),
            reward=zero,
            done=zero,
            metrics=self._metrics(sketch, pen_down=zero, travel=zero),
            info={"truncation": zero},
        )

    def advance(self, sketch: Sketch, action: jax.Array) -> tuple[Sketch, jax.Array]:
        """The canvas transition alone: ``(next sketch, pen-down flag)`` for a policy action.

        ``step`` is this plus observation, reward and metrics; a search that only needs the next
        canvas (``experiments.baselines.greedy``) calls it directly.
        """
        cfg = self._config
        end, down = canvas.stroke_end(sketch.pen, paper_action(action), cfg.half_size, cfg.shape)
        drawn = canvas.draw_segment(sketch.canvas, sketch.pen, end, down, cfg.pen_width)
        return sketch.replace(canvas=drawn, pen=end, step=sketch.step + 1), down

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self._config
        sketch = state.pipeline_state
        nxt, down = self.advance(sketch, action)
        metrics = self._metrics(nxt, pen_down=down, travel=jnp.linalg.norm(nxt.pen - sketch.pen))
        reward = stroke_reward(sketch.canvas, nxt.canvas, sketch.target, cfg)
        # A non-finite action poisons the pen; end the episode as a termination (no bootstrap).
        broken = 1.0 - jnp.all(jnp.isfinite(nxt.pen)).astype(jnp.float32)
        truncation = (nxt.step >= cfg.episode_length).astype(jnp.float32) * (1.0 - broken)
        info = {**state.info, "truncation": truncation}
        if self._record_episodes:
            info["achieved"] = self._achieved(state.info["episode"], nxt)
        return state.replace(
            pipeline_state=nxt,
            obs=self.observe(nxt),
            reward=reward,
            done=jnp.maximum(truncation, broken),
            metrics=metrics,
            info=info,
        )

    def observe(self, sketch: Sketch) -> jax.Array:
        """The observation of a sketch state (deployment re-observes a synced sketch)."""
        cfg = self._config
        planes = [sketch.canvas, canvas.pen_channel(sketch.pen, cfg.shape, cfg.pen_sigma),
                  sketch.target]
        if cfg.coord_channels:
            xy = canvas.pixel_centres(cfg.shape) / cfg.size
            planes += [xy[..., 0], xy[..., 1]]
        if cfg.step_channel:
            planes.append(jnp.full(cfg.shape, sketch.step / cfg.episode_length, jnp.float32))
        return jnp.stack(planes, axis=-1)

    def _metrics(self, sketch: Sketch, pen_down, travel) -> dict[str, jax.Array]:
        return {
            "l2": l2_distance(sketch.canvas, sketch.target),
            "rel_l2": relative_l2(sketch.canvas, sketch.target),
            "ink": jnp.mean(sketch.canvas),
            "pen_down": jnp.asarray(pen_down, jnp.float32),
            "travel": jnp.asarray(travel, jnp.float32),
        }

    @property
    def observation_shape(self) -> tuple[int, int, int]:
        """Shape ``(H, W, C)`` of one observation."""
        return self._config.observation_shape

    @property
    def observation_size(self) -> int:
        """Flat size of one observation (Brax's int convention); see ``observation_shape``."""
        return math.prod(self.observation_shape)

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "jax"


def stroke_reward(before: jax.Array, after: jax.Array, target: jax.Array,
                  config: CommanderConfig) -> jax.Array:
    """The L2 reward of a stroke that took canvas ``before`` to ``after`` (``(H, W)``): the fall
    of rel-L2 to ``target``, plus ``config.reward_blur_weight`` times the fall of the blurred
    rel-L2 (the env's reward and the hindsight relabelling's, one function)."""
    reward = relative_l2(before, target) - relative_l2(after, target)
    if config.reward_blur_weight:
        reward = reward + config.reward_blur_weight * (
            quality.blurred_relative_l2(before, target)
            - quality.blurred_relative_l2(after, target))
    return reward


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
    deterministic episode per target, jitted; ``quality`` maps ``ddhrl.core.quality.KEYS`` to
    ``(N,)`` arrays."""

    def one(params, target):
        sketch = play_episode(env, actor, params, target)[0].pipeline_state
        return sketch.canvas, quality.sketch_quality(sketch.canvas, sketch.target)

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))
