"""The Commander's imaginary-canvas environment (paper §III-C), batched and jittable.

State ``(V_t, pos_t)`` and goal ``I``: the canvas ``V_t`` (``(H, W)`` ink in [0, 1]), the pen
position ``pos_t`` (``(x, y)`` pixels, ``ddhrl.canvas`` conventions) and the target ``I``.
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
  line, against a median of ~150 px of ink in a Quick, Draw! doodle scaled to 42 px, leaving
  room for pen-up travel; larger squares make each stroke coarser for the same action noise.
  Greedy search (64 candidates, 64 Quick, Draw! test doodles) ends at rel-L2 0.71 / 0.68 /
  0.66 / 0.65 / 0.66 with half-sizes 3 / 4 / 5 / 6 / 8 px: 5 is the smallest on the plateau.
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
  with ``ddhrl.discriminator.reward`` from the canvases in ``obs`` / ``next_obs``
  (``canvas_and_target``), and ignores this one.

Metrics (raw, per env): ``l2 = |V_t - I|_2`` over pixels, ``rel_l2 = l2 / |I|_2`` (1 for the
blank canvas), ``ink`` (mean ink of the canvas), and the last action's ``pen_down`` flag and
``travel`` (pen displacement in pixels, drawn or not).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ddhrl import canvas
from ddhrl.geometry import GEOMETRY, Geometry
from ddhrl.geometry import check as check_geometry
from ddhrl.protocol import Env, State

CANVAS, PEN, TARGET = 0, 1, 2
"""Channel indices of the canvas, pen-position and target planes in an observation."""
ACTION_SIZE = 3
"""``(down, dx, dy)`` in [-1, 1] (``paper_action`` maps it to the paper's units)."""
EGO_SURROUNDS = ("ink_difference", "raw", "learned", "learned_signed")
"""The choices of ``CommanderConfig.ego_surround``."""


@dataclasses.dataclass(frozen=True)
class CommanderConfig:
    """Commander env settings; defaults follow the paper where it says, else the module doc."""

    geometry: Geometry = GEOMETRY
    """Canvas size, stroke square and pen width (``ddhrl.geometry``: the Stroker's too)."""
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
    end_point_head: bool = False
    """Place pen-down strokes' end points with ``EndPointHead`` (a convolutional head on the
    pen-centred fovea) after the actor's MLP; a network choice the env holds, like the "ego"
    features, so that a checkpoint's config rebuilds its actor."""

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


def l2_distance(canvas_: jax.Array, target: jax.Array) -> jax.Array:
    """Euclidean distance over the last two (pixel) axes."""
    return jnp.sqrt(jnp.sum((canvas_ - target) ** 2, axis=(-2, -1)))


def relative_l2(canvas_: jax.Array, target: jax.Array) -> jax.Array:
    """``|V - I| / |I|``: the L2 distance relative to that of the blank canvas (which is 1)."""
    # Targets are checked non-blank on construction; the floor only keeps traced calls finite.
    return l2_distance(canvas_, target) / jnp.maximum(l2_distance(jnp.zeros_like(target), target),
                                                      1e-6)


def canvas_and_target(obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The canvas ``V`` and target ``I`` planes of (a batch of) observations ``(..., H, W, C)``."""
    return obs[..., CANVAS], obs[..., TARGET]


def pen_fovea(obs: jax.Array, radius: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(planes, row, col)``: the ``2 radius + 1`` square of one observation ``(H, W, C)``
    centred on the pen's pixel ``(row, col)`` (the argmax of the pen channel), planes
    ``[canvas, target, pen, inside]``, zero outside the canvas."""
    h, w = obs.shape[:2]
    pen = obs[..., PEN]
    flat = jnp.argmax(pen)
    row, col = flat // w, flat % w
    offsets = jnp.arange(-radius, radius + 1)
    planes = jnp.stack([obs[..., CANVAS], obs[..., TARGET], pen, jnp.ones_like(pen)], axis=-1)
    rows, cols = row + offsets, col + offsets
    fovea = planes[jnp.clip(rows, 0, h - 1)][:, jnp.clip(cols, 0, w - 1)]
    inside = ((rows >= 0) & (rows < h))[:, None] & ((cols >= 0) & (cols < w))[None, :]
    return fovea * inside[..., None], row, col


def egocentric_features(obs: jax.Array, fovea_radius: int = 7, pool: int = 7,
                        surround_planes: str = "ink_difference",
                        learned: jax.Array | None = None) -> jax.Array:
    """Flat pen-centred features of one observation ``(H, W, C)`` (the "ego" SAC encoder).

    Strokes are relative to the pen, so the policy's job is nearly translation-equivariant:
    "draw toward missing ink near the pen". Re-centring the view on the pen (located by the
    argmax of the pen channel) hands an MLP that structure instead of making it learn where
    the pen is. Two views of the canvas translated so the pen's pixel is the centre, zero
    outside the canvas, with an ``inside`` plane marking the canvas (1407 features at 42 px):

    * fovea: the ``2 r + 1`` square around the pen at full resolution, planes ``[canvas,
      target, pen, inside]`` (the pen plane's bump gives the sub-pixel position);
    * surround: the whole ``(2H - 1) x (2W - 1)`` pen-centred window, average-pooled in
      ``pool`` x ``pool`` cells symmetric about the pen, planes ``[missing ink = relu(I - V),
      excess ink = relu(V - I), inside]``: where to go next. With ``surround_planes="raw"`` the
      planes are ``[canvas, target, inside]``: no hand-made difference, the network forms it;
      with ``"learned"`` they are ``learned`` ``(H, W, K)`` (``LearnedSurround``'s maps) and
      ``inside``.
    """
    h, w = obs.shape[:2]
    canvas_, pen, target = obs[..., CANVAS], obs[..., PEN], obs[..., TARGET]
    fovea, row, col = pen_fovea(obs, fovea_radius)
    # An odd number of cells covering 2n - 1 pixels, the middle one centred on the pen.
    cells_h, cells_w = (2 * ((n + pool - 1) // (2 * pool)) + 1 for n in (2 * h - 1, 2 * w - 1))
    if surround_planes == "learned":
        if learned is None or learned.shape[:2] != (h, w):
            raise ValueError(f"surround 'learned' needs maps of shape ({h}, {w}, K)")
        ink = jnp.concatenate([learned, jnp.ones_like(pen)[..., None]], axis=-1)
    elif surround_planes == "raw":
        ink = jnp.stack([canvas_, target, jnp.ones_like(pen)], axis=-1)
    else:
        ink = jnp.stack([jax.nn.relu(target - canvas_), jax.nn.relu(canvas_ - target),
                         jnp.ones_like(pen)], axis=-1)

    def cells(centre, n_cells, n):  # (n_cells, n) membership of pixels in the cells
        first = centre - (n_cells // 2) * pool - pool // 2 + pool * jnp.arange(n_cells)
        pixels = jnp.arange(n)
        return ((pixels >= first[:, None]) & (pixels < first[:, None] + pool)).astype(ink.dtype)

    # Membership matmuls, not a gathered window of a padded canvas or a summed-area table:
    # XLA's CPU batched gathers and cumsum made those 4x slower.
    sums = jnp.einsum("ai,ijc,bj->abc", cells(row, cells_h, h), ink, cells(col, cells_w, w))
    surround = sums / pool**2
    return jnp.concatenate([fovea.reshape(-1), surround.reshape(-1)])


class LearnedSurround(nn.Module):
    """The "ego" features with a learned surround, on a batch of observations ``(N, H, W, C)``.

    The hand-made missing and excess ink, ``relu(I - V)`` and ``relu(V - I)``, are two maps of
    one 1 x 1 convolution of canvas and target followed by a relu. Here ``maps`` such maps,
    ``relu(W [V, I] + b)``, are learned with the networks and pooled about the pen as the
    hand-made ones are, so that the encoder sees only the raw channels; pooling the raw planes
    themselves (``"raw"``) instead loses which ink is missing where missing and excess ink share
    a cell.

    With ``signed``, ``maps / 2`` linear maps ``z`` give ``[relu(z), relu(-z)]`` (a concatenated
    relu; the hand-made pair is ``z = I - V``). A plain relu map of inputs in [0, 1] is dead
    wherever both its weights are negative, and one sign of a difference says nothing of the
    other; a signed pair is never dead and carries each difference and its opposite.
    """

    maps: int = 4
    signed: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        if self.signed and self.maps % 2:
            raise ValueError(f"a signed LearnedSurround needs an even number of maps, "
                             f"got {self.maps}")
        raw = jnp.stack([obs[..., CANVAS], obs[..., TARGET]], axis=-1)
        linear = nn.Dense(self.maps // 2 if self.signed else self.maps, name="pointwise")(raw)
        learned = nn.relu(jnp.concatenate([linear, -linear], axis=-1) if self.signed else linear)
        return jax.vmap(lambda o, m: egocentric_features(o, surround_planes="learned",
                                                         learned=m))(obs, learned)


def ego_features(config: CommanderConfig):
    """The "ego" encoder's features under ``config``: one observation -> flat features, or for
    a learned surround the ``LearnedSurround`` module on a batch (one function or module per
    surround, so networks built twice from one config compare equal)."""
    if config.ego_surround in ("learned", "learned_signed"):
        return LearnedSurround(signed=config.ego_surround == "learned_signed")
    return _EGO_FEATURES[config.ego_surround]


_EGO_FEATURES = {name: functools.partial(egocentric_features, surround_planes=name)
                 for name in ("ink_difference", "raw")}


class EndPointHead(nn.Module):
    """Moves the end points of an actor's pen-down strokes onto what the fovea shows.

    An MLP on flat features places an end point to about a pixel; pixel L2 on 1.5 px lines
    needs a fraction of one. This head is convolutional on the pen-centred fovea
    (``pen_fovea``'s planes plus a Gaussian bump at the MLP's proposed end point), so that
    "slide the end point onto the nearby target line" is the same computation wherever it
    happens, and reads its output off as a soft-argmax: the mean pixel position under
    ``softmax(score + log bump)``. The score layer starts at zero, so the head starts as
    (nearly) the identity. The pen's sub-pixel position is the centroid of the pen plane's
    bump. Maps pre-tanh ``loc (..., 3)`` for observations ``(..., H, W, C)`` to ``loc``;
    pen-up strokes (``loc[0] <= 0``) and the pen-down flag pass through."""

    half_size: float
    radius: int = 7
    channels: tuple[int, ...] = (32, 32, 32)

    @nn.compact
    def __call__(self, obs: jax.Array, loc: jax.Array) -> jax.Array:
        flat_obs = obs.astype(jnp.float32).reshape((-1, *obs.shape[-3:]))
        flat_loc = loc.reshape((-1, loc.shape[-1]))
        planes = jax.vmap(pen_fovea, in_axes=(0, None))(flat_obs, self.radius)[0]
        grid = jnp.arange(-self.radius, self.radius + 1, dtype=jnp.float32)
        gx, gy = grid[None, None, :], grid[None, :, None]

        def centroid(weights):  # (N, 2r+1, 2r+1) -> (N, 2) fovea x, y
            return jnp.stack([jnp.sum(weights * gx, (1, 2)), jnp.sum(weights * gy, (1, 2))],
                             -1) / jnp.sum(weights, (1, 2))[:, None]

        pen_at = centroid(planes[..., 2])
        proposal = jnp.tanh(flat_loc[:, 1:])  # image y grows down, the action's dy up
        aim = pen_at + jnp.stack([proposal[:, 0], -proposal[:, 1]], -1) * self.half_size
        log_bump = -0.5 * ((gx - aim[:, 0, None, None]) ** 2 + (gy - aim[:, 1, None, None]) ** 2)
        x = jnp.concatenate([planes, jnp.exp(log_bump)[..., None]], -1)
        for i, width in enumerate(self.channels):
            x = nn.relu(nn.Conv(width, (3, 3), padding="SAME", name=f"conv_{i}")(x))
        score = nn.Conv(1, (1, 1), kernel_init=nn.initializers.zeros, name="score")(x)[..., 0]
        weights = jax.nn.softmax((score + log_bump).reshape(len(x), -1), -1).reshape(score.shape)
        offset = (centroid(weights) - pen_at) / self.half_size
        end = jnp.clip(jnp.stack([offset[:, 0], -offset[:, 1]], -1), -HEAD_EDGE, HEAD_EDGE)
        xy = jnp.where(flat_loc[:, :1] > 0, jnp.arctanh(end), flat_loc[:, 1:])
        return jnp.concatenate([flat_loc[:, :1], xy], -1).reshape(loc.shape)


HEAD_EDGE = 1.0 - 1e-4
"""``EndPointHead`` keeps end points this far inside the square, so their ``arctanh`` is finite."""


def action_head(config: CommanderConfig) -> EndPointHead | None:
    """The actor's head after its MLP under ``config`` (``end_point_head``), or None."""
    return EndPointHead(config.half_size) if config.end_point_head else None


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

    def __init__(self, targets, config: CommanderConfig | None = None):
        self._config = config or default_config()
        self._targets = jnp.asarray(check_targets(targets, self._config.size))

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
        if self._config.pen_start == "centre":
            return self.reset_to(target)
        # Targets are never blank, but may hold no pixel >= 0.5: fall back to any ink.
        inked = jnp.where(jnp.any(target >= 0.5), target >= 0.5, target > 0.0).reshape(-1)
        pixel = jax.random.categorical(pen_key, jnp.where(inked, 0.0, -jnp.inf))
        pen = canvas.pixel_centres(self._config.shape).reshape(-1, 2)[pixel]
        return self.reset_to(target, pen)

    def reset_to(self, target: jax.Array, pen: jax.Array | None = None) -> State:
        """Start an episode on a given ``(H, W)`` target (evaluation on a fixed set), the pen at
        ``pen`` (default: the centre)."""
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
        reward = relative_l2(sketch.canvas, sketch.target) - metrics["rel_l2"]
        # A non-finite action poisons the pen; end the episode as a termination (no bootstrap).
        broken = 1.0 - jnp.all(jnp.isfinite(nxt.pen)).astype(jnp.float32)
        truncation = (nxt.step >= cfg.episode_length).astype(jnp.float32) * (1.0 - broken)
        return state.replace(
            pipeline_state=nxt,
            obs=self.observe(nxt),
            reward=reward,
            done=jnp.maximum(truncation, broken),
            metrics=metrics,
            info={**state.info, "truncation": truncation},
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
