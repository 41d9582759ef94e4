"""Tiled sketches: a target of ``42K x 42K`` px drawn as ``K x K`` tiles, each one 42 px
Commander episode on its part of the residual, after a coarse whole-canvas pass (by default
played, not drawn).

The sheet stays the 21 cm square: a sheet pixel is ``5 / K`` mm and every tile's pixel is a
sheet pixel, so the Commander runs unchanged on a tile and its 1.5 px pen is ``7.5 / K`` mm
there (the pen width scaled to the tile). The targets come from the loaders at ``42K`` px
(``ddhrl.data.load(spec, size=42 * K)``), their lines the same 1.5 px on the sheet.

* **Coarse pass**: the target max-pooled to 42 px (``downsample``: a 1.5 px line stays a line of
  about the width the loaders draw at 42 px, where block averaging would leave a faint
  ``1 / K`` grey the Commander never trained on), one deterministic episode, its strokes
  scaled by ``K`` onto the sheet: the plain sketch the tiled one is measured against.
  ``coarse_pen`` says how they are drawn there: ``"none"`` (the default, ``DEFAULT_COARSE_PEN``)
  not at all, so the tiles start from the whole target; ``"tile"`` with the tiles' pen; or
  ``"sheet"`` with the 42 px pen (``7.5`` mm: the coarse canvas upsampled, the arm's pen as
  today). A coarse stroke lies off its line by a fraction of a 42 px pixel
  (experiments/results/commander_corrections.md), which is ``K`` sheet pixels: at ``K = 4``
  about the thin line's width, so the thin pen lays much of its ink beside the target's line,
  and the thick pen ``K`` times the line's width; ink no tile can take back
  (experiments/results/tiles_coarse/tiles_coarse.md measures the three).
* **Residual** ``target * (1 - drawn)``, ``drawn`` the ink on the sheet so far: ink
  composites as ``1 - (1 - a)(1 - b)``, so this is the target's ink at each pixel that the
  strokes so far left uncovered, with no threshold (a pixel half covered keeps half its target
  ink to draw). Ink laid off the target cannot be erased.
* **Tiles**: the residual cut into ``K x K`` tiles of 42 px, all of them one batch of episodes
  (vmap), the pen starting at each tile's centre; a tile whose residual holds no pixel of at
  least ``quality.INK`` is not drawn (a trained Commander given a blank target still moves the
  pen, and may ink).
* **Seams**: each tile's strokes are drawn on the sheet at the tile's offset, not pasted as a
  42 px canvas, so the ink of a stroke that ends on a border spills over it as the pen's would
  (a pasted tile cuts it at the border). That alone does not close the seam (the band is worse
  than the interior drawn on the sheet or pasted alike; experiments/results/tiles.md): a tile
  sees a line cut at its border, which its training targets, fitted inside a 2 px margin,
  never showed. ``seams="offset"`` handles them with overlapping tiles: a **seam pass** of
  ``(K-1) x (K-1)`` more 42 px windows (``offset_origins``), the grid shifted by half a tile so
  each is centred on an inner tile corner and every inner border, but for its half tile at
  the sheet's edge, runs down the middle of one, away from its edges; each is an episode on
  the residual of the coarse pass and the tiles (``target * (1 - drawn)`` again), its
  strokes drawn on the sheet with the same pen and planned in sheet px like the tiles' (a
  window's episode stays in its window, so the plan stays on the sheet). Windows at any
  origin go through ``split_windows`` / ``join_windows``, the grid's tiles among them.
  ``seam_errors`` measures the seam either way: the squared error and target ink within
  ``SEAM_BAND`` px of an inner tile border and elsewhere, to pool over a set as rel-L2 of
  band and interior.

``K = 1`` is the plain sketch: the coarse pass is then the one tile, and a second episode on
its residual would be a second sketch, not a finer one. Everything is jitted once per ``K``
(``make_tiled_sketcher``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ddhrl.commander import refine
from ddhrl.commander.env import CommanderEnv, paper_action, play_episode
from ddhrl.core import canvas, quality

SEAM_BAND = 3.0
"""Sheet pixels: a pixel whose centre lies this close to an inner tile border is in the seam."""
MAX_TILES = 16
"""The largest ``K`` the command lines take (a 672 px sheet; past it a run only exhausts the
machine)."""
COARSE_PENS = ("none", "tile", "sheet")
"""How the coarse pass's strokes are drawn on the sheet, if at all (module docstring)."""
DEFAULT_COARSE_PEN = "none"
"""The coarse pass the sketcher and the command lines draw unless told: none, as the tiles on
the whole target alone are closer to it (experiments/results/tiles_coarse/)."""
SEAMS = ("none", "offset")
"""Whether a seam pass of offset windows follows the tiles (module docstring)."""
DEFAULT_SEAMS = "offset"
"""The seam pass the sketcher and the command lines take unless told: on, as it lowers the
seam band's rel-L2 and the whole sketch's too (experiments/results/tiles.md measures both)."""


class Tiled(NamedTuple):
    """A batch of tiled sketches (``N`` targets of ``42K`` px)."""

    canvas: jax.Array  # (N, 42K, 42K) the sketch: coarse pass, then tiles drawn on the sheet
    plain: jax.Array  # (N, 42K, 42K) the coarse pass's 42 px canvas upsampled: the plain sketch
    pasted: jax.Array  # (N, 42K, 42K) the sketch with each tile's 42 px canvas pasted (seams)
    coarse: jax.Array  # (N, 42K, 42K) the coarse pass alone on the sheet
    strokes: jax.Array  # (N,) pen-down strokes drawn, coarse pass and tiles
    tiles_drawn: jax.Array  # (N,) tiles and seam-pass windows whose residual held ink
    # The plan, sheet px: E = 1 + K * K episodes (1 for K = 1), plus (K - 1)^2 with the seam
    # pass, the coarse pass's first (its strokes scaled by K), then the tiles' in row-major
    # order, then the seam pass's windows'; T strokes each. A window that is not drawn has
    # every stroke pen-up.
    starts: jax.Array  # (N, E, T, 2) each stroke's start
    ends: jax.Array  # (N, E, T, 2) each stroke's end
    down: jax.Array  # (N, E, T) 1 where the stroke inks


def seams_of(seam_pass: bool | None) -> str:
    """The ``seams`` of a command line's ``--seam-pass`` / ``--no-seam-pass`` (None: neither,
    ``DEFAULT_SEAMS``)."""
    return DEFAULT_SEAMS if seam_pass is None else ("offset" if seam_pass else "none")


def windows(k: int, seams: str) -> int:
    """Episodes a tiled sketch of ``K`` plays after its coarse pass: the tiles, and the seam
    pass's windows with ``seams="offset"`` (none for ``K = 1``)."""
    return 0 if k == 1 else k * k + ((k - 1) ** 2 if seams == "offset" else 0)


def downsample(image: jax.Array, k: int) -> jax.Array:
    """``(..., 42K, 42K)`` -> ``(..., 42, 42)``: the maximum of each ``K x K`` block."""
    *lead, h, w = image.shape
    return image.reshape(*lead, h // k, k, w // k, k).max(axis=(-3, -1))


def upsample(image: jax.Array, k: int) -> jax.Array:
    """``(..., H, W)`` -> ``(..., KH, KW)``, each pixel a ``K x K`` block."""
    return jnp.repeat(jnp.repeat(image, k, axis=-2), k, axis=-1)


def tile_origins(k: int, size: int) -> jax.Array:
    """``(K * K, 2)`` sheet position ``(x, y)`` of each tile's top-left corner (row-major)."""
    return window_origins(size, 0.0, k)


def offset_origins(k: int, size: int) -> jax.Array:
    """``((K-1)^2, 2)`` top-left corners ``(x, y)`` of the seam pass's windows (row-major):
    the grid's origins shifted by half a tile, so each window is centred on an inner tile
    corner and its middle rows and columns run along the borders that meet there."""
    return window_origins(size, 0.5, k - 1)


def window_origins(size: int, shift: float, count: int) -> jax.Array:
    """``(count * count, 2)`` top-left corners ``(x, y)`` of ``size`` px windows in a grid
    (row-major), each ``shift`` tiles right of and below a tile's corner: inside a sheet of
    ``K`` tiles while ``shift + count <= K``."""
    rows, cols = jnp.meshgrid(jnp.arange(count), jnp.arange(count), indexing="ij")
    return ((jnp.stack([cols.ravel(), rows.ravel()], -1) + shift) * size).astype(jnp.float32)


def split_windows(image: jax.Array, origins: jax.Array, size: int) -> jax.Array:
    """``(H, W)`` -> ``(W_, size, size)``: the windows of ``image`` at integer ``origins``
    ``(W_, 2)`` ``(x, y)``."""
    corners = origins.astype(jnp.int32)
    return jax.vmap(lambda xy: jax.lax.dynamic_slice(image, (xy[1], xy[0]), (size, size))
                    )(corners)


def join_windows(windows: jax.Array, origins: jax.Array, shape: tuple[int, int]) -> jax.Array:
    """The sheet ``shape`` of ``windows`` ``(W_, n, n)`` laid at ``origins`` (``split_windows``')
    on a blank one in turn, their ink composited where they overlap."""
    n = windows.shape[-1]

    def lay(sheet, window_xy):
        window, xy = window_xy
        corner = (xy[1], xy[0])
        under = jax.lax.dynamic_slice(sheet, corner, (n, n))
        return jax.lax.dynamic_update_slice(sheet, canvas.composite(under, window), corner), None

    blank = jnp.zeros(shape, windows.dtype)
    return jax.lax.scan(lay, blank, (windows, origins.astype(jnp.int32)))[0]


def split_tiles(image: jax.Array, k: int) -> jax.Array:
    """``(42K, 42K)`` -> ``(K * K, 42, 42)``, tiles in row-major order."""
    n = image.shape[-1] // k
    return split_windows(image, tile_origins(k, n), n)


def join_tiles(tiles: jax.Array, k: int) -> jax.Array:
    """``split_tiles``' inverse."""
    n = tiles.shape[-1]
    return join_windows(tiles, tile_origins(k, n), (k * n, k * n))


def episode_strokes(env: CommanderEnv, actions: jax.Array,
                    pen: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``(p0, p1 (T, 2), down (T,))`` of an episode's ``actions`` from ``pen``: the strokes
    ``env.advance`` drew, without redrawing its canvas."""
    cfg = env.config

    def body(start, action):
        end, down = canvas.stroke_end(start, paper_action(action), cfg.half_size, cfg.shape)
        return end, (start, end, down)

    return jax.lax.scan(body, pen, actions)[1]


def draw_strokes(p0: jax.Array, p1: jax.Array, down: jax.Array, extent: float, width: float,
                 shape: tuple[int, int]) -> jax.Array:
    """The canvas ``shape`` of strokes ``(S, 2)`` that span at most ``extent`` px per axis, each
    rasterised on its own small window (``canvas.stroke_window``): a 168 px sheet of 850
    strokes costs windows, not 850 full canvases."""
    def alpha(a, b, d):
        origin, _, distance = canvas.stroke_window(a, b, extent, width, shape)
        return origin, d * canvas.coverage(distance, width)

    origins, alphas = jax.vmap(alpha)(p0, p1, down)
    return canvas.overlay_windows(origins, alphas, shape)


def plan_mm(tiled: Tiled, index: int, k: int, mm_per_px: float
            ) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``(starts, ends (T, 2), down (T,))`` of each episode of sketch ``index`` of ``tiled``
    (``make_tiled_sketcher``'s for ``K = k``), in sheet millimetres (``mm_per_px`` a 42 px
    canvas's pixel; a sheet pixel is ``1 / K`` of it): the coarse pass's, then each tile's."""
    scale = mm_per_px / k
    return [(np.asarray(s, np.float64) * scale, np.asarray(e, np.float64) * scale,
             np.asarray(d)) for s, e, d in zip(tiled.starts[index], tiled.ends[index],
                                               tiled.down[index], strict=True)]


def seam_mask(k: int, size: int, band: float = SEAM_BAND) -> jax.Array:
    """``(42K, 42K)`` True within ``band`` px of an inner tile border (none for ``K = 1``)."""
    centres = jnp.arange(k * size) + 0.5
    borders = jnp.arange(1, k) * size
    if k == 1:
        return jnp.zeros((size, size), bool)
    near = jnp.min(jnp.abs(centres[:, None] - borders[None, :]), axis=1) < band
    return near[:, None] | near[None, :]


def seam_errors(sketch: jax.Array, target: jax.Array, k: int, size: int) -> dict[str, jax.Array]:
    """Per sketch ``(N,)``: squared error and squared target ink in the seam band and in the
    interior, to pool over a set (``seam_rel_l2``)."""
    band = seam_mask(k, size)
    err, ink = (sketch - target) ** 2, target ** 2
    return {"seam_err": jnp.sum(err * band, (-2, -1)), "seam_ink": jnp.sum(ink * band, (-2, -1)),
            "interior_err": jnp.sum(err * ~band, (-2, -1)),
            "interior_ink": jnp.sum(ink * ~band, (-2, -1))}


def seam_rel_l2(errors: dict) -> dict[str, float]:
    """rel-L2 of the seam band and of the interior, pooled over every sketch of ``errors``
    (NaN for a part without target ink: ``K = 1`` has no seam)."""
    def pooled(part):
        ink = float(jnp.sum(errors[f"{part}_ink"]))
        return math.sqrt(float(jnp.sum(errors[f"{part}_err"])) / ink) if ink > 0 else math.nan

    return {"seam_rel_l2": pooled("seam"), "interior_rel_l2": pooled("interior")}


def sketch_env(config) -> CommanderEnv:
    """A Commander env of ``config`` to play episodes on given targets (``play_episode``);
    its own target set, never drawn from, is one full canvas."""
    return CommanderEnv(np.ones((1, *config.shape), np.float32), config)


def episode(env: CommanderEnv, actor, params, target: jax.Array):
    """``(canvas, (p0, p1, down))`` of one deterministic episode on ``target`` (42 px), the pen
    starting at the centre as ``env.reset_to``'s does."""
    centre = jnp.full((2,), 0.5 * env.config.size, jnp.float32)
    state, actions = play_episode(env, actor, params, target, centre)
    return state.pipeline_state.canvas, episode_strokes(env, actions, centre)


def refined_player(env: CommanderEnv, actor, config: refine.RefineConfig):
    """A ``player`` (``make_tiled_sketcher``'s): the policy's episode, its plan then refined by
    ``config.steps`` Adam steps on the same target (``ddhrl.commander.refine.refine_plan``,
    from the centre, the best iterate by rel-L2 kept, the policy's plan among them), drawn as
    ``refine.draw_plan`` draws it (the env's canvas up to float rounding)."""
    centre = jnp.full((2,), 0.5 * env.config.size, jnp.float32)

    def play(params, target):
        _, actions = play_episode(env, actor, params, target, centre)
        plan = refine.refine_plan(env.config, config, target, centre, actions)
        drawn = refine.draw_plan(env.config, centre, plan)[0]
        return drawn, episode_strokes(env, plan, centre)

    return play


def tile_pass(env: CommanderEnv, actor, params, residual: jax.Array, k: int, player=None,
              origins: jax.Array | None = None):
    """``(window canvases (W, 42, 42), p0, p1 (W, T, 2) on the sheet, down (W, T),
    drawn (W,))``: one episode per 42 px window of ``residual`` (``(42K, 42K)``) at
    ``origins`` (``(W, 2)`` sheet px, integer; default the ``K x K`` tiles,
    ``tile_origins``), batched; the strokes of a window that is not drawn are masked out
    (``down = 0``). ``player(params, target)`` plays an episode (default: the policy's,
    ``episode``)."""
    player = player or (lambda params, part: episode(env, actor, params, part))
    size = env.config.size
    origins = tile_origins(k, size) if origins is None else origins
    parts = split_windows(residual, origins, size)
    drawn = jnp.any(parts >= quality.INK, axis=(-2, -1))
    canvases, (p0, p1, down) = jax.vmap(lambda part: player(params, part))(parts)
    offset = origins[:, None]
    return canvases, p0 + offset, p1 + offset, down * drawn[:, None], drawn


def make_tiled_sketcher(env: CommanderEnv, actor, k: int, coarse_pen: str = DEFAULT_COARSE_PEN,
                        player=None, seams: str = DEFAULT_SEAMS):
    """``sketch(actor_params, targets (N, 42K, 42K)) -> Tiled``, jitted (one compile per ``K``
    and batch shape). ``player(params, target (42, 42)) -> (canvas, (p0, p1, down))`` plays
    the coarse pass's and every tile's episode (default: the policy's deterministic one,
    ``episode``; ``refined_player`` refines its plan; a search baseline may take ``params``
    for its random key, the same for every episode of a target). ``seams="offset"`` adds the
    seam pass (module docstring): ``(K-1)^2`` windows on the inner tile corners, each an
    episode on the residual of the coarse pass and the tiles; ``"none"`` leaves it out."""
    player = player or (lambda params, target: episode(env, actor, params, target))
    if coarse_pen not in COARSE_PENS:
        raise ValueError(f"coarse_pen must be one of {COARSE_PENS}, got {coarse_pen!r}")
    if seams not in SEAMS:
        raise ValueError(f"seams must be one of {SEAMS}, got {seams!r}")
    if k < 1:
        raise ValueError(f"K must be >= 1, got {k}")
    cfg = env.config
    width, sheet = cfg.pen_width, (k * cfg.size, k * cfg.size)
    extent = cfg.half_size  # a stroke's end lies within half_size of its start along each axis
    passes = [tile_origins(k, cfg.size)] + ([offset_origins(k, cfg.size)]
                                            if seams == "offset" and k > 1 else [])

    def one(params, target):
        coarse_canvas, (c0, c1, cdown) = player(params, downsample(target, k))
        if k == 1:
            return Tiled(*[coarse_canvas] * 4, jnp.sum(cdown), jnp.int32(0),
                         c0[None], c1[None], cdown[None])
        plain = upsample(coarse_canvas, k)
        if coarse_pen == "sheet":
            coarse = plain
        elif coarse_pen == "tile":
            coarse = draw_strokes(k * c0, k * c1, cdown, k * extent, width, sheet)
        else:  # played for the plain sketch, not drawn
            coarse, cdown = jnp.zeros_like(plain), jnp.zeros_like(cdown)
        sketch, pasted = coarse, coarse
        starts, ends, downs, drawn = [k * c0[None]], [k * c1[None]], [cdown[None]], []
        for origins in passes:  # each pass sketches the residual of every pass before it
            canvases, p0, p1, down, window_drawn = tile_pass(
                env, actor, params, target * (1.0 - sketch), k, player, origins)
            sketch = canvas.composite(sketch, draw_strokes(
                p0.reshape(-1, 2), p1.reshape(-1, 2), down.ravel(), extent, width, sheet))
            pasted = canvas.composite(pasted, join_windows(
                canvases * window_drawn[:, None, None], origins, sheet))
            starts, ends, downs = starts + [p0], ends + [p1], downs + [down]
            drawn.append(window_drawn)
        downs, drawn = jnp.concatenate(downs), jnp.concatenate(drawn)
        return Tiled(sketch, plain, pasted, coarse, jnp.sum(downs),
                     jnp.sum(drawn).astype(jnp.int32), jnp.concatenate(starts),
                     jnp.concatenate(ends), downs)

    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


_sketch_quality = jax.jit(quality.sketch_quality)


def measure(canvases: np.ndarray, targets: np.ndarray, k: int, mm_per_px: float,
            batch: int = 16) -> dict[str, np.ndarray]:
    """``(N,)`` per ``quality.KEYS`` of ``canvases`` against ``targets`` (``(N, 42K, 42K)`` host
    arrays), the chamfer distance in mm on the sheet (``chamfer_mm``; ``mm_per_px`` is a 42 px
    canvas's pixel), ``batch`` at a time: the chamfer distance of a 168 px canvas holds 168^3
    floats."""
    scores = [jax.device_get(_sketch_quality(canvases[i:i + batch], targets[i:i + batch]))
              for i in range(0, len(targets), batch)]
    return {key.replace("chamfer_px", "chamfer_mm"):
            np.concatenate([s[key] for s in scores]) * (mm_per_px / k if key == "chamfer_px"
                                                        else 1.0)
            for key in quality.KEYS}


def evaluate(sketch, params, targets, k: int, mm_per_px: float, batch: int = 16,
             progress: Callable[[int, int], None] | None = None) -> dict:
    """Every measure of ``sketch`` (``make_tiled_sketcher``'s for ``K = k``) on ``targets``
    (``(N, 42K, 42K)`` host array): ``per_target`` (``KEYS`` of the tiled sketch and of the
    plain sketch upsampled, ``plain_*``, chamfer in mm on the sheet, strokes, tiles drawn),
    ``summary`` (their means, the seams' pooled rel-L2, tiles drawn on the sheet and pasted,
    and ``s_per_sketch``: the sketching alone, timed after one compiling call) and
    ``sketches`` (the ``Tiled`` of every target, host arrays). ``batch`` targets at a time
    (``measure``). ``progress(sketches, tiles)``,
    if given, is called after each batch with its sketches and the tiles they drew (a
    progress bar's; the sketching is jitted whole, so no finer step is seen)."""
    size = targets.shape[-1] // k
    chunks = [targets[i:i + batch] for i in range(0, len(targets), batch)]
    jax.block_until_ready(sketch(params, chunks[0]))  # compiles (a last, shorter chunk again)
    start = time.perf_counter()
    parts = []
    for chunk in chunks:
        parts.append(jax.device_get(sketch(params, chunk)))
        if progress is not None:
            progress(len(chunk), int(np.sum(parts[-1].tiles_drawn)))
    seconds = time.perf_counter() - start
    tiled = Tiled(*(np.concatenate(field) for field in zip(*parts, strict=True)))
    per_target = {}
    for name, canvases in (("", tiled.canvas), ("plain_", tiled.plain)):
        per_target |= {name + key: values for key, values in
                       measure(canvases, targets, k, mm_per_px, batch).items()}
    per_target["strokes"] = tiled.strokes.astype(np.float64)
    per_target["tiles_drawn"] = tiled.tiles_drawn.astype(np.float64)
    summary = {key: float(np.mean(v)) for key, v in per_target.items()}
    for name, canvases in (("", tiled.canvas), ("pasted_", tiled.pasted)):
        seams = seam_rel_l2(seam_errors(canvases, targets, k, size))
        summary.update({name + key: value for key, value in seams.items()})
    summary["s_per_sketch"] = seconds / len(targets)
    return {"per_target": per_target, "summary": summary, "sketches": tiled}
