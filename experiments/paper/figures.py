"""Regenerate the paper's figures from our own logs and checkpoints, and a results table.

    python -m experiments.paper.figures --ckpt RUN [--out experiments/results] [--only 4,5,8,9]
        [--limit N] [--sim mjx|mujoco|kinematic] [--substeps N] [--robot ur5e|panda]

``RUN`` is a run directory with ``commander/`` and ``stroker/`` (or ``pretrained``, see
``ddhrl.deploy.policy.resolve_checkpoint``); ``--robot`` takes the pair's Stroker of that arm
instead of ``stroker/`` (``ddhrl.deploy.policy.stroker_dir``), for its curves and its
deployments. Writes PNGs into ``--out``:

* ``fig4_training.png``: (a) the Commander's mean L2 to the target on held-out targets over
  training (``eval/l2``; rel-L2 on a second axis), (b) the Stroker's tip error (mean and p99,
  mm), (c) its displacement-angle error (deg), (d) its pen Euler error (deg), all from
  ``metrics.jsonl``;
* ``fig5_sketches_over_training.png``: the Commander's ``sketches_<step>.png`` of up to six
  evaluations, earliest at the top;
* ``fig8_unseen.png``: target | imaginary | real rows for unseen hand drawings (the data
  root's ``eval/``: UNIPEN digits and capitals, Omniglot), through ``ddhrl.deploy.deployer``;
* ``fig9_conditions.png``: the same for one set of targets under each drawing condition (the
  training scene and the paper's three pairings), each with and without sync (the ablation);

and ``results.json`` (every number behind the figures, with device and commit), whose table
``results.md``. Figures 8 and 9 run the composed rollout with physics (``--sim``: MJX on a GPU
and native MuJoCo on a CPU unless told), one ``ddhrl.deploy.deployer.Deployer`` for all of their
evaluations (one compile); each evaluation's outputs go to ``--out``/eval/.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from ddhrl import data  # noqa: E402
from ddhrl.cli import common  # noqa: E402
from ddhrl.core.checkpoint import CheckpointError  # noqa: E402
from ddhrl.core.metrics import read_metrics  # noqa: E402
from ddhrl.deploy import deployer as deploy  # noqa: E402
from ddhrl.deploy import policy, rollout
from ddhrl.stroker.config import SIMS  # noqa: E402
from experiments.common import git_commit  # noqa: E402

UNSEEN = {
    "UNIPEN digits": "data:eval/unipen_digits.npz",
    "UNIPEN capitals": "data:eval/unipen_uppercase.npz",
    "Omniglot": "data:eval/omniglot_stroke3.npz",
}
FIG9_CONDITIONS = ("sim", "marker_whiteboard", "ballpoint_a4", "crayon_paper")
FIG9_TARGETS = "data:eval/unipen_digits.npz"


def curve(rows: list[dict], key: str) -> tuple[np.ndarray, np.ndarray]:
    """(steps, values) of the rows that logged ``key``."""
    points = [(r["step"], r[key]) for r in rows if key in r]
    if not points:
        return np.zeros(0), np.zeros(0)
    steps, values = zip(*points, strict=True)
    return np.asarray(steps), np.asarray(values, dtype=np.float64)


def fig4(run: Path, out: Path, robot: str | None = None) -> dict:
    """The training curves (paper Fig. 4) and their final values; panels b-d alone where the
    run has no Commander log (e.g. a Stroker trained on its own). ``robot``: the curves of the
    run's Stroker of that arm (``policy.stroker_dir``)."""
    stroker = read_metrics(policy.stroker_dir(run, robot))
    has_commander = (run / "commander" / "metrics.jsonl").is_file()
    commander = read_metrics(run / "commander") if has_commander else []
    fig, axes = plt.subplots(1, 3 + has_commander, figsize=(4 * (3 + has_commander), 3.4))
    panels = [
        (axes[-3], stroker, [("eval/tip_error_mm", "mean"), ("eval/tip_error_mm_p99", "p99")],
         "(b) Stroker tip error", "mm"),
        (axes[-2], stroker, [("eval/angle_error_deg", "angle")], "(c) Stroker angle error",
         "deg"),
        (axes[-1], stroker, [("eval/euler_error_deg", "Euler")], "(d) pen Euler error", "deg"),
    ]
    if has_commander:
        panels.insert(0, (axes[0], commander, [("eval/l2", "L2 to target")], "(a) Commander",
                          "L2"))
    final = {}
    for ax, rows, keys, title, unit in panels:
        for key, label in keys:
            steps, values = curve(rows, key)
            if len(steps):
                ax.plot(steps, values, marker=".", label=label)
                final[key] = float(values[-1])
        ax.set_title(title)
        ax.set_xlabel("env steps")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
        if len(keys) > 1:
            ax.legend()
    steps, rel = curve(commander, "eval/rel_l2")
    if len(steps) and has_commander:
        twin = axes[0].twinx()
        twin.plot(steps, rel, color="tab:orange", alpha=0.6, label="rel-L2")
        twin.set_ylabel("rel-L2", color="tab:orange")
        final["eval/rel_l2"] = float(rel[-1])
    fig.tight_layout()
    fig.savefig(out / "fig4_training.png", dpi=120)
    plt.close(fig)
    return final


def stack_images(images: list[Image.Image], labels: list[str], path: Path) -> None:
    """Images one above the other, each with a caption line above it."""
    caption = 14
    width = max(im.width for im in images)
    height = sum(im.height + caption for im in images)
    sheet = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(sheet)
    y = 0
    for im, label in zip(images, labels, strict=True):
        draw.text((2, y), label, fill="black")
        sheet.paste(im.convert("RGB"), (0, y + caption))
        y += im.height + caption
    sheet.save(path)


def fig5(run: Path, out: Path, max_rows: int = 6) -> dict:
    """Sketches of the held-out targets at up to ``max_rows`` evaluations over training."""
    files = sorted((run / "commander").glob("sketches_*.png"))
    if not files:
        raise FileNotFoundError(f"no sketches_<step>.png under {run / 'commander'}")
    picks = sorted({round(i) for i in np.linspace(0, len(files) - 1, min(max_rows, len(files)))})
    chosen = [files[i] for i in picks]
    steps = [int(re.search(r"(\d+)", f.stem).group(1)) for f in chosen]
    stack_images([Image.open(f) for f in chosen], [f"step {s:,}" for s in steps],
                 out / "fig5_sketches_over_training.png")
    return {"steps": steps}


def run_eval(deployer: deploy.Deployer, spec: str, out: Path, limit: int,
             condition: str = "sim", sync: bool = True) -> deploy.Result:
    """One evaluation of ``deployer`` on ``limit`` targets of ``spec``, saved into ``out``."""
    targets = data.load(spec, size=deployer.commander.config.env.size, limit=limit)
    result = deployer.evaluate(targets, condition=condition, sync=sync)
    deploy.save(result, out, extra={"targets": spec})
    print(f"figures: {_caption(out.name, result.metrics)}", flush=True)
    return result


def summary(metrics: dict) -> dict:
    keys = ("n_targets", "rel_l2_imaginary", "rel_l2_real", "rel_l2_gap", "pos_error_mm",
            "angle_error_deg", "euler_error_deg", "drift_mm", "strokes_executed", "stopped",
            "sketches_per_s", "device")
    return {k: metrics[k] for k in keys if k in metrics}


def fig8(deployer: deploy.Deployer, out: Path, limit: int) -> dict:
    results, images, labels = {}, [], []
    for name, spec in UNSEEN.items():
        result = run_eval(deployer, spec, out / "eval" / Path(spec).stem, limit)
        results[name] = summary(result.metrics)
        images.append(result.grid())
        labels.append(_caption(name, result.metrics))
    stack_images(images, labels, out / "fig8_unseen.png")
    return results


def fig9(deployer: deploy.Deployer, out: Path, limit: int) -> dict:
    results, images, labels = {}, [], []
    for condition in FIG9_CONDITIONS:
        for sync in (True, False):
            name = condition + ("" if sync else " no sync")
            folder = condition + ("" if sync else "_nosync")
            result = run_eval(deployer, FIG9_TARGETS, out / "eval" / folder, limit, condition,
                              sync)
            results[name] = summary(result.metrics)
            images.append(result.grid())
            labels.append(_caption(name, result.metrics))
    stack_images(images, labels, out / "fig9_conditions.png")
    return results


def _caption(name: str, metrics: dict) -> str:
    return (f"{name}: rel-L2 imaginary {metrics['rel_l2_imaginary']:.3f}, "
            f"real {metrics['rel_l2_real']:.3f}")


def markdown(results: dict) -> str:
    lines = ["| figure | item | rel-L2 imaginary | rel-L2 real | tip error (mm) | angle (deg) "
             "| Euler (deg) |", "|---|---|---:|---:|---:|---:|---:|"]
    for fig in ("fig8", "fig9"):
        for name, m in results.get(fig, {}).items():
            lines.append(
                f"| {fig} | {name} | {m['rel_l2_imaginary']:.3f} | {m['rel_l2_real']:.3f} | "
                f"{m['pos_error_mm']:.2f} | {m['angle_error_deg']:.1f} | "
                f"{m['euler_error_deg']:.1f} |"
            )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", required=True, help="run dir with commander/ and stroker/")
    ap.add_argument("--out", type=Path, default=Path("experiments/results"))
    ap.add_argument("--only", default="4,5,8,9", help="comma-separated figure numbers")
    ap.add_argument("--limit", type=int, default=256, help="targets per evaluation")
    ap.add_argument("--sim", choices=SIMS,
                    help="simulator of figures 8 and 9 (default: mjx on a GPU, else mujoco)")
    ap.add_argument("--substeps", type=int, help="physics steps per stroke (default: Stroker's)")
    common.add_robot_argument(ap, "the run's Stroker of this arm (default: stroker/'s)")
    args = ap.parse_args(argv)
    try:
        ckpt = policy.resolve_checkpoint(args.ckpt)
        args.out.mkdir(parents=True, exist_ok=True)
        results = {"ckpt": str(ckpt), "robot": args.robot, "commit": git_commit()}
        only = set(args.only.split(","))
        unknown = only - {"4", "5", "8", "9"}
        if unknown:
            raise ValueError(f"unknown figure(s) {sorted(unknown)}; choose from 4, 5, 8, 9")
        if "4" in only:
            results["fig4"] = fig4(ckpt, args.out, args.robot)
        if "5" in only:
            results["fig5"] = fig5(ckpt, args.out)
        if only & {"8", "9"}:
            deployer = deploy.Deployer(policy.load_pair(ckpt, args.robot), rollout.RolloutConfig(
                sim=args.sim, n_substeps=args.substeps))
        if "8" in only:
            results["fig8"] = fig8(deployer, args.out, args.limit)
        if "9" in only:
            results["fig9"] = fig9(deployer, args.out, args.limit)
    except (FileNotFoundError, ValueError, CheckpointError) as err:
        print(f"figures: {err}", file=sys.stderr)
        return 2
    (args.out / "results.json").write_text(json.dumps(results, indent=2))
    (args.out / "results.md").write_text(markdown(results))
    print(f"figures: wrote {sorted(p.name for p in args.out.glob('fig*.png'))} and results.json "
          f"into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
