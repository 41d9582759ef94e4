"""What the studio computes: one target sketched by a shipped pair in native MuJoCo physics.

``Studio`` loads a pair the first time it is asked for and keeps a ``Deployer`` per pair and
refinement, each compiled for a batch of one (``warm`` compiles the first before the server
listens: JAX's compile, not the physics, is what a first sketch would wait for). ``sketch``
returns everything the page shows of one target: the stroke-by-stroke canvases as a GIF, the
metrics ``metrics.json`` would hold, and the files ``python -m ddhrl.cli.export`` writes,
made by the same library functions (a robot program only for an arm whose controller runs
it), or the export's refusal when the replayed motion breaks a limit of the arm. ``video``
renders the arm drawing it (slow on a CPU: seconds a sketch).
"""

from __future__ import annotations

import dataclasses
import io
import tempfile
import threading
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.core import viz
from ddhrl.core.geometry import GEOMETRY
from ddhrl.data import images
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import plot, plotters, policy, rollout, trajectory, video
from ddhrl.stroker import conditions
from ddhrl.stroker.config import StrokerTrainConfig

SHIPPED = policy.PRETRAINED.parent
"""Where the shipped pairs lie (``checkpoints/``)."""


class Export(NamedTuple):
    """A download: its file name, media type, and the writer of its text."""

    filename: str
    media_type: str
    write: Callable[[trajectory.Trajectory], str]


def sheet_plot(path: trajectory.Trajectory) -> plot.Plot:
    """The Commander's strokes as a plot of the arm's sheet at 1:1, ordered by vpype, timed for
    the generic plotter (``ddhrl.cli.export``'s defaults)."""
    return plot.plan(trajectory.strokes_mm(path, "commander"), plot.SHEET, plotters.GENERIC)


EXPORTS: dict[str, Export] = {
    "svg": Export("sketch.svg", "image/svg+xml", lambda path: plot.to_svg(sheet_plot(path))),
    "gcode": Export("sketch.gcode", "text/plain", lambda path: plot.to_gcode(sheet_plot(path))),
    "urscript": Export("sketch.script", "text/plain", trajectory.to_urscript),
    "trajectory": Export("sketch.json", "application/json", trajectory.to_json),
    "csv": Export("sketch.csv", "text/csv", trajectory.to_csv),
}
"""The export's formats the page offers, in its order (``ddhrl.cli.export``'s writers, at its
defaults; the arm's program in the Commander's order, as ``--keep-order`` writes it)."""

PROGRAMS = ("urscript",)
"""The formats of ``EXPORTS`` that are a controller's program: written only for an arm that runs
them (``arms.Arm.programs``; the export refuses them for any other)."""

METRICS = (
    ("rel_l2_imaginary", "rel-L2, imaginary canvas"),
    ("rel_l2_real", "rel-L2, real canvas"),
    ("chamfer_px_real", "chamfer distance, real (px)"),
    ("pos_error_mm", "Stroker tip error (mm)"),
    ("drift_mm", "imaginary pen to real tip (mm)"),
    ("strokes_executed", "strokes drawn"),
    ("stopped", "protective stop"),
)
"""(key, label) of the ``metrics.json`` entries the page's table shows (the download has all)."""


def shipped_pairs(root: Path = SHIPPED) -> dict[str, Path]:
    """Name -> folder of every pair under ``root`` (a folder with ``commander/`` and
    ``stroker/``), ``pretrained`` first: the only pairs a page may name."""
    found = sorted(p for p in root.iterdir()
                   if (p / policy.COMMANDER).is_dir() and (p / policy.STROKER).is_dir())
    return {p.name: p for p in sorted(found, key=lambda p: p.name != "pretrained")}


class Request(NamedTuple):
    """One sketch as the page asks for it, every choice already checked."""

    pair: str
    condition: str
    sync: bool
    refine: int  # Adam steps refining the plan; 0: none
    target: np.ndarray  # (H, W) ink in [0, 1]


@dataclasses.dataclass(frozen=True, eq=False)
class Sketch:
    """What one request gave: ``frames`` (GIF bytes: target | imaginary | real after each
    stroke, the last frame the rollout's own canvases), ``metrics`` (``Result.metrics``),
    ``files`` (format -> text, empty when ``refused``), ``refused`` (the export's lines for
    each limit broken), ``seconds`` (the rollout, compile excluded), and what ``video`` needs."""

    frames: bytes
    metrics: dict[str, Any]
    files: dict[str, str]
    refused: tuple[str, ...]
    seconds: float
    result: deploy.Result
    deployer: deploy.Deployer
    condition: str


def load_target(raw: bytes, size: int, max_pixels: int) -> np.ndarray:
    """An uploaded PNG or JPEG (bytes) -> ``(size, size)`` ink, as ``ddhrl.data`` reads an
    image file (``DataError`` for anything else, too many pixels, or a blank page)."""
    ink = images.read_image(io.BytesIO(raw), size, max_pixels=max_pixels, name="the upload")
    if images.is_blank(ink[None])[0]:
        raise data.DataError("the drawing is empty: draw or upload something with ink on it")
    return ink


class Studio:
    """The shipped pairs (``pairs``: name -> folder), deployed on demand. ``strokes`` shortens
    every sketch (tests); ``log`` gets one line per event worth a line on the server."""

    def __init__(self, pairs: Mapping[str, Path], *, strokes: int | None = None,
                 log: Callable[[str], None] = print):
        if not pairs:
            raise ValueError("the studio needs at least one pair")
        self.pairs = dict(pairs)
        self._strokes = strokes
        self._log = log
        self._loaded: dict[str, policy.Pair] = {}
        self._deployers: dict[tuple, deploy.Deployer] = {}
        self._sketched: set[tuple] = set()  # deployers compiled by a sketch
        self._lock = threading.Lock()  # one compile at a time, whoever asks

    size = GEOMETRY.canvas_px
    """The canvas side of every pair (``load_pair`` refuses a pair on another geometry)."""

    def arm(self, name: str) -> str | None:
        """The arm pair ``name``'s Stroker drives (``arms.Arm.title``), read from its config
        without loading it; None where the config cannot be read (its sketch will say why)."""
        try:
            config = policy.read_config(self.pairs[name] / policy.STROKER, StrokerTrainConfig,
                                        policy.STROKER)
            return config.env.arm.title
        except (policy.CheckpointError, ValueError):
            return None

    def _pair(self, name: str) -> policy.Pair:
        if name not in self._loaded:
            start = time.perf_counter()
            self._loaded[name] = policy.load_pair(self.pairs[name])
            self._log(f"loaded pair {name} in {time.perf_counter() - start:.1f} s")
        return self._loaded[name]

    def deployer(self, pair: str, refine_steps: int = 0, condition: str = "sim"
                 ) -> deploy.Deployer:
        """The pair's deployer; with refinement, inking as its arm does under ``condition``
        (``with_ink_timing``, measured with the plain deployer: one deployer per condition)."""
        with self._lock:
            return self._deployer(pair, refine_steps, condition)

    @staticmethod
    def _key(pair: str, refine_steps: int, condition: str) -> tuple:
        return pair, refine_steps, condition if refine_steps else None

    def compiled(self, request: Request) -> bool:
        """Whether ``request``'s deployer has sketched already (else its sketch compiles it
        first: seconds for a pair, tens of seconds for a refinement, on a CPU)."""
        return self._key(request.pair, request.refine, request.condition) in self._sketched

    def _deployer(self, pair: str, refine_steps: int, condition: str) -> deploy.Deployer:
        key = self._key(pair, refine_steps, condition)
        if key not in self._deployers:
            config = rollout.RolloutConfig(sim="mujoco", strokes=self._strokes)
            if refine_steps:
                config = deploy.with_ink_timing(
                    self._pair(pair), dataclasses.replace(
                        config, refine=refine.RefineConfig(steps=refine_steps)),
                    condition, plain=self._deployer(pair, 0, condition), batch=1)
            self._deployers[key] = deploy.Deployer(self._pair(pair), config)
            self._log(f"composed pair {pair}, refinement {refine_steps} steps"
                      + (f" under {condition}" if refine_steps else "")
                      + ": its first sketch compiles it")
        return self._deployers[key]

    def warm(self, pair: str) -> float:
        """Sketch a builtin target with ``pair``: every jitted piece of a sketch (rollout,
        metrics, export check, stroke canvases) compiled for one target. Returns seconds."""
        start = time.perf_counter()
        target = data.load("builtin:test", size=self.size, limit=1).images[0]
        self.sketch(Request(pair, "sim", True, 0, target))
        return time.perf_counter() - start

    def sketch(self, request: Request) -> Sketch:
        """Deploy ``request``'s target and make what the page shows and downloads."""
        deployer = self.deployer(request.pair, request.refine, request.condition)
        start = time.perf_counter()
        result = deployer.evaluate(request.target[None], condition=request.condition,
                                   sync=request.sync, batch=1)
        seconds = time.perf_counter() - start
        self._sketched.add(self._key(request.pair, request.refine, request.condition))
        env = deployer.deployment.stroker_env
        setting = deployer.deployment.setting(conditions.get(request.condition), request.sync)
        path = trajectory.from_sketches(result.sketches, 0, env)
        scene = {k: np.asarray(v) for k, v in setting.scene.items()}
        breaches = trajectory.violations(path, trajectory.replay(path, env, scene))
        runs = env.config.arm.programs
        files = {} if breaches else {name: export.write(path) for name, export in EXPORTS.items()
                                     if name not in PROGRAMS or name in runs}
        return Sketch(frames=stroke_frames(result, env.config, setting), metrics=result.metrics,
                      files=files, refused=tuple(str(b) for b in breaches), seconds=seconds,
                      result=result, deployer=deployer, condition=request.condition)

    def video(self, sketch: Sketch) -> bytes:
        """The GIF of the arm drawing ``sketch`` (``Deployer.video``, a frame a stroke; raises
        ``video.VideoError`` where MuJoCo cannot render offscreen)."""
        with tempfile.TemporaryDirectory(prefix="ddhrl-studio-") as folder:
            path = Path(folder) / "video.gif"
            sketch.deployer.video(sketch.result, path, sketch.condition, frames_per_stroke=1,
                                  fps=10)
            return path.read_bytes()


def stroke_frames(result: deploy.Result, env_config, setting: rollout.Setting, scale: int = 5,
                  frame_ms: int = 80) -> bytes:
    """A GIF, played once, of target | imaginary | real after each executed stroke of the
    first sketch of ``result`` (``video.canvases_by_stroke``); its last frame shows the
    rollout's own canvases."""
    one = jax.tree.map(lambda x: np.asarray(x[0]), result.sketches)
    imaginary, real = video.canvases_by_stroke(
        env_config, one.tip_trace, one.tip_contact, one.executed, one.pen, one.pen_down,
        line_width=float(setting.line_width), ink=float(setting.ink))
    drawn = int(one.executed.sum())
    imaginary = np.concatenate([imaginary[:drawn - 1], one.imaginary[None]])
    real = np.concatenate([real[:drawn - 1], one.real[None]])
    target = result.targets[0]
    frames = [viz.grid_image(np.stack([target, imaginary[t], real[t]])[None], scale=scale,
                             labels=["target", f"imaginary, stroke {t + 1}", "real"])
              for t in range(drawn)]
    out = io.BytesIO()
    # No loop count: browsers play it once and keep the last frame, the finished sketch.
    frames[0].save(out, format="GIF", save_all=True, append_images=frames[1:],
                   duration=frame_ms)
    return out.getvalue()


def shown_metrics(metrics: Mapping[str, Any]) -> list[tuple[str, float | None]]:
    """(label, value) of the ``METRICS`` the page's table shows; a non-finite value is None."""
    return [(label, _finite(metrics.get(key))) for key, label in METRICS]


def finite_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """``metrics`` as JSON can hold them (``metrics.json``'s convention: non-finite -> null)."""
    return {key: _finite(value) for key, value in metrics.items()}


def _finite(value):
    return None if isinstance(value, float) and not np.isfinite(value) else value
