"""Which change of a drawing condition stops a pair's sketches: the condition whole, then each of
its physics fields alone on the training scene.

    python -m experiments.paper.condition_probe --ckpt scratch --robot panda \
        --condition marker_whiteboard [--limit 16] [--out experiments/results/X.json]

Every row deploys the pair (native MuJoCo, sync) on the same ``--limit`` Quick, Draw! test
targets and reports real rel-L2, the share of sketches a protective stop ended, and by which
cause.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ddhrl import data
from ddhrl.deploy import deployer as deploy
from ddhrl.deploy import policy, rollout
from ddhrl.stroker import conditions
from experiments.common import machine_info, print_table, write_json

QUICKDRAW_TEST = "data:quickdraw/quickdraw_345cat_stroke3.npz:test"
PHYSICS_FIELDS = ("pen_stiffness", "contact_friction", "contact_timeconst", "surface_height")


def variants(name: str) -> dict[str, conditions.DrawingCondition]:
    """Condition ``name`` whole, then each physics field it sets alone on the training scene."""
    whole, scene = conditions.get(name), conditions.CONDITIONS["sim"]
    out = {name: whole}
    for field in PHYSICS_FIELDS:
        value = getattr(whole, field)
        if value != getattr(scene, field):
            out[f"only {field}={value:g}"] = dataclasses.replace(
                scene, description=f"the training scene with {name}'s {field}", **{field: value})
    return out


def probe(deployer: deploy.Deployer, targets, name: str) -> list[dict]:
    rows = []
    for label, condition in variants(name).items():
        metrics = deployer.evaluate(targets, condition=condition).metrics
        rows.append({"condition": label, "rel_l2_real": metrics["rel_l2_real"],
                     "stopped": metrics["stopped"],
                     **{k: metrics[k] for k in metrics if k.startswith("stopped_by_")}})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m experiments.paper.condition_probe",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--ckpt", default="pretrained")
    ap.add_argument("--robot", default=None, help="the pair's Stroker of this arm")
    ap.add_argument("--condition", required=True, choices=sorted(conditions.CONDITIONS))
    ap.add_argument("--targets", default=QUICKDRAW_TEST)
    ap.add_argument("--limit", type=int, default=16)
    ap.add_argument("--out", type=Path, default=Path("runs/condition_probe.json"))
    args = ap.parse_args(argv)
    commander, stroker = policy.load_pair(args.ckpt, args.robot)
    targets = data.load(args.targets, size=commander.config.env.size, limit=args.limit).images
    deployer = deploy.Deployer(policy.Pair(commander, stroker), rollout.RolloutConfig(sim="mujoco"))
    rows = probe(deployer, targets, args.condition)
    print_table(rows, list(rows[0]))
    meta = {**machine_info(), "ckpt": args.ckpt, "robot": stroker.config.env.robot,
            "targets": args.targets, "limit": args.limit,
            "command": " ".join(["python -m experiments.paper.condition_probe",
                                 *(argv if argv is not None else sys.argv[1:])])}
    write_json(args.out, {"meta": meta, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
