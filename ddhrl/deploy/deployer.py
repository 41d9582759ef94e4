"""Deploy a trained Commander + Stroker on target drawings and measure it (paper §III-E, §IV-B).

The library behind ``python -m ddhrl.eval``, the demo, ``experiments/paper/figures.py`` and the
notebook::

    from ddhrl import data
    from ddhrl.deploy import deployer as deploy
    from ddhrl.deploy import policy, rollout
    deployer = deploy.Deployer(policy.load_pair("pretrained"), rollout.RolloutConfig())
    result = deployer.evaluate(data.load("builtin:test", limit=8), condition="sim", sync=True)
    result.metrics["rel_l2_real"], result.sketches.real   # numbers and (N, 42, 42) canvases
    deploy.save(result, "runs/eval/mine")                  # metrics.json, per_target.csv, PNGs

A ``Deployer`` composes the pair once (``ddhrl.deploy.rollout.make_rollout``) and compiles its
rollout once per batch shape; the drawing condition and sync are arguments of the compiled rollout,
so one deployer evaluates every condition, with and without sync, without compiling again.

``Result.metrics``: ``n_targets``; ``l2_blank``, ``l2_imaginary``, ``l2_real`` (mean L2 to the
target of the blank, imaginary and real canvases); ``rel_l2_imaginary``, ``rel_l2_real`` (mean
of L2 / L2 of the blank canvas), ``rel_l2_gap`` (rel_l2_real / rel_l2_imaginary - 1) and
``l2_real_vs_imaginary``; the pixel-forgiving ``rel_l2_blur_*`` and ``chamfer_px_*`` of both
canvases (``ddhrl.core.quality``); the Stroker's ``pos_error_mm``, ``angle_error_deg``,
``euler_error_deg`` and ``drift_mm`` (Commander's pen to the real tip) averaged over executed
strokes; ``strokes_executed`` and ``stopped`` (fraction of sketches ended early by a protective
stop: the first unsafe stroke halts the arm, unless the rollout keeps going), and
``stopped_by_<cause>`` (``STOP_CAUSES``); ``sync``, ``condition``, ``sketches_per_s`` (compile
excluded), ``device`` and the rollout's settings.

``tiled_lines`` is a tiled sketch's plan (``ddhrl.commander.tiles``) as polylines in sheet mm;
``draw_lines`` has the arm draw any such polylines open loop, tracked from the synced pen
(``rollout.Deployment.track``): how ``ddhrl.export --tiles`` puts a tiled sketch on the arm.
``draw_tiled`` does so for a batch of tiled sketches and renders what the pen left at the
tiles' resolution (``trace_canvas``): how ``ddhrl.eval --tiles K --sim mujoco`` measures them.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image

from ddhrl import data
from ddhrl.commander import tiles
from ddhrl.commander.env import check_targets
from ddhrl.core import outputs, quality, viz
from ddhrl.core.quality import l2_distance
from ddhrl.data import Drawings
from ddhrl.deploy import plot, rollout
from ddhrl.deploy.policy import Pair, Policy
from ddhrl.deploy.video import render_sketch
from ddhrl.stroker import conditions
from ddhrl.stroker.config import integrator_name

GRID_TARGETS = 16
ROWS = ("target", "imaginary", "real")
STROKE_ERRORS = {
    "pos_error_mm": "tip_error_mm",
    "angle_error_deg": "angle_error_deg",
    "euler_error_deg": "euler_error_deg",
    "drift_mm": "drift_mm",
}
"""metrics name -> ``Sketches.errors`` key of the per-stroke means."""
STOP_CAUSES = ("joint_limit", "pen_travel", "clearance", "nonfinite")
"""``StrokerEnv``'s unsafe checks, what a real arm's safety system would stop for: a joint past
its limit; the pen pushed past its spring's travel (the case then hits the paper: a contact
force the spring no longer absorbs); a link or the tool (the UR5e's gripper fingertips) below
its clearance over the table; a non-finite state. A stroke may fail several."""


def device_name() -> str:
    device = jax.devices()[0]
    return f"{device.platform}:{device.device_kind}"


@dataclasses.dataclass(frozen=True, eq=False)
class Result:
    """One evaluation: the targets, the sketches (host arrays), and their measures."""

    targets: np.ndarray  # (N, H, W)
    labels: np.ndarray | None  # (N,) where the targets have labels
    sketches: rollout.Sketches
    per_target: dict[str, np.ndarray]  # (N,) each
    metrics: dict[str, Any]

    def grid(self, n: int = GRID_TARGETS) -> Image.Image:
        """Rows target | imaginary | real of the first ``n`` targets (``sketches.png``)."""
        n = min(n, len(self.targets))
        shown = None if self.labels is None else [str(x) for x in self.labels[:n]]
        return viz.grid_image(self._tiles()[:, :n], row_labels=list(ROWS),
                              labels=None if shown is None else [*shown, *[""] * (2 * n)])

    def _tiles(self) -> np.ndarray:
        return np.stack([self.targets, np.asarray(self.sketches.imaginary),
                         np.asarray(self.sketches.real)])


class Deployer:
    """A Commander/Stroker pair composed for deployment under ``config``."""

    def __init__(self, pair: Pair, config: rollout.RolloutConfig | None = None):
        self.commander, self.stroker = pair
        self.deployment = rollout.make_rollout(self.commander, self.stroker, config)
        self._compiled: dict[tuple, Any] = {}

    @property
    def config(self) -> rollout.RolloutConfig:
        return self.deployment.config

    def _params(self):
        return self.commander.actor_params, self.stroker.actor_params

    def _compile(self, chunk: jax.Array, setting: rollout.Setting):
        if chunk.shape in self._compiled:
            return self._compiled[chunk.shape]
        if self.config.sim == "mujoco":  # a host loop: one stroke compiles its pieces
            jax.block_until_ready(self.deployment.run(*self._params(), chunk, setting,
                                                      strokes_=1))
            self._compiled[chunk.shape] = self.deployment.run
        else:
            self._compiled[chunk.shape] = self.deployment.run.lower(
                *self._params(), chunk, setting).compile()
        return self._compiled[chunk.shape]

    def sketch(self, targets: np.ndarray, setting: rollout.Setting,
               batch: int = 256) -> tuple[rollout.Sketches, float]:
        """All ``targets`` in batches of ``batch`` (the last one padded, so one compile serves
        all); the concatenated sketches (host arrays) and the seconds spent running (compile
        excluded)."""
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        n = len(targets)
        batch = min(batch, n)
        padded = np.concatenate([targets, np.repeat(targets[-1:], -n % batch, axis=0)])
        chunks = jnp.asarray(padded).reshape(-1, batch, *targets.shape[1:])
        compiled = self._compile(chunks[0], setting)
        start = time.perf_counter()
        outs = [jax.device_get(compiled(*self._params(), chunk, setting)) for chunk in chunks]
        seconds = time.perf_counter() - start
        return jax.tree.map(lambda *xs: np.concatenate(xs)[:n], *outs), seconds

    def evaluate(self, targets: Drawings | np.ndarray, *,
                 condition: str | conditions.DrawingCondition = "sim", sync: bool = True,
                 batch: int = 256) -> Result:
        """Sketch every target (``Drawings``, or ``(N, H, W)`` ink in [0, 1]) under the drawing
        condition named ``condition`` (``ddhrl.stroker.conditions``; or a ``DrawingCondition``
        itself, reported by its description), with or without sync. With
        refinement ``per_target`` and ``metrics`` also have ``refined``: 1 for (the share of)
        sketches whose refined candidate the rollout kept (``rollout.choose_sketch``)."""
        labels = targets.labels if isinstance(targets, Drawings) else None
        images = targets.images if isinstance(targets, Drawings) else targets
        images = check_targets(images, self.deployment.commander_env.config.size)
        drawing = conditions.get(condition) if isinstance(condition, str) else condition
        setting = self.deployment.setting(drawing, sync)
        sketches, seconds = self.sketch(images, setting, batch)
        per_target = per_target_metrics(images, sketches)
        if "refined" in sketches.errors:
            per_target["refined"] = np.asarray(sketches.errors["refined"])[:, 0]
        config = self.config
        metrics = {
            "n_targets": len(images),
            **summarise(per_target, np.asarray(sketches.executed)),
            "sync": sync,
            "condition": condition if isinstance(condition, str) else condition.description,
            "sim": config.sim,
            "protective_stop": config.stop_on_unsafe,
            "refine_steps": config.refine.steps if config.refine else 0,
            "refine_landing": config.refine.landing if config.refine else None,
            "refine_lifting": config.refine.lifting if config.refine else None,
            "strokes": int(sketches.executed.shape[1]),
            "substeps": int(sketches.tip_contact.shape[-1]),
            "timestep": float(self.deployment.stroker_env.mj_model.opt.timestep)
            if config.sim != "kinematic" else None,
            "integrator": integrator_name(self.deployment.stroker_env.mj_model)
            if config.sim != "kinematic" else None,
            "solver_loop": self.deployment.stroker_env.config.physics.solver_loop
            if config.sim == "mjx" else None,
            "sketches_per_s": len(images) / seconds,
            "device": device_name(),
        }
        return Result(images, labels, sketches, per_target, metrics)

    def video(self, result: Result, path: str | Path, condition: str = "sim",
              index: int = 0, **options) -> Path:
        """A GIF of the arm drawing target ``index`` of ``result`` (``ddhrl.deploy.video``; raises
        ``VideoError`` where MuJoCo cannot render offscreen); ``options`` are
        ``render_sketch``'s (``frames_per_stroke``, ``height``, ``width``, ``fps``, ``camera``)."""
        one = jax.tree.map(lambda x: x[index], result.sketches)
        return render_sketch(
            path, self.deployment.stroker_env.config, conditions.get(condition), one.joints,
            one.tip_trace, one.tip_contact, one.executed, one.pen, one.pen_down,
            pen_width=self.commander.config.env.pen_width, **options,
        )


def tiled_lines(commander: Policy, target: np.ndarray, k: int,
                progress: Callable[[int, int], None] | None = None,
                seams: str = tiles.DEFAULT_SEAMS) -> tuple[list[np.ndarray], int, int]:
    """``(polylines in sheet mm, pen-down strokes, tiles drawn)`` of the tiled sketch of
    ``target`` (``(1, 42K, 42K)``; ``ddhrl.commander.tiles``, the policy's episodes on the
    imaginary canvas, with or without the seam pass, ``seams``): ``plan_lines``.
    ``progress(sketches, tiles_drawn)`` is called once it is drawn."""
    cfg = commander.config.env
    sketch = tiles.make_tiled_sketcher(tiles.sketch_env(cfg), commander.networks.actor, k,
                                       seams=seams)
    tiled = jax.device_get(sketch(commander.actor_params, target))
    if progress is not None:
        progress(1, int(tiled.tiles_drawn[0]))
    lines = plan_lines(tiled, 0, k, cfg.geometry.metres_per_px * 1000)
    return lines, int(tiled.strokes[0]), int(tiled.tiles_drawn[0])


def plan_lines(tiled: tiles.Tiled, index: int, k: int, mm_per_px: float) -> list[np.ndarray]:
    """Sketch ``index`` of ``tiled`` as polylines in sheet mm: every episode's pen-down runs,
    the coarse pass's first, then the tiles' in row-major order, then the seam pass's."""
    return [line for starts, ends, down in tiles.plan_mm(tiled, index, k, mm_per_px)
            for line in plot.pen_down_lines(starts, ends, down)]


def in_plot_order(lines: list[np.ndarray]) -> list[np.ndarray]:
    """``lines`` in vpype's order from the Commander's start pen at the sheet's centre, as
    ``ddhrl.export`` sends them to a plotter or the arm (``plot.order``)."""
    return [lines[i] for i in plot.order(lines, np.full(2, plot.SHEET_MM / 2))]


def trace_canvas(sketches: rollout.Sketches, index: int, deployment: rollout.Deployment,
                 condition: conditions.DrawingCondition, size: int) -> np.ndarray:
    """``(size, size)``: the ink sketch ``index``'s pen left on the sheet, rendered at ``size``
    px (a tiled sketch's ``42K``) from its recorded tip trace as the rollout renders its real
    canvas at 42 px: each executed stroke's polyline from the previous stroke's end, inked where
    both ends of a piece touch the condition's surface, with the condition's line width in
    these pixels (the tiles' pen, ``K`` times thinner on the sheet than the plain sketch's)."""
    s_cfg = deployment.stroker_env.config
    arm = deployment.stroker_env.robot
    trace = jnp.asarray(sketches.tip_trace[index])  # (T, S, 3)
    starts = jnp.concatenate([trace[:1, 0], trace[:-1, -1]])
    points = jnp.concatenate([starts[:, None], trace], axis=1)
    touching = rollout.trace_contact(points, conditions.surface_z(condition),
                                     s_cfg.contact_tolerance)
    touching = touching * jnp.asarray(sketches.executed[index])[:, None]
    px = arm.world_to_canvas(points[..., :2], size, s_cfg.metres_per_px * s_cfg.canvas_px / size)
    width = condition.line_width or deployment.commander_env.config.pen_width
    return np.asarray(_ink_strokes(px, touching, jnp.float32(width),
                                   jnp.float32(condition.ink), size))


@functools.partial(jax.jit, static_argnums=4)
def _ink_strokes(px, touching, width, ink, size):
    def stroke(canvas_, piece):
        return rollout.draw_trace(canvas_, *piece, width, ink), None

    canvas_, _ = jax.lax.scan(stroke, jnp.zeros((size, size), jnp.float32), (px, touching))
    return canvas_


def draw_tiled(deployment: rollout.Deployment, commander: Policy, stroker: Policy,
               tiled: tiles.Tiled, targets: np.ndarray, k: int,
               condition: conditions.DrawingCondition = conditions.CONDITIONS["sim"],
               progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """The arm draws every tiled sketch of ``tiled`` (``tiles.evaluate``'s, of ``targets``
    ``(N, 42K, 42K)``) on the sheet in ``condition``, its lines in plot order, each stroke
    tracked from the synced pen (``draw_lines``): ``{"real": (N, 42K, 42K) trace_canvas,
    "stopped": (N,) 1 where a protective stop ended it, "strokes_executed": (N,),
    "real_rel_l2", "real_rel_l2_blur", "real_chamfer_mm": (N,)}``, the last three what the
    pen left measured against the target as the imaginary canvas is (``tiles.measure``).
    ``progress(1)`` after each sketch."""
    cfg = commander.config.env
    mm_per_px = cfg.geometry.metres_per_px * 1000
    real, stopped, executed = [], [], []
    for i, target in enumerate(targets):
        lines = in_plot_order(plan_lines(tiled, i, k, mm_per_px))
        if not lines:  # nothing to draw: a blank sheet, as the plan is
            real.append(np.zeros_like(target))
            stopped.append(0.0)
            executed.append(0.0)
        else:
            sketches = draw_lines(deployment, commander, stroker, lines,
                                  np.asarray(tiles.downsample(target[None], k)), condition)
            real.append(trace_canvas(sketches, 0, deployment, condition, target.shape[-1]))
            done = np.asarray(sketches.executed[0])
            stopped.append(float(done.min() < 0.5))
            executed.append(float(done.sum()))
        if progress is not None:
            progress(1)
    real = np.stack(real)
    return {"real": real, "stopped": np.asarray(stopped),
            "strokes_executed": np.asarray(executed),
            **{"real_" + key: values
               for key, values in tiles.measure(real, targets, k, mm_per_px).items()}}


def draw_lines(deployment: rollout.Deployment, commander: Policy, stroker: Policy,
               lines_mm, target: np.ndarray,
               condition: conditions.DrawingCondition = conditions.CONDITIONS["sim"],
               sync: bool = True) -> rollout.Sketches:
    """The arm draws polylines given in sheet mm (a tiled sketch's, ``tiled_lines``), in their
    order, open loop on the plan: each stroke's goal is the offset from the synced pen to the
    plan's next end point (``rollout.tracking_plan``, ``Deployment.track``), in the
    deployment's physics; a stroke is as long as the plan's segment, at most the stroke
    square, so a tile's are ``K`` times shorter than the plain sketch's, each in one control
    period as every stroke. ``target`` ``(1, 42, 42)``: what the sketch's rel-L2s are
    measured against."""
    cfg = deployment.commander_env.config
    to_px = 1.0 / (1000.0 * cfg.geometry.metres_per_px)
    ends, downs = rollout.tracking_plan([np.asarray(line) * to_px for line in lines_mm],
                                        np.full(2, 0.5 * cfg.size), cfg.half_size)
    if not len(downs):
        raise ValueError("the plan has no line to draw")
    setting = deployment.setting(condition, sync)
    return jax.device_get(deployment.track(
        commander.actor_params, stroker.actor_params,
        jnp.asarray(check_targets(target, cfg.size)), jnp.asarray(ends[None]),
        jnp.asarray(downs[None]), setting))


def with_ink_timing(pair: Pair, config: rollout.RolloutConfig, condition: str = "sim",
                    limit: int = 16, plain: Deployer | None = None,
                    batch: int | None = None) -> rollout.RolloutConfig:
    """``config`` with its refinement inking strokes as this pair's arm does
    (``rollout.ink_timing``): measured on the pair deployed without refinement, with sync,
    under ``condition``, on ``limit`` builtin test targets (not the evaluation's own), in
    batches of ``batch`` (default: all at once). ``plain`` is that deployment where the caller
    has one compiled already (for ``batch``): otherwise one is made here, and compiled."""
    if config.refine is None:
        raise ValueError("with_ink_timing: config has no refinement")
    plain = plain or Deployer(pair, dataclasses.replace(config, refine=None))
    if plain.config.refine is not None:
        raise ValueError("with_ink_timing: the plain deployer refines")
    targets = data.load("builtin:test", size=plain.deployment.commander_env.config.size,
                        limit=limit).images
    setting = plain.deployment.setting(conditions.get(condition), True)
    sketches, _ = plain.sketch(targets, setting, batch=batch or limit)
    landing, lifting = rollout.ink_timing(sketches, plain.deployment.stroker_env.config)
    return dataclasses.replace(config, refine=dataclasses.replace(
        config.refine, landing=landing, lifting=lifting))


def per_target_metrics(targets: np.ndarray, sketches: rollout.Sketches) -> dict[str, np.ndarray]:
    """``(N,)`` arrays: L2s, rel-L2s, the pixel-forgiving measures, the means of the per-stroke
    errors over executed strokes (the first stroke always executes), and the stops."""
    executed = np.asarray(sketches.executed)
    counts = executed.sum(axis=1)

    def stroke_mean(values):
        return (np.asarray(values) * executed).sum(axis=1) / counts

    errors = sketches.errors
    # rel-L2 of both canvases comes with the sketches; the other measures are computed here.
    scores = {side: quality.sketch_quality(jnp.asarray(canvas), targets)
              for side, canvas in (("imaginary", sketches.imaginary), ("real", sketches.real))}
    return {
        "l2_blank": np.asarray(l2_distance(jnp.zeros_like(targets), targets)),
        "l2_imaginary": np.asarray(l2_distance(sketches.imaginary, targets)),
        "l2_real": np.asarray(l2_distance(sketches.real, targets)),
        "l2_real_vs_imaginary": np.asarray(l2_distance(sketches.real, sketches.imaginary)),
        "rel_l2_imaginary": np.asarray(sketches.rel_l2_imaginary),
        "rel_l2_real": np.asarray(sketches.rel_l2_real),
        **{f"{key}_{side}": np.asarray(scores[side][key])
           for side in scores for key in ("rel_l2_blur", "chamfer_px")},
        **{name: stroke_mean(errors[key]) for name, key in STROKE_ERRORS.items()},
        "strokes_executed": counts,
        "stopped": (executed[:, -1] < 0.5).astype(np.float64),
        **{f"stopped_by_{cause}": stopped_by(sketches, cause) for cause in STOP_CAUSES},
    }


def stopped_by(sketches: rollout.Sketches, cause: str) -> np.ndarray:
    """1.0 for the sketches whose last executed stroke was unsafe for ``cause``."""
    executed = np.asarray(sketches.executed)
    last = np.maximum(executed.sum(axis=1).astype(int) - 1, 0)
    flags = np.asarray(sketches.errors[f"unsafe/{cause}"])[np.arange(len(last)), last]
    return ((executed[:, -1] < 0.5) & (flags > 0.5)).astype(np.float64)


def summarise(per_target: dict[str, np.ndarray], executed: np.ndarray) -> dict[str, float]:
    """Means over targets, except the stroke errors: means over all executed strokes."""
    strokes = executed.sum(axis=1)
    out = {
        key: float(np.average(values, weights=strokes if key in STROKE_ERRORS else None))
        for key, values in per_target.items()
    }
    out["rel_l2_gap"] = out["rel_l2_real"] / out["rel_l2_imaginary"] - 1.0
    return out


def check_out(out: str | Path) -> Path:
    """``out`` resolved and checked before anything is computed
    (``ddhrl.core.outputs.destination``): a folder ``save`` may replace as a whole, i.e. absent,
    empty, or an earlier evaluation's (it holds ``metrics.json``), in a writable place."""
    out = outputs.destination(out)
    if out.exists() and not out.is_dir():
        raise outputs.OutputError(f"{out} is a file, not a directory")
    if out.is_dir() and any(out.iterdir()) and not (out / "metrics.json").is_file():
        raise outputs.OutputError(f"{out} holds files that are not an evaluation's; choose an "
                                  "empty or new directory")
    return out


def save(result: Result, out: str | Path, extra: dict[str, Any] | None = None,
         render: Callable[[Path], Any] | None = None) -> Path:
    """Write ``out/metrics.json`` (``result.metrics`` and ``extra``; a non-finite number as
    null), ``per_target.csv``, ``sketches.png`` and ``targets/NNNN.png`` (target | imaginary |
    real of each target), then ``render(folder)`` for more files (a video) into the same folder.
    All of it is staged and published at once (``ddhrl.core.outputs.staged_folder``): ``out`` is
    replaced whole when it holds an earlier evaluation (no stale file survives), and a failure
    or an interrupt at any point leaves it as it was; any other non-empty folder is refused."""
    out = check_out(out)
    metrics = {key: _finite_or_null(value) for key, value in
               {**result.metrics, **(extra or {})}.items()}
    try:
        with outputs.staged_folder(out) as staging:
            (staging / "metrics.json").write_text(json.dumps(metrics, indent=2,
                                                             allow_nan=False))
            _write_per_target(staging / "per_target.csv", result.per_target, result.labels)
            result.grid().save(staging / "sketches.png")
            tiles = result._tiles()
            for i in range(len(result.targets)):
                viz.save_grid(tiles[:, i][None], staging / "targets" / f"{i:04d}.png",
                              labels=list(ROWS))
            if render is not None:
                render(staging)
    except OSError as error:
        raise outputs.OutputError(f"cannot write {out}: {error.strerror or error}; it is as "
                                  "it was") from None
    return out


TILED_ROWS = ("target", "plain", "tiled")
"""``save_tiled``'s picture rows: the target at 42K px, the 42 px sketch upsampled, the tiled."""


def save_tiled(evaluation: dict, targets: np.ndarray, out: str | Path,
               extra: dict[str, Any] | None = None,
               render: Callable[[Path], Any] | None = None,
               real: np.ndarray | None = None) -> Path:
    """Write a tiled evaluation (``ddhrl.commander.tiles.evaluate``'s) as ``save`` writes a
    deployment's, staged and published at once: ``metrics.json`` (its summary, ``device`` and
    ``extra``), ``per_target.csv``, ``sketches.png`` (rows ``TILED_ROWS``, and ``real``, what
    the arm drew, where given: ``draw_tiled``'s; the first 16 targets) and
    ``targets/NNNN.png``, then ``render(folder)`` for more files (the pictures of an image
    target's preprocessing)."""
    out = check_out(out)
    metrics = {key: _finite_or_null(value) for key, value in
               {**evaluation["summary"], "n_targets": len(targets), "device": device_name(),
                **(extra or {})}.items()}
    sketches = evaluation["sketches"]
    labels = [*TILED_ROWS, *(["real"] if real is not None else [])]
    rows = np.stack([targets, sketches.plain, sketches.canvas,
                     *([real] if real is not None else [])])
    scale = max(1, 4 * 42 // targets.shape[-1])  # the picture of a tile stays 168 px
    try:
        with outputs.staged_folder(out) as staging:
            (staging / "metrics.json").write_text(json.dumps(metrics, indent=2,
                                                             allow_nan=False))
            _write_per_target(staging / "per_target.csv", evaluation["per_target"], None)
            viz.save_grid(rows[:, :16], staging / "sketches.png", scale=scale,
                          row_labels=labels)
            for i in range(len(targets)):
                viz.save_grid(rows[:, i][None], staging / "targets" / f"{i:04d}.png",
                              scale=scale, labels=labels)
            if render is not None:
                render(staging)
    except OSError as error:
        raise outputs.OutputError(f"cannot write {out}: {error.strerror or error}; it is as "
                                  "it was") from None
    return out


def _finite_or_null(value: Any) -> Any:
    """Strict JSON has no NaN or infinity: such a measure (nothing to measure) is null."""
    if isinstance(value, float | np.floating) and not np.isfinite(value):
        return None
    return value


def _write_per_target(path: Path, per_target: dict[str, np.ndarray], labels) -> None:
    keys = list(per_target)
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["index", "label", *keys])
        for i in range(len(per_target[keys[0]])):
            label = "" if labels is None else str(labels[i])
            writer.writerow([i, label, *(f"{float(per_target[k][i]):.6g}" for k in keys)])
