"""Deploy a trained Commander + Stroker on target drawings (paper §III-E, §IV-B).

    python -m ddhrl.eval --ckpt DIR --targets SPEC [--robot ur5e|panda] [--out DIR] [--no-sync]
        [--condition NAME] [--limit N] [--seed S] [--video] [--strokes N] [--substeps N]
        [--timestep S] [--integrator NAME] [--solver-loop while|fixed] [--batch N]
        [--sim mjx|mujoco|kinematic] [--no-stop] [--refine N] [IMAGE OPTIONS]
    python -m ddhrl.eval --ckpt DIR --targets SPEC --tiles K [--out DIR] [--limit N] [--seed S]
        [--refine N] [IMAGE OPTIONS]
    IMAGE OPTIONS: [--contrast P] [--edges [--edge-sigma PX] [--edge-thresholds LOW,HIGH]]
        [--invert auto|yes|no]

``DIR`` holds ``commander/`` and ``stroker/`` run directories (``pretrained``: the models
shipped in ``checkpoints/pretrained``); ``--robot`` deploys the Commander with the pair's
Stroker of that arm instead (``stroker/`` if it drives that arm, else ``stroker_<robot>/``, else
the Stroker another shipped pair holds that the pair's ``strokers.json`` names:
``ddhrl.deploy.policy.stroker_dir``); ``SPEC`` is any
``ddhrl.data.load`` spec (``--seed`` seeds the builtin set, ``--limit`` keeps that many
targets). Every target is sketched by ``ddhrl.deploy.deployer`` (the composed rollout of
``ddhrl.deploy.rollout``) under a drawing condition of ``ddhrl.stroker.conditions``, simulated by
``--sim``: MJX (the default where JAX has a GPU), native MuJoCo on the host's cores (the default
elsewhere) or forward kinematics (``--kinematic`` is ``--sim kinematic``); ``--sim mjx`` on a
CPU runs, with one line on stderr saying it will be slow. Writes into ``--out`` (default
``runs/eval/<DIR's name>/<settings>``, ``default_out``: one folder per set of results, named by
every option that changes them):

* ``metrics.json``: the measures of ``ddhrl.deploy.deployer`` (rel-L2 of the imaginary and real
  canvases, the pixel-forgiving ones, the Stroker's errors, protective stops by cause,
  ``sketches_per_s``, ``device``, the run settings) and ``ckpt``, ``stroker`` (its folder),
  ``targets``, ``command`` (this command line) and ``commit`` (the checkout's);
* ``per_target.csv``: those quantities per target;
* ``sketches.png`` (rows: target | imaginary | real, the first 16 targets) and
  ``targets/NNNN.png`` (the same three tiles for every target);
* with ``--video``: ``video.gif``, the arm drawing the first target (``ddhrl.deploy.video``).

``--tiles K`` sketches the targets loaded at ``42K`` px on the imaginary canvas as ``K x K``
tiles, each a 42 px episode on its part of the residual (``ddhrl.commander.tiles``). With
``--sim mujoco`` (and ``--condition``, ``--robot``) the arm then draws each sketch's plan on
the sheet, its lines in plot order, each stroke tracked from the synced pen in native MuJoCo
(``ddhrl.deploy.deployer.draw_tiled``, as ``ddhrl.export --tiles`` with an arm format draws
it), and what the pen left is rendered at ``42K`` px with the condition's line width in those
pixels (the tiles' pen) and measured too: ``real_rel_l2``, ``real_rel_l2_blur``,
``real_chamfer_mm``, ``stopped``, ``strokes_executed``. Other simulators and the rollout's
other options (``--no-sync``, ``--substeps``...) are refused with ``--tiles`` in one line,
exit 2. ``--refine N`` with ``--tiles`` refines the
plan of every episode (the coarse pass's and each tile's) by ``N`` Adam steps on its own target,
the imaginary canvas's ink (``tiles.refined_player``). ``--seam-pass`` adds the seam pass of
``(K-1) x (K-1)`` overlapping tiles on the inner tile corners after the grid, ``--no-seam-pass``
leaves it out (default on, ``tiles.DEFAULT_SEAMS``; either one without ``--tiles`` is refused in
one line, exit 2). It writes
``metrics.json`` (``tiles.evaluate``'s summary: rel-L2, blurred rel-L2, chamfer in mm on the
sheet, strokes, tiles drawn, seams, seconds a sketch; those of the 42 px sketch upsampled as
``plain_*``), ``per_target.csv``, ``sketches.png`` and ``targets/NNNN.png`` (rows: target |
plain | tiled, and real on the arm) into ``--out`` (default
``runs/eval/<DIR's name>/<targets>_imaginary_tilesK``, ``<targets>_<condition>_mujoco_tilesK``
on the arm).
On a terminal a progress bar on stderr counts the sketches and the tiles they drew
(``ddhrl.cli.common.tiles_progress``, the export's too). ``python -m ddhrl.export --tiles K``
writes one tiled sketch as an SVG or G-code plot.

An image file as ``--targets`` (a photo or line art of any size and colour) is prepared by
``ddhrl.data.preprocess`` at the size the sketch takes (42 px, or 42K with ``--tiles``):
grey, ``--contrast``, ``--edges`` for a photo, ``--invert``, fitted to the canvas; the picture
of each stage is written to ``--out``/``stages/NN_<stage>.png``. Those options with any other
``--targets`` are refused, and so is a file that is not a PNG or JPEG (one line, exit 2).

A missing, corrupt or mismatched checkpoint, or bad targets, is one line on stderr and exit 2.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("eval")

import os

# MuJoCo reads MUJOCO_GL when it is first imported: EGL renders offscreen on GPUs and, via
# Mesa, on CPU machines.
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import hashlib  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from ddhrl import data  # noqa: E402
from ddhrl.cli import common  # noqa: E402
from ddhrl.cli import targets as image_targets  # noqa: E402
from ddhrl.commander import refine, tiles  # noqa: E402
from ddhrl.core import provenance  # noqa: E402
from ddhrl.deploy import deployer as deploy  # noqa: E402
from ddhrl.deploy import policy, rollout, video  # noqa: E402
from ddhrl.stroker import conditions  # noqa: E402
from ddhrl.stroker.config import (  # noqa: E402
    INTEGRATORS,
    SOLVER_LOOPS,
)

EVAL_ROOT = Path("runs") / "eval"
"""Default outputs: ``EVAL_ROOT/<checkpoint's name>/<settings>`` (``default_out``), never
inside the checkpoint (the shipped models stay as shipped)."""


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.eval", description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", type=Path, required=True, help="run dir with commander/, stroker/")
    ap.add_argument("--targets", required=True, help="ddhrl.data.load spec, e.g. builtin:test")
    common.add_robot_argument(ap, "deploy the pair's Stroker of this arm (default: stroker/'s)")
    ap.add_argument("--out", type=Path,
                    help="output dir (default runs/eval/<DIR name>/<settings>, e.g. "
                         "builtin-test_sim_sync_mujoco: named by every option that changes the "
                         "results), replaced whole when it holds an earlier evaluation; any "
                         "other non-empty folder is refused")
    ap.add_argument("--no-sync", dest="sync", action="store_false",
                    help="ablation: no pen-tip synchronisation")
    ap.add_argument("--condition", default="sim", choices=sorted(conditions.CONDITIONS))
    ap.add_argument("--limit", type=int, help="at most this many targets")
    ap.add_argument("--seed", type=int, default=0, help="seed of the builtin targets")
    ap.add_argument("--video", action="store_true", help="GIF of the arm drawing target 0")
    ap.add_argument("--strokes", type=int, help="Commander steps (default: its episode length)")
    ap.add_argument("--substeps", type=int, help="physics steps per stroke (default: Stroker's)")
    ap.add_argument("--timestep", type=float, help="physics timestep in s (default: the scene's)")
    ap.add_argument("--integrator", choices=INTEGRATORS,
                    help="physics integrator (default: the scene's, explicit Euler)")
    ap.add_argument("--solver-loop", dest="solver_loop", choices=SOLVER_LOOPS,
                    help="MJX's Newton iterations as its while loop or as fixed straight-line "
                         "code (the same physics; default: the Stroker's, while)")
    ap.add_argument("--batch", type=int, default=256, help="targets per jitted call")
    common.add_sim_arguments(ap)
    ap.add_argument("--no-stop", dest="stop", action="store_false",
                    help="keep simulating after an unsafe stroke (no protective stop)")
    ap.add_argument("--refine", type=int, default=0, metavar="N",
                    help="refine the Commander's plan by N gradient steps through the canvas "
                         "before the arm draws it, inking strokes as the arm's pen lands and "
                         "lifts, measured first on builtin targets; the policy's own sketch is "
                         "kept where the refined one is not better in simulation "
                         "(ddhrl.commander.refine, ddhrl.deploy.rollout; default 0: no "
                         "refinement); with --tiles, every episode's plan on the imaginary canvas")
    ap.add_argument("--tiles", type=int, metavar="K",
                    help="sketch targets of 42K px as K x K tiles of 42 px on the "
                         "imaginary canvas (ddhrl.commander.tiles); with --sim mujoco the arm "
                         "then draws each one's plan, measured at 42K px too")
    common.add_seam_pass_argument(ap, tiles.DEFAULT_SEAMS == "offset")
    image_targets.add_arguments(ap)
    return ap.parse_args(argv)


STAGES = "stages"
"""``--out``'s folder of an image target's preprocessing pictures."""


def load_targets(args: argparse.Namespace, size: int):
    """``(drawings, prepared)``: the targets of ``args`` at ``size`` px, and an image file's
    preprocessing (``ddhrl.cli.targets``; None for any other spec)."""
    image = image_targets.load_image(args, size)
    if image is not None:
        return image
    spec = args.targets
    drawings = data.load(spec, size=size, limit=args.limit, seed=args.seed)
    if drawings.dropped:
        print(f"eval: dropped {drawings.dropped} empty drawings of {spec}", file=sys.stderr)
    if drawings.skipped:
        names = ", ".join(drawings.skipped[:3]) + (", ..." if len(drawings.skipped) > 3 else "")
        print(f"eval: skipped {len(drawings.skipped)} files of {spec} that are not "
              f"drawings ({names})", file=sys.stderr)
    return drawings, None


def stage_writer(prepared, then=None):
    """``render(folder)`` writing the stage pictures into ``folder/STAGES``, then ``then``."""
    if prepared is None:
        return then

    def render(folder: Path):
        image_targets.write_stages(prepared, folder / STAGES)
        return None if then is None else then(folder)

    return render


def image_parts(args: argparse.Namespace) -> list[str]:
    """``default_out``'s name parts of the preprocessing options given."""
    parts = [f"contrast{args.contrast:g}" if args.contrast is not None else None,
             "edges" if args.edges else None,
             f"sigma{args.edge_sigma:g}" if args.edge_sigma is not None else None,
             f"thresholds{args.edge_thresholds}" if args.edge_thresholds else None,
             f"invert-{args.invert}" if args.invert else None]
    return [slug(part) for part in parts if part]


BOUNDS = {"batch": (1, 65_536), "limit": (1, 10_000_000), "strokes": (1, 10_000),
          "substeps": (1, 10_000), "refine": (0, 100_000), "tiles": (1, tiles.MAX_TILES)}
"""Inclusive ranges of the integer options: past them a run would only exhaust the machine."""
MAX_TIMESTEP = 0.1
"""s: the longest physics timestep accepted (the scene's is 2 ms)."""


def check_args(args: argparse.Namespace) -> None:
    """Every option checked before any work, so that no run fails after its evaluation."""
    for name, (low, high) in BOUNDS.items():
        value = getattr(args, name)
        if value is not None and not low <= value <= high:
            raise ValueError(f"--{name} must be in {low}..{high:,}, got {value}")
    if args.timestep is not None and not (math.isfinite(args.timestep)
                                          and 0 < args.timestep <= MAX_TIMESTEP):
        raise ValueError(f"--timestep must be > 0 and <= {MAX_TIMESTEP} s, got {args.timestep}")
    common.check_seam_pass(args)
    if args.tiles is not None:
        check_tiled_arm(args)
    image_targets.check(args)


TILED_ARM = ("--refine", "--sim", "--robot", "--condition")
"""The options ``--tiles`` takes of ``arm_options``: the arm draws the tiled plan as planned."""


def check_tiled_arm(args: argparse.Namespace) -> None:
    """``--tiles`` sketches on the imaginary canvas, and with ``--sim mujoco`` the arm draws
    each sketch's plan (``deploy.draw_tiled``: native MuJoCo, a stroke at a time, each tracked
    from the synced pen); the rollout's other options have no meaning there."""
    given = arm_options(args)
    others = [name for name in given if name not in TILED_ARM]
    if others:
        raise ValueError(f"--tiles draws the plan as planned (with --sim mujoco on the arm): "
                         f"drop {' '.join(others)}")
    if args.sim not in (None, "mujoco"):
        raise ValueError(f"--tiles draws on the arm in native MuJoCo, a stroke at a time: "
                         f"--sim mujoco, not {args.sim}")
    needs_arm = [name for name in ("--robot", "--condition") if name in given]
    if needs_arm and args.sim is None:
        raise ValueError(f"{' and '.join(needs_arm)} with --tiles: the arm draws the sketches "
                         "only with --sim mujoco")


def arm_options(args: argparse.Namespace) -> list[str]:
    """The options given that only the arm's rollout or the refinement take."""
    given = {"--robot": args.robot, "--sim": args.sim, "--video": args.video,
             "--refine": args.refine,
             "--no-sync": not args.sync, "--no-stop": not args.stop,
             "--condition": args.condition != "sim", "--strokes": args.strokes,
             "--substeps": args.substeps, "--timestep": args.timestep,
             "--integrator": args.integrator, "--solver-loop": args.solver_loop}
    return [name for name, value in given.items() if value not in (None, False, 0)]


def slug(text: str, longest: int = 48) -> str:
    """``text`` as one readable folder name: runs of other characters than letters, digits, dots
    and dashes become one dash; past ``longest`` characters, its end and a hash of the whole."""
    name = re.sub(r"[^A-Za-z0-9.-]+", "-", text).strip("-.") or "-"
    if len(name) <= longest:
        return name
    digest = hashlib.sha1(text.encode()).hexdigest()[:8]
    return f"{name[-(longest - 9):].lstrip('-.')}-{digest}"


def default_out(args: argparse.Namespace, ckpt: Path, config: rollout.RolloutConfig) -> Path:
    """``EVAL_ROOT/<ckpt's name>/<settings>``: the targets, condition, sync and simulator, then
    each option given that changes the results (refinement, strokes, physics, protective stop,
    limit, seed), so that evaluations of other settings never replace each other."""
    parts = [slug(args.targets), args.condition, "sync" if args.sync else "nosync", config.sim]
    optional = [("robot-", args.robot), ("refine", args.refine or None), ("strokes", args.strokes),
                ("substeps", args.substeps), ("dt", args.timestep),
                ("integrator-", args.integrator), ("loop-", args.solver_loop),
                ("limit", args.limit), ("seed", args.seed or None)]
    parts += [f"{key}{value:g}" if isinstance(value, float) else f"{key}{value}"
              for key, value in optional if value is not None]
    if not args.stop:
        parts.append("nostop")
    parts += image_parts(args)
    return EVAL_ROOT / ckpt.name / "_".join(parts)


def rollout_config(args: argparse.Namespace) -> rollout.RolloutConfig:
    """The rollout ``args`` ask for (refinement's ink timing aside: ``with_ink_timing``)."""
    physics = {"timestep": args.timestep, "integrator": args.integrator,
               "solver_loop": args.solver_loop}
    return rollout.RolloutConfig(
        strokes=args.strokes, n_substeps=args.substeps,
        physics={k: v for k, v in physics.items() if v is not None},
        sim=args.sim, stop_on_unsafe=args.stop,
        refine=refine.RefineConfig(steps=args.refine) if args.refine else None,
    )


def run(args: argparse.Namespace) -> int:
    try:
        return evaluate(args)
    except video.VideoError as error:
        print(f"eval: {error}; nothing written (without --video it would run)", file=sys.stderr)
        return 2


def evaluate(args: argparse.Namespace) -> int:
    check_args(args)
    if args.tiles is not None:
        return evaluate_tiled(args)
    ckpt = policy.resolve_checkpoint(args.ckpt)
    config = rollout_config(args)
    out = deploy.check_out(args.out or default_out(args, ckpt, config))
    common.say_if_slow("eval", config.sim)
    pair = policy.load_pair(ckpt, args.robot)
    if args.video:
        video.check_renderer(pair.stroker.config.env)
    drawings, prepared = load_targets(args, pair.commander.config.env.size)
    if config.refine is not None:
        config = deploy.with_ink_timing(pair, config, args.condition)
        print(f"eval: the arm's pen lands {config.refine.landing:.0%} of the way along a "
              f"pen-down stroke after a pen-up one and lifts {config.refine.lifting:.0%} along "
              f"a pen-up one; the refinement inks strokes so", file=sys.stderr)
    deployer = deploy.Deployer(pair, config)
    result = deployer.evaluate(drawings, condition=args.condition, sync=args.sync,
                               batch=args.batch)
    metrics = result.metrics
    render = (lambda folder: deployer.video(result, folder / "video.gif", args.condition)
              ) if args.video else None
    render = stage_writer(prepared, render)
    deploy.save(result, out, extra={
        "ckpt": str(ckpt), "stroker": str(policy.stroker_dir(ckpt, args.robot)),
        "targets": args.targets, "targets_dropped": drawings.dropped,
        "targets_skipped_files": len(drawings.skipped), **args.provenance}, render=render)
    print(
        f"eval: {metrics['n_targets']} targets, rel_l2 imaginary "
        f"{metrics['rel_l2_imaginary']:.4f} real {metrics['rel_l2_real']:.4f}, "
        f"{metrics['sketches_per_s']:.3g} sketches/s; wrote {out}"
        + (" with video.gif" if args.video else "")
        + (f" and {STAGES}/" if prepared is not None else "")
    )
    return 0


def evaluate_tiled(args: argparse.Namespace) -> int:
    ckpt = policy.resolve_checkpoint(args.ckpt)
    on_arm = args.sim == "mujoco"
    parts = [slug(args.targets), *([args.condition, "mujoco"] if on_arm else ["imaginary"]),
             f"tiles{args.tiles}"]
    if args.robot:
        parts.append(f"robot-{args.robot}")
    seams = tiles.seams_of(args.seam_pass)
    parts += [f"{key}{value}" for key, value in (("refine", args.refine or None),
                                                 ("limit", args.limit), ("seed", args.seed or None),
                                                 ("seams", seams if args.seam_pass is not None
                                                  else None))
              if value is not None]
    parts += image_parts(args)
    out = deploy.check_out(args.out or EVAL_ROOT / ckpt.name / "_".join(parts))
    pair = policy.load_pair(ckpt, args.robot)
    commander = pair.commander
    cfg = commander.config.env
    drawings, prepared = load_targets(args, args.tiles * cfg.size)
    env = tiles.sketch_env(cfg)
    player = (tiles.refined_player(env, commander.networks.actor,
                                   refine.RefineConfig(steps=args.refine))
              if args.refine else None)
    sketch = tiles.make_tiled_sketcher(env, commander.networks.actor, args.tiles,
                                       player=player, seams=seams)
    with common.tiles_progress("eval", len(drawings.images), args.tiles,
                               tiles.windows(args.tiles, seams)) as progress:
        evaluation = tiles.evaluate(sketch, commander.actor_params, drawings.images, args.tiles,
                                    cfg.geometry.metres_per_px * 1000, progress=progress)
    real, arm = None, {}
    if on_arm:
        real, arm = draw_on_arm(args, ckpt, pair, evaluation, drawings.images)
    deploy.save_tiled(evaluation, drawings.images, out, extra={
        "ckpt": str(ckpt), "targets": args.targets, "tiles": args.tiles, "seams": seams,
        "refine": args.refine,
        "targets_dropped": drawings.dropped, "targets_skipped_files": len(drawings.skipped),
        **({"preprocess": dataclasses.asdict(image_targets.options(args)[0])}
           if prepared is not None else {}), **arm, **args.provenance},
        render=stage_writer(prepared), real=real)
    summary = evaluation["summary"]
    drawn = (f"; on the arm ({args.condition}) real rel_l2 {summary['real_rel_l2']:.4f}, "
             f"chamfer {summary['real_chamfer_mm']:.3g} mm, {summary['stopped']:.0%} stopped"
             if on_arm else "")
    print(f"eval: {len(drawings.images)} targets, {args.tiles} x {args.tiles} tiles, rel_l2 "
          f"{summary['rel_l2']:.4f} (plain {summary['plain_rel_l2']:.4f}), chamfer "
          f"{summary['chamfer_mm']:.3g} mm (plain {summary['plain_chamfer_mm']:.3g}), "
          f"{summary['s_per_sketch']:.3g} s a sketch{drawn}; wrote {out}"
          + (f" with {STAGES}/" if prepared is not None else ""))
    return 0


def draw_on_arm(args: argparse.Namespace, ckpt: Path, pair, evaluation: dict,
                targets) -> tuple:
    """The arm draws every tiled sketch of ``evaluation`` (``deploy.draw_tiled``); its
    measures join the evaluation's ``per_target`` and ``summary``: ``real_rel_l2``,
    ``real_rel_l2_blur``, ``real_chamfer_mm`` (against the 42K px target), ``stopped`` and
    ``strokes_executed``. Returns what the pen left and the run's settings for
    ``metrics.json``."""
    deployment = rollout.make_rollout(pair.commander, pair.stroker,
                                      rollout.RolloutConfig(sim="mujoco"))
    with common.count_progress("eval", len(targets), "sketch", "on the arm") as progress:
        drawn = deploy.draw_tiled(deployment, pair.commander, pair.stroker,
                                  evaluation["sketches"], targets, args.tiles,
                                  conditions.get(args.condition), progress)
    real = drawn.pop("real")
    evaluation["per_target"].update(drawn)
    evaluation["summary"].update({key: float(values.mean()) for key, values in drawn.items()})
    return real, {"sim": "mujoco", "condition": args.condition,
                  "robot": pair.stroker.config.env.robot,
                  "stroker": str(policy.stroker_dir(ckpt, args.robot))}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parse_args(argv)
    # Recorded in metrics.json, so that a result file says how to make it again.
    args.provenance = {"command": provenance.command_line("ddhrl.eval", argv),
                       "commit": provenance.git_commit()}
    return common.cli("eval", lambda: run(args),
                        interrupted="the output folder is as it was")


if __name__ == "__main__":
    sys.exit(main())
