"""Export one deployed sketch for a real UR5e, a pen plotter or a page, checked first.

    python -m ddhrl.export --ckpt DIR --targets SPEC [--index I] --format FORMAT --out FILE
        [--robot ur5e|panda] [--source commander|robot] [--condition NAME]
        [--canvas-origin X,Y,Z] [PLOT OPTIONS] [IMAGE OPTIONS]
    python -m ddhrl.export --ckpt DIR --targets SPEC [--index I] --tiles K --format FORMAT
        --out FILE [--robot ur5e|panda] [--condition NAME] [--canvas-origin X,Y,Z]
        [PLOT OPTIONS] [IMAGE OPTIONS]
    PLOT OPTIONS: [--paper SIZE [--margin MM] [--orientation portrait|landscape]]
        [--plotter NAME] [--merge-tolerance MM] [--keep-order] [--pen-up CMD] [--pen-down CMD]
        [--hpgl-device NAME]
    IMAGE OPTIONS: [--contrast P] [--edges [--edge-sigma PX] [--edge-thresholds LOW,HIGH]]
        [--invert auto|yes|no]

(``python -m ddhrl.cli.export`` is the same command.)

The pair in ``DIR`` (``pretrained``: the shipped one; ``--robot``: its Stroker of that arm, as
``ddhrl.eval`` picks it) sketches target ``I`` of ``SPEC`` (any
``ddhrl.data.load`` spec, e.g. an image file of your own drawing) in native MuJoCo physics,
with sync, under ``--condition``. For the arm's formats the program then visits the sketch's
pen-down runs in vpype's order (``ddhrl.deploy.trajectory.visit_in_order``; ``--keep-order``:
the Commander's strokes as they were). Formats (``ddhrl.deploy.trajectory``, ``ddhrl.deploy.plot``):

* ``trajectory``: JSON, one entry per executed stroke: time, servo targets and joints
  reached (rad), pen-down, the planned and the simulated tip (sheet mm); ``csv``: the same;
* ``urscript``: a UR5e program (movej to the start pose, one servoj per stroke, stopj, movej
  back) whose header states every assumption; refused for an arm that runs none (the Panda);
* ``svg`` and ``gcode``: the Commander's strokes (``--source commander``, the default) or what
  the simulated pen drew (``robot``), merged and ordered by vpype, on the arm's 210 x 210 mm
  sheet at 1:1 or on ``--paper`` (``a4``, ``a3``, ``letter``, ``200x150mm``...) fitted
  ``--margin`` mm (default 10) inside its edges and centred. Pen-up distance and plot time
  (``--plotter``'s speeds, ``ddhrl.deploy.plotters``) before and after are in the file and on
  stdout (HPGL's on stdout only); G-code uses the plotter's pen commands unless ``--pen-up`` /
  ``--pen-down`` say;
* ``hpgl``: the same plot written by vpype's ``write_hpgl`` for ``--hpgl-device`` (one of
  vpype's HPGL plotters, default the HP 7475A), on its paper that ``--paper`` names (required)
  and in its orientation; a sketch that would reach past that paper's plottable area (which
  vpype would crop) is refused: raise ``--margin``.

``--tiles K`` exports a finer sketch: the target loaded at ``42K`` px is sketched on the
imaginary canvas as ``K x K`` tile episodes of 42 px on its residual
(``ddhrl.commander.tiles``; ``K`` up to ``tiles.MAX_TILES``), and the Commander's strokes of
every episode, in sheet millimetres (a tile's pixel is ``1 / K`` of the plain sketch's), are
the plan. A plot format lays that plan out, merged and ordered as above (pen-up distance and
plot time before and after included; the SVG's pen and the default ``--merge-tolerance`` are
``1 / K`` of the plain sketch's, as the tiles' pen on the sheet is); nothing is simulated, so
``--source robot``, ``--canvas-origin``, ``--condition`` and ``--robot`` are refused with it.
``--seam-pass`` / ``--no-seam-pass`` add or leave out the seam pass, ``(K-1) x (K-1)``
overlapping tile episodes on the inner tile corners after the grid, their strokes in the plan
like the tiles' (default on, ``tiles.DEFAULT_SEAMS``; either one without ``--tiles`` is refused).
An arm format has the arm draw the plan open loop (``ddhrl.deploy.deployer.draw_lines``): its
polylines in vpype's order from the start pen (``plot.order``; ``--keep-order``: the coarse
pass's, then the tiles', then the seam pass's), each stroke's goal the offset from the synced
pen to the plan's next point, in native MuJoCo under ``--condition``; a tile's strokes are
``K`` times shorter, each in one control period. The Commander does not re-plan on what the
arm drew (a closed loop per tile is not built); stdout reports the tip's distance to the plan,
and the program is checked against the arm's limits as any other. On a terminal a progress
bar on stderr counts the tiles drawn.

An image file as ``--targets`` (a photo or line art of any size and colour) is prepared by
``ddhrl.data.preprocess`` (grey, ``--contrast``, ``--edges`` for a photo, ``--invert``, fitted
to the 42 px canvas, or 42K with ``--tiles``), and the picture of each stage is written beside
``--out``, in the folder ``<out's name>_stages/`` (``NN_<stage>.png``). Those options with any
other ``--targets`` are refused, and so is a file that is not a PNG or JPEG (one line, exit 2).

Before anything of a deployed sketch is written the servo targets are replayed in native MuJoCo
and checked against the arm's limits, ``ddhrl.deploy.trajectory.LIMITS`` (the UR5e's: joint
range, 180 deg/s, acceleration, TCP 1 m/s; then table clearance, spring travel, ink on the
sheet): any breach writes nothing, exits 2 and names the stroke, the joint and the limit.
``--canvas-origin`` moves the sheet on the table: the joints are solved again (inverse
kinematics of every flange pose moved with it) and replayed there. Bad input is one line on
stderr and exit 2, before any work.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("export")

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ddhrl import data
from ddhrl.cli import common
from ddhrl.cli import targets as image_targets
from ddhrl.commander import tiles
from ddhrl.core import outputs
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import plot, plotters, policy, rollout, trajectory
from ddhrl.stroker import arms, conditions

ARM_FORMATS = ("trajectory", "csv", "urscript")
HPGL_DEVICE = "hp7475a"
"""``--hpgl-device``'s default."""
PLOT_FORMATS = ("svg", "gcode", "hpgl")
FORMATS = (*ARM_FORMATS, *PLOT_FORMATS)


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.export",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", type=Path, required=True, help="run dir with commander/, stroker/")
    ap.add_argument("--targets", required=True, help="ddhrl.data.load spec or an image file")
    ap.add_argument("--index", type=int, default=0, help="which target (default 0)")
    ap.add_argument("--format", required=True, choices=FORMATS)
    common.add_robot_argument(ap, "export with the pair's Stroker of this arm "
                                  "(default: stroker/'s)")
    ap.add_argument("--out", type=Path, required=True, help="the file to write")
    ap.add_argument("--source", choices=("commander", "robot"), default="commander",
                    help="plots: the Commander's strokes or the simulated pen's ink")
    ap.add_argument("--condition", default="sim", choices=sorted(conditions.CONDITIONS))
    ap.add_argument("--canvas-origin",
                    help="the sheet's centre in the robot's base frame, x,y,z in m, its edges "
                         "along the base axes (default: the scene's; another x,y moves the "
                         "joints by inverse kinematics, z must be the table's)")
    ap.add_argument("--paper", help="plots: the page, a4, a3, letter, ... or WxH with a "
                                    "unit (200x150mm); default: the arm's sheet at 1:1")
    ap.add_argument("--margin", type=float, metavar="MM",
                    help="with --paper: the sketch is fitted this far inside every edge "
                         "(default 10)")
    ap.add_argument("--orientation", choices=plot.ORIENTATIONS,
                    help="with --paper: turn the page (default: as named)")
    ap.add_argument("--plotter", default="generic",
                    help=f"plots: the plotter's speeds and pen commands, one of "
                         f"{', '.join(plotters.PLOTTERS)} (default generic)")
    ap.add_argument("--merge-tolerance", type=float, metavar="MM",
                    help="plots: lines whose ends are this close on the page are joined "
                         f"(default {plot.MERGE_TOLERANCE_MM:g}, with --tiles K that over K)")
    ap.add_argument("--keep-order", action="store_true",
                    help="the Commander's stroke order for the arm and the plot: no merging, "
                         "no reordering")
    ap.add_argument("--pen-up", help="gcode: the line that lifts the pen (default: the "
                                     "plotter's)")
    ap.add_argument("--pen-down", help="gcode: the line that lowers it (default: the plotter's)")
    ap.add_argument("--hpgl-device", choices=plot.HPGL_DEVICES, metavar="NAME",
                    help=f"hpgl: the plotter, one of vpype's {', '.join(plot.HPGL_DEVICES)} "
                         f"(default {HPGL_DEVICE}); --paper must be one of its papers")
    ap.add_argument("--seed", type=int, default=0, help="seed of the builtin targets")
    ap.add_argument("--tiles", type=int, metavar="K",
                    help="export the Commander's tiled sketch of the target at 42K px, a "
                         "K x K tiles of 42 px (ddhrl.commander.tiles): plotted as "
                         "planned, or drawn by the arm open loop on the plan")
    common.add_seam_pass_argument(ap, tiles.DEFAULT_SEAMS == "offset")
    image_targets.add_arguments(ap)
    return ap.parse_args(joined_values(sys.argv[1:] if argv is None else argv,
                                      ("--canvas-origin", "--pen-up", "--pen-down")))


def joined_values(argv: list[str], options: tuple[str, ...]) -> list[str]:
    """``--opt VALUE`` as ``--opt=VALUE`` for options whose value may start with a dash (a
    negative coordinate such as ``-0.1,0.5,0``, which argparse would read as an option)."""
    out, items = [], iter(argv)
    for item in items:
        if item in options:
            value = next(items, None)
            out.append(item if value is None else f"{item}={value}")
        else:
            out.append(item)
    return out


def parse_origin(text: str | None) -> tuple[float, float, float] | None:
    """``--canvas-origin`` as x, y, z; None where not given (the arm's scene's)."""
    if text is None:
        return None
    try:
        values = tuple(float(x) for x in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(np.isfinite(values)):
        raise ValueError(f"--canvas-origin must be x,y,z in metres, got {text!r}")
    if abs(values[2] - arms.SURFACE_Z) > 1e-6:
        raise ValueError(f"--canvas-origin {text}: the sheet must lie on the table the arm "
                         f"stands on (z = {arms.SURFACE_Z:g}); the simulation has no other")
    return values


MAX_RETARGET_ERROR = 1e-4
"""m or rad: the flange pose a moved sheet's joints may miss by (else: out of reach)."""


def parse_page(args: argparse.Namespace) -> plot.Page:
    if args.paper is None:
        if args.margin is not None or args.orientation is not None:
            raise ValueError("--margin and --orientation place the sketch on a --paper; "
                             "without one it is the arm's sheet at 1:1")
        return plot.SHEET
    margin = 10.0 if args.margin is None else args.margin
    return plot.page(args.paper, margin, args.orientation)


def parse_plotter(args: argparse.Namespace) -> plotters.Plotter:
    plotter = plotters.get(args.plotter)
    commands = {k: v for k, v in (("pen_up", args.pen_up), ("pen_down", args.pen_down)) if v}
    return dataclasses.replace(plotter, **commands)


def check_tiles(args: argparse.Namespace) -> None:
    """``--tiles`` and what it cannot go with, checked before any work."""
    common.check_seam_pass(args)
    if args.tiles is None:
        return
    if not 1 <= args.tiles <= tiles.MAX_TILES:
        raise ValueError(f"--tiles must be in 1..{tiles.MAX_TILES}, got {args.tiles}")
    if args.source == "robot":
        raise ValueError("--tiles plots the Commander's plan: drop --source robot")
    arm = [name for name, given in (("--canvas-origin", args.canvas_origin is not None),
                                    ("--condition", args.condition != "sim"),
                                    ("--robot", args.robot is not None)) if given]
    if args.format in PLOT_FORMATS and arm:
        raise ValueError(f"--tiles plots the Commander's plan, which no arm draws: drop "
                         f"{' '.join(arm)}")


def load_target(args: argparse.Namespace, size: int):
    """``(target (1, size, size), prepared)``: target ``--index`` of ``--targets`` at ``size``
    px, and an image file's preprocessing stages (None for any other spec)."""
    image = image_targets.load_image(args, size)
    drawings, prepared = image if image is not None else (
        data.load(args.targets, size=size, limit=args.index + 1, seed=args.seed), None)
    if args.index >= len(drawings.images):
        raise ValueError(f"--index {args.index}: {args.targets} holds "
                         f"{len(drawings.images)} drawing(s)")
    return drawings.images[args.index:args.index + 1], prepared


def plotted(args: argparse.Namespace, lines_mm, page: plot.Page, plotter: plotters.Plotter
            ) -> tuple[str, str]:
    """``(the svg, gcode or hpgl text, its summary line)`` of polylines in sheet mm, merged and
    ordered by ``plot.plan`` unless ``--keep-order``; with ``--tiles K`` the pen and the
    default merge tolerance are ``1 / K`` of the plain sketch's, as its pen on the sheet is."""
    k = args.tiles or 1
    tolerance = (plot.MERGE_TOLERANCE_MM / k if args.merge_tolerance is None
                 else args.merge_tolerance)
    drawn = plot.plan(lines_mm, page, plotter, tolerance, optimise=not args.keep_order)
    if args.format == "svg":
        return plot.to_svg(drawn, pen_mm=plot.PEN_MM / k), plot.summary(drawn)
    if args.format == "gcode":
        return plot.to_gcode(drawn), plot.summary(drawn)
    device = args.hpgl_device or HPGL_DEVICE
    text, note = plot.to_hpgl(drawn, device)
    return text, f"{plot.summary(drawn)}; HPGL for the {device}" + (
        f" ({note.strip().rstrip('.')})" if note else "")


def check_plot_format(args: argparse.Namespace) -> None:
    """The hpgl options, checked before any work: a device only for hpgl, which needs a
    ``--paper`` (the device's papers are checked once the plot is laid out)."""
    if args.hpgl_device is not None and args.format != "hpgl":
        raise ValueError(f"--hpgl-device is for --format hpgl, not {args.format}")
    if args.format == "hpgl" and args.paper is None:
        raise ValueError("--format hpgl needs --paper: one of the HPGL plotter's papers "
                         "(a4, a3, letter...)")


def export(args: argparse.Namespace) -> int:
    origin = parse_origin(args.canvas_origin)
    if args.index < 0:
        raise ValueError(f"--index must be >= 0, got {args.index}")
    page = parse_page(args)
    plotter = parse_plotter(args)
    if args.merge_tolerance is not None:
        plot.nonnegative_mm("--merge-tolerance", args.merge_tolerance)
    check_plot_format(args)
    check_tiles(args)
    image_targets.check(args)
    out = outputs.destination(args.out)
    if out.is_dir():
        raise ValueError(f"--out {args.out} is a directory, not a file")
    args.ckpt = policy.resolve_checkpoint(args.ckpt)
    commander, stroker = policy.load_pair(args.ckpt, args.robot)
    if args.format in trajectory.PROGRAMS:
        trajectory.check_program(stroker.config.env.arm, args.format)
    size = commander.config.env.size
    tiled = ""
    if args.tiles is not None:
        target, prepared = load_target(args, args.tiles * size)
        seams = tiles.seams_of(args.seam_pass)
        windows = tiles.windows(args.tiles, seams)
        with common.tiles_progress("export", 1, args.tiles, windows) as progress:
            lines, strokes, drawn = deploy.tiled_lines(commander, target, args.tiles, progress,
                                                       seams)
        seam_pass = (f" and a seam pass of {args.tiles - 1} x {args.tiles - 1}"
                     if seams == "offset" and args.tiles > 1 else "")
        tiled = (f"{args.tiles} x {args.tiles} tiles{seam_pass} ({drawn} drawn), "
                 f"{strokes} pen-down strokes of the Commander's plan; ")
        if args.format in PLOT_FORMATS:
            text, order = plotted(args, lines, page, plotter)
            write(out, text, prepared)
            print(f"export: {args.format}, {tiled}{order}; wrote {out}"
                  + (f" and {stages_folder(out)}/" if prepared is not None else ""))
            return 0
    else:
        target, prepared = load_target(args, size)
    deployment = rollout.make_rollout(commander, stroker, rollout.RolloutConfig(sim="mujoco"))
    arm = deployment.stroker_env.robot
    scene_origin = (*arm.drawing_centre.tolist(), arms.SURFACE_Z)
    origin = origin or scene_origin
    condition = conditions.get(args.condition)
    scene = {k: np.asarray(v) for k, v in deployment.setting(condition).scene.items()}
    order = "in the Commander's order"
    if args.tiles is not None:
        if not args.keep_order:
            lines = deploy.in_plot_order(lines)
            order = "lines in vpype's order"
        sketches = deploy.draw_lines(deployment, commander, stroker, lines,
                                     np.asarray(tiles.downsample(target, args.tiles)),
                                     condition)
        path = trajectory.from_sketches(sketches, 0, deployment.stroker_env)
        tip = np.linalg.norm(path.tip_mm - path.planned_mm, axis=1)
        order += (f", tracked open loop: tip to plan {tip.mean():.2f} mm mean, "
                  f"{tip.max():.2f} max")
    else:
        sketches = deployment.sketch(commander, stroker, target, condition)
        path = trajectory.from_sketches(sketches, 0, deployment.stroker_env)
        if args.format in ARM_FORMATS and not args.keep_order:
            ordered = trajectory.visit_in_order(path, deployment.stroker_env, scene,
                                                surface_z=conditions.surface_z(condition))
            order = f"runs reordered: {trajectory.order_summary(path, ordered)}"
            path = ordered
    offset = np.subtract(origin[:2], scene_origin[:2])
    if np.any(np.abs(offset) > 1e-6):
        path, error = trajectory.retarget(path, offset)
        if error > MAX_RETARGET_ERROR:
            raise ValueError(f"--canvas-origin {args.canvas_origin}: the arm cannot hold the pen "
                             f"as it did there (pose error {error:.2g}); move the sheet nearer "
                             f"{','.join(f'{x:g}' for x in scene_origin)}")
    replayed = trajectory.replay(path, deployment.stroker_env, scene)
    breaches = trajectory.violations(path, replayed, sheet_centre=origin[:2])
    if breaches:
        for breach in breaches[:10]:
            print(f"export: unsafe, nothing written: {breach}", file=sys.stderr)
        return 2
    if args.format == "trajectory":
        text = trajectory.to_json(path)
    elif args.format == "csv":
        text = trajectory.to_csv(path)
    elif args.format == "urscript":
        text = trajectory.to_urscript(path, sheet_centre=origin)
    else:
        text, order = plotted(args, trajectory.strokes_mm(path, args.source), page, plotter)
    write(out, text, prepared)
    print(f"export: {args.format}, {tiled}{len(path.servo_targets)} strokes checked against "
          f"the {arm.arm.title} limits; {order}; wrote {out}"
          + (f" and {stages_folder(out)}/" if prepared is not None else ""))
    return 0


def write(out: Path, text: str, prepared) -> None:
    """``text`` to ``out`` and an image target's stage pictures beside it
    (``stages_folder``); an OSError leaves ``out`` as it was."""
    try:
        outputs.write_file(out, text)
        image_targets.write_stages(prepared, stages_folder(out))
    except OSError as error:
        raise outputs.OutputError(f"cannot write {out}: {error.strerror or error}; it is as "
                                  "it was") from None


def stages_folder(out: Path) -> Path:
    """Where an image target's preprocessing pictures go: ``<out's name>_stages/`` beside it."""
    return out.with_name(out.stem + "_stages")


def main(argv=None) -> int:
    args = parse_args(argv)
    return common.cli("export", lambda: export(args),
                        interrupted="--out is as it was")


if __name__ == "__main__":
    sys.exit(main())
