"""A GIF of the arm drawing one deployed sketch, rendered offscreen by native MuJoCo.

The rollout (``ddhrl.deploy.rollout``) records the arm's joint angles after every stroke and the pen
tip after every physics substep. Each frame here sets the arm to joint angles interpolated
between two stroke ends (the servo targets ramp the same way), lets the spring pen slide back
where its tip would be below the surface, runs ``mj_forward`` (native MuJoCo: cheap) and
renders the scene (``drawing_camera``). The ink is the recorded tip trace: the pieces
that touched the surface up to that moment, drawn as thin capsules on the paper. Beside it
is the Commander's imaginary canvas after the strokes so far.

``canvases_by_stroke`` needs no OpenGL: the imaginary and real canvases after each stroke,
for showing a sketch stroke by stroke at the canvas's own resolution.

Offscreen OpenGL: MuJoCo picks its backend from ``MUJOCO_GL`` when it is first imported:
``egl`` (a GPU, or Mesa's software EGL on a CPU machine) or ``osmesa`` (needs ``libosmesa6``).
The CLIs set ``MUJOCO_GL=egl`` unless it is set already.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import imageio.v3 as iio
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from PIL import Image

from ddhrl.core import canvas
from ddhrl.deploy.rollout import draw_trace
from ddhrl.stroker import conditions, robot
from ddhrl.stroker.config import StrokerConfig
from ddhrl.stroker.env import load_mj_model

INK_RGBA = np.array([0.05, 0.05, 0.1, 1.0], np.float32)


def drawing_camera(centre) -> mujoco.MjvCamera:
    """A view over the page centred at ``centre`` (world xy) from its far corner: the pen, the
    paper and most of the arm."""
    camera = mujoco.MjvCamera()
    camera.lookat[:] = [centre[0], centre[1] - 0.05, 0.08]
    camera.distance, camera.azimuth, camera.elevation = 0.85, -150.0, -40.0
    return camera


class VideoError(RuntimeError):
    """The video cannot be rendered (no offscreen OpenGL context, bad input)."""


def _open_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as error:  # GL backends raise many types; one line for the user
        backend = os.environ.get("MUJOCO_GL", "unset")
        first = (str(error).strip().splitlines() or [""])[0]
        raise VideoError(
            f"no offscreen OpenGL context (MUJOCO_GL={backend}): {type(error).__name__}: "
            f"{first}; set MUJOCO_GL=egl, or osmesa with libosmesa6 installed"
        ) from error


def check_renderer(config: StrokerConfig) -> None:
    """Raises ``VideoError`` now where this machine cannot render offscreen, so that a command
    asked for a video fails before its work, not after it."""
    with _open_renderer(load_mj_model(config), 16, 16):
        pass


def _pose_pen(model, data, q, joint_ids, pen_id, tip_site, surface: float) -> None:
    """Arm at ``q``; the pen pushed into its case as far as the surface requires."""
    data.qpos[joint_ids] = q
    data.qpos[pen_id] = 0.0
    mujoco.mj_kinematics(model, data)
    depth = surface - data.site_xpos[tip_site][2]
    axis_z = -data.site_xmat[tip_site].reshape(3, 3)[2, 2]  # tip-to-back axis, z component
    if depth > 0 and axis_z > 1e-6:
        data.qpos[pen_id] = depth / axis_z
    mujoco.mj_forward(model, data)  # cameras and lights too, which mj_kinematics leaves out


def _add_ink(scene: mujoco.MjvScene, pieces: np.ndarray, radius: float) -> None:
    """Append the ``(P, 2, 3)`` segments as capsules to ``scene`` (as many as fit)."""
    room = scene.maxgeom - scene.ngeom
    for a, b in pieces[:room]:
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(),
            INK_RGBA,
        )
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, a, b)
        scene.ngeom += 1


def ink_pieces(tip_trace: np.ndarray, tip_contact: np.ndarray, per_stroke: int = 8):
    """``(T, P, 2, 3)`` ink pieces and their ``(T, P)`` touching mask: each stroke's tip trace
    from the previous stroke's end, thinned to about ``per_stroke`` pieces."""
    substeps = tip_contact.shape[1]
    index = np.unique(np.linspace(0, substeps - 1, min(substeps, per_stroke)).round().astype(int))
    points = np.concatenate([np.concatenate([tip_trace[:1, :1], tip_trace[:-1, -1:]]),
                             tip_trace[:, index]], axis=1)
    touch = tip_contact > 0.5
    touching = np.concatenate([np.concatenate([[[False]], touch[:-1, -1:]]), touch[:, index]],
                              axis=1)
    pieces = np.stack([points[:, :-1], points[:, 1:]], axis=2)
    return pieces, touching[:, :-1] & touching[:, 1:]


def _imaginary_panel(pen: np.ndarray, down: np.ndarray, upto: int, size: int, height: int,
                     width: float) -> np.ndarray:
    """The Commander's canvas after ``upto`` strokes as an RGB ``(height, height, 3)`` tile."""
    mask = down * (np.arange(len(down)) < upto)
    ink = canvas.render_segments(
        jnp.asarray(pen[:-1]), jnp.asarray(pen[1:]), jnp.asarray(mask), (size, size), width
    )
    grey = np.round(255 * (1 - np.asarray(ink))).astype(np.uint8)
    tile = Image.fromarray(grey).resize((height, height), Image.Resampling.NEAREST)
    return np.repeat(np.asarray(tile)[..., None], 3, axis=-1)


def render_sketch(
    path: str | Path,
    env_config: StrokerConfig,
    condition: conditions.DrawingCondition,
    joints: np.ndarray,
    tip_trace: np.ndarray,
    tip_contact: np.ndarray,
    executed: np.ndarray,
    pen: np.ndarray,
    pen_down: np.ndarray,
    *,
    pen_width: float = canvas.PEN_WIDTH,
    frames_per_stroke: int = 4,
    height: int = 240,
    width: int = 320,
    fps: int = 20,
    camera: str | None = None,
) -> Path:
    """Write a GIF of one sketch (one target's slices of ``ddhrl.deploy.rollout.Sketches``:
    ``joints (T+1, n)``, ``tip_trace (T, S, 3)``, ``tip_contact (T, S)``, ``executed (T,)``,
    ``pen (T+1, 2)``, ``pen_down (T,)``) to ``path`` and return it. ``pen_width`` is the
    Commander's (its canvas panel; also the ink's unless the condition sets a line width).
    ``camera`` names a camera of the scene (e.g. ``"overview"``); None is ``drawing_camera``."""
    joints, tip_trace, tip_contact = map(np.asarray, (joints, tip_trace, tip_contact))
    executed, pen, pen_down = map(np.asarray, (executed, pen, pen_down))
    strokes, substeps = tip_contact.shape
    arm = env_config.arm
    if joints.shape != (strokes + 1, arm.joint_count) or tip_trace.shape != (strokes, substeps, 3):
        raise VideoError(
            f"inconsistent sketch record: joints {joints.shape}, tip_trace {tip_trace.shape}, "
            f"tip_contact {tip_contact.shape}"
        )
    if frames_per_stroke < 1:
        raise VideoError(f"frames_per_stroke must be >= 1, got {frames_per_stroke}")
    model = load_mj_model(env_config)
    conditions.apply_to_model(model, condition)
    data = mujoco.MjData(model)
    joint_ids = [model.joint(name).qposadr[0] for name in arm.joint_names]
    pen_id = model.joint(arm.pen_joint).qposadr[0]
    tip_site = model.site(arm.tip_site).id
    surface = conditions.surface_z(condition)
    pieces, drawn = ink_pieces(tip_trace, tip_contact)
    size = env_config.canvas_px
    ink_radius = 0.5 * (condition.line_width or pen_width) * env_config.metres_per_px

    view = drawing_camera(arm.drawing_centre) if camera is None else camera
    frames = []
    with _open_renderer(model, height, width) as renderer:
        for t in range(strokes):
            if executed[t] < 0.5:
                break
            for k in range(1, frames_per_stroke + 1):
                f = k / frames_per_stroke
                _pose_pen(model, data, joints[t] + f * (joints[t + 1] - joints[t]), joint_ids,
                          pen_id, tip_site, surface)
                renderer.update_scene(data, view)
                shown = int(round(f * pieces.shape[1]))
                done = pieces[:t][drawn[:t]]
                current = pieces[t, :shown][drawn[t, :shown]]
                ink = np.concatenate([done, current]).astype(np.float64)
                _add_ink(renderer.scene, ink, ink_radius)
                arm = renderer.render()
                panel = _imaginary_panel(pen, pen_down, t + (k == frames_per_stroke), size,
                                         height, pen_width)
                frames.append(np.concatenate([arm, panel], axis=1))
    if not frames:
        raise VideoError("the sketch has no executed stroke to show")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, np.stack(frames), duration=1000 / fps, loop=0)
    return path


def canvases_by_stroke(
    env_config: StrokerConfig,
    tip_trace: np.ndarray,
    tip_contact: np.ndarray,
    executed: np.ndarray,
    pen: np.ndarray,
    pen_down: np.ndarray,
    *,
    line_width: float = canvas.PEN_WIDTH,
    ink: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """``(T, H, W)`` imaginary and real canvases after each stroke of one sketch (the slices
    ``render_sketch`` takes), drawn with the condition's ``line_width`` and ``ink``. The real
    ones ink the tip trace as the rollout does (``rollout.draw_trace``, stroke after stroke),
    so the last is ``Sketches.real``. The imaginary ones draw the Commander's strokes from pen
    to pen: with sync its canvas was inked along the tip the joints imply, which the record
    does not keep, so they come close to ``Sketches.imaginary`` without being it."""
    px = robot.of(env_config).world_to_canvas(jnp.asarray(tip_trace, jnp.float32)[..., :2],
                                              env_config.canvas_px, env_config.metres_per_px)
    canvases = _canvases_by_stroke(
        px, jnp.asarray(tip_contact, jnp.float32),
        jnp.asarray(pen, jnp.float32), jnp.asarray(pen_down * executed, jnp.float32),
        jnp.float32(line_width), jnp.float32(ink),
        size=env_config.canvas_px)
    return tuple(np.asarray(c) for c in canvases)


@functools.partial(jax.jit, static_argnames="size")
def _canvases_by_stroke(px, tip_contact, pen, down, line_width, ink, *, size):
    # px (T, S, 2): the tip trace on the canvas (the arm's drawing area, ``Robot.world_to_canvas``)
    # A stroke's trace starts where the previous one ended; the first starts in the air.
    points = jnp.concatenate([jnp.concatenate([px[:1, :1], px[:-1, -1:]]), px], axis=1)
    touching = jnp.concatenate(
        [jnp.concatenate([jnp.zeros((1, 1)), tip_contact[:-1, -1:]]), tip_contact], axis=1)

    def stroke(drawn, step):
        imaginary, real = drawn
        start, end, down_, trace, touch = step
        imaginary = canvas.draw_segment(imaginary, start, end, down_ * ink, line_width)
        real = draw_trace(real, trace, touch, line_width, ink)
        return (imaginary, real), (imaginary, real)

    blank = jnp.zeros((size, size), jnp.float32)
    _, frames = jax.lax.scan(stroke, (blank, blank), (pen[:-1], pen[1:], down, points, touching))
    return frames
