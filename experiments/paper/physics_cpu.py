"""A pair in physics on a CPU (native MuJoCo): the Stroker's 10,000 goals and the deployments.

    python -m experiments.paper.physics_cpu [--ckpt pretrained] [--limit 256]
        [--out experiments/results/physics_cpu] [--work runs/physics_cpu]
        [--only stroker|deploy] [--conditions NAME...] [--refine N]

1. The Stroker alone: 256 arms x 40 consecutive random goals (10,240) from random initial
   poses, an unsafe stroke restarting its arm (``experiments.paper.strokers.goal_windows``), by
   10-stroke window: ``stroker.json``.
2. The pair deployed (``ddhrl.deploy.deployer``, native MuJoCo) on ``--limit`` Quick, Draw! test
   targets and as many UNIPEN digits, in every drawing condition, with and without sync,
   protective stops on: ``deploy.json``, and ``quickdraw_test_sketches.png`` (the first 16
   Quick, Draw! targets in the training scene, with sync: target | imaginary | real).
   ``--conditions`` keeps some conditions; ``--refine N`` deploys with the Commander's plans
   refined (``ddhrl.commander.refine``), inking strokes as the arm does in each condition
   (``ddhrl.deploy.deployer.with_ink_timing``).

Both tables go into ``results.md``, generated from the JSON. The eval outputs (images, per-target
CSVs) stay under ``--work``. Needs the data root (``ddhrl.data.root()``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from ddhrl import data
from ddhrl.commander import refine
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import conditions
from experiments.common import machine_info, write_json
from experiments.paper.strokers import TEST_GOAL_SEED, goal_windows, load_stroker

TARGETS = {
    "quickdraw_test": "data:quickdraw/quickdraw_345cat_stroke3.npz:test",
    "unipen_digits": "data:eval/unipen_digits.npz",
}
DEPLOY_KEYS = ("rel_l2_imaginary", "rel_l2_real", "rel_l2_gap", "rel_l2_blur_real",
               "chamfer_px_real", "pos_error_mm",
               "angle_error_deg", "euler_error_deg", "strokes_executed", "stopped",
               *(f"stopped_by_{c}" for c in deploy.STOP_CAUSES), "sketches_per_s")
STROKER_KEYS = ("strokes", "tip_error_mm", "tip_error_mm_p99", "over_half_pixel",
                "angle_error_deg", "euler_error_deg", "unsafe")


def deployments(ckpt: str, limit: int, work: Path, names=tuple(conditions.CONDITIONS),
                refine_steps: int = 0) -> list[dict]:
    pair = policy.load_pair(ckpt)
    config = rollout.RolloutConfig(
        sim="mujoco", refine=refine.RefineConfig(steps=refine_steps) if refine_steps else None)
    # A refined plan inks strokes as the arm does in each condition (the pen lands and lifts
    # part way along a stroke): measured per condition, as ``ddhrl.eval --refine`` does.
    # Unrefined, one Deployer serves every condition (a condition is an argument of its rollout).
    shared = None if refine_steps else deploy.Deployer(pair, config)
    deployers = {c: shared or deploy.Deployer(pair, deploy.with_ink_timing(pair, config, c))
                 for c in names}
    rows = []
    for name, spec in TARGETS.items():
        targets = data.load(spec, size=pair.commander.config.env.size, limit=limit)
        for condition in names:
            deployer = deployers[condition]
            for sync in (True, False):
                result = deployer.evaluate(targets, condition=condition, sync=sync)
                deploy.save(result, work / f"{name}_{condition}{'' if sync else '_nosync'}",
                             extra={"ckpt": ckpt, "targets": spec})
                m = result.metrics
                print(f"physics_cpu: {name} {condition}{'' if sync else ' no sync'}: rel-L2 "
                      f"imaginary {m['rel_l2_imaginary']:.4f} real {m['rel_l2_real']:.4f}, "
                      f"stopped {m['stopped']:.3f}", flush=True)
                rows.append({"targets": name, "condition": condition, "sync": sync,
                             "n_targets": result.metrics["n_targets"], "refine": refine_steps,
                             "refine_landing": result.metrics["refine_landing"],
                             "refine_lifting": result.metrics["refine_lifting"],
                             **{k: result.metrics[k] for k in DEPLOY_KEYS}})
    return rows


def _cell(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return f"{value:.3f}" if isinstance(value, float) else str(value)


def markdown(title: str, rows: list[dict], keys) -> str:
    lines = [f"### {title}", "", "| " + " | ".join(keys) + " |",
             "|" + "---|" * len(keys)]
    # Rows written before a key existed show "-" there.
    lines += ["| " + " | ".join(_cell(row.get(k, "-")) for k in keys) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.physics_cpu")
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--limit", type=int, default=256)
    ap.add_argument("--out", type=Path, default=Path("experiments/results/physics_cpu"))
    ap.add_argument("--work", type=Path, default=Path("runs/physics_cpu"))
    ap.add_argument("--only", choices=("stroker", "deploy"), help="one of the two parts")
    ap.add_argument("--conditions", nargs="+", choices=sorted(conditions.CONDITIONS),
                    default=list(conditions.CONDITIONS), help="deploy in these conditions")
    ap.add_argument("--refine", type=int, default=0, metavar="N",
                    help="deploy with the Commander's plans refined by N gradient steps")
    args = ap.parse_args(argv)
    meta = {**machine_info(), "ckpt": args.ckpt, "command": " ".join(["python -m",
            "experiments.paper.physics_cpu", *(argv if argv is not None else sys.argv[1:])])}
    parts, commits = [], []
    if args.only in (None, "stroker"):
        rows, overall = goal_windows(load_stroker(args.ckpt), "mujoco", arms=256, strokes=40)
        write_json(args.out / "stroker.json", {
            "meta": {**meta, "sim": "mujoco", "arms": 256, "strokes": 40, "seed": TEST_GOAL_SEED},
            "rows": rows, "all": overall})
    if args.only in (None, "deploy"):
        rows = deployments(args.ckpt, args.limit, args.work, args.conditions, args.refine)
        write_json(args.out / "deploy.json", {"meta": meta, "rows": rows})
        # The README's picture: the first 16 Quick, Draw! targets in the training scene, synced.
        shutil.copy(args.work / "quickdraw_test_sim" / "sketches.png",
                    args.out / "quickdraw_test_sketches.png")
    if (args.out / "stroker.json").is_file():
        result = json.loads((args.out / "stroker.json").read_text())
        parts.append(markdown("Stroker, 256 arms x 40 goals, native MuJoCo",
                              [*result["rows"], result["all"]], STROKER_KEYS))
        commits.append(f"Stroker part at commit {result['meta']['commit']}")
    if (args.out / "deploy.json").is_file():
        deployed = json.loads((args.out / "deploy.json").read_text())
        parts.append(markdown("Deployed pair, native MuJoCo", deployed["rows"],
                              ("targets", "condition", "sync", "n_targets", "refine",
                               "refine_landing", "refine_lifting", *DEPLOY_KEYS)))
        commits.append(f"deployments at {deployed['meta']['commit']}")
    header = (f"Generated by `python -m experiments.paper.physics_cpu` from the JSON beside this "
              f"file (device {meta['device']}; {', '.join(commits)}).\n\n")
    (args.out / "results.md").write_text(header + "\n".join(parts))
    print(f"physics_cpu: wrote {args.out / 'results.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
