"""End-to-end demo: ``python -m ddhrl.cli.demo [--out DIR] [--seed S] [--data DIR] [--ckpt DIR]
[--train-tiny] [--sketches N] [--sim mjx|mujoco|kinematic] [--no-video] [--no-sketch]``.

Stage 1 (data): writes ``builtin_targets.png``, a grid of builtin target drawings, and, when the
shared data folder is present, ``shared_data.png`` with one row of drawings per format found
there.

Stage 2 (sketching; ``--no-sketch`` skips it): without ``--ckpt``, uses the models shipped in
``checkpoints/pretrained`` (``--train-tiny``, or no shipped models: trains the ``tiny``
Commander and Stroker presets into ``<out>/run`` instead, a while on a CPU; a run
already there is reused, never overwritten), then deploys them on ``--sketches`` builtin test
targets through the composed rollout (``ddhrl.deploy.deployer``, in physics: MJX on a GPU,
native MuJoCo on a CPU; ``--sim`` chooses, and ``--sim mjx`` on a CPU says on stderr that it
will be slow): ``<out>/sketch/`` gets ``metrics.json``,
``sketches.png`` (target | imaginary | real), one PNG per target and ``video.gif`` of the arm
drawing the first one.

Prints the path of every file it writes. Exits 2 with one line on bad data or checkpoints.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("demo")

import os

# MuJoCo reads MUJOCO_GL when it is first imported (see ddhrl.deploy.video).
os.environ.setdefault("MUJOCO_GL", "egl")

import argparse  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from ddhrl import data  # noqa: E402
from ddhrl.cli import common  # noqa: E402
from ddhrl.core import viz  # noqa: E402
from ddhrl.sac import driver  # noqa: E402

DEFAULT_DATA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data"
SHARED_ROWS = (
    ("stroke-3 npz", "quickdraw/quickdraw_345cat_stroke3.npz"),
    ("simplified", "quickdraw/simplified"),
    ("raw ndjson", "quickdraw/raw"),
    ("bitmap npy", "quickdraw/bitmap"),
    ("unipen 0-9", "eval/unipen_digits.npz"),
    ("unipen A-Z", "eval/unipen_uppercase.npz"),
    ("omniglot", "eval/omniglot_stroke3.npz"),
    ("hershey", "eval/hershey_stroke3.npz"),
)
"""(row label, path under the data folder) of each format shown."""


def builtin_grid(out: Path, seed: int, rows: int = 6, cols: int = 10) -> Path:
    """Grid of the first ``rows * cols`` evenly spaced builtin training targets."""
    targets = data.load("builtin", limit=rows * cols, seed=seed)
    return viz.save_grid(
        targets.images, out / "builtin_targets.png", cols=cols, labels=targets.labels
    )


def shared_data_grid(out: Path, data_dir: Path, per_row: int = 10) -> Path | None:
    """One row of ``per_row`` drawings per format present under ``data_dir``; None if none is."""
    row_labels, images, labels = [], [], []
    for name, relative in SHARED_ROWS:
        if not (data_dir / relative).exists():
            continue
        drawings = data.load(str(data_dir / relative), limit=per_row)
        blank = per_row - len(drawings)
        images.append(
            np.concatenate([drawings.images, np.zeros((blank, *drawings.images.shape[1:]))])
        )
        names = drawings.labels if drawings.labels is not None else [""] * len(drawings)
        labels += [*names, *[""] * blank]
        row_labels.append(name)
    if not images:
        return None
    return viz.save_grid(
        np.stack(images), out / "shared_data.png", labels=labels, row_labels=row_labels
    )


def has_checkpoint(run_dir: Path) -> bool:
    """Whether ``run_dir`` holds a finished orbax step (a directory named by its step)."""
    return run_dir.is_dir() and any(p.is_dir() and p.name.isdigit() for p in run_dir.iterdir())


def train_tiny(run: Path) -> None:
    """Train the ``tiny`` Commander and Stroker presets into ``run`` unless already there."""
    from ddhrl.cli.train_commander import PRESET_NOTES
    from ddhrl.commander import train as commander
    from ddhrl.stroker import train as stroker

    options = driver.RunOptions(out=run)
    for name, trainer in (("commander", commander), ("stroker", stroker)):
        if has_checkpoint(run / name):
            print(f"using the {name} in {run / name}")
            continue
        print(f"training the tiny {name} preset into {run / name}"
              + (f" ({PRESET_NOTES['tiny']})" if name == "commander" else ""))
        trainer.run(trainer.PRESETS["tiny"], options)


def sketch_stage(args: argparse.Namespace) -> int:
    from ddhrl.deploy import deployer as deploy
    from ddhrl.deploy import policy, rollout
    from ddhrl.deploy.video import VideoError

    ckpt = args.ckpt
    if ckpt is None and policy.PRETRAINED.is_dir() and not args.train_tiny:
        print(f"using the shipped models in {policy.PRETRAINED}")
        ckpt = policy.PRETRAINED
    if ckpt is None:
        ckpt = args.out / "run"
        train_tiny(ckpt)
    out = args.out / "sketch"
    deploy.check_out(out)
    config = rollout.RolloutConfig(sim=args.sim)
    common.say_if_slow("demo", config.sim)
    deployer = deploy.Deployer(policy.load_pair(ckpt), config)
    targets = data.load("builtin:test", limit=args.sketches, seed=args.seed)
    result = deployer.evaluate(targets)
    deploy.save(result, out, extra={"ckpt": str(ckpt), "targets": "builtin:test"})
    m = result.metrics
    print(f"sketched {m['n_targets']} builtin targets ({m['sim']}): rel-L2 imaginary "
          f"{m['rel_l2_imaginary']:.4f}, real {m['rel_l2_real']:.4f}; wrote {out}")
    if args.video:
        try:
            print(f"wrote {deployer.video(result, out / 'video.gif')}")
        except VideoError as error:
            print(f"demo: {error}", file=sys.stderr)
            return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m ddhrl.cli.demo", description=__doc__.split("\n")[0]
    )
    parser.add_argument("--out", type=Path, default=Path("demo"), help="output folder (demo/)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the builtin targets")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="shared data folder")
    parser.add_argument("--ckpt", type=Path, help="trained run (commander/, stroker/) to use")
    parser.add_argument("--train-tiny", action="store_true",
                        help="train the tiny presets even where shipped models exist (a check "
                             "that training runs: the tiny Commander sketches worse than a "
                             "blank page)")
    parser.add_argument("--sketches", type=int, default=4, help="targets to sketch")
    common.add_sim_arguments(parser)
    parser.add_argument("--no-video", dest="video", action="store_false")
    parser.add_argument("--no-sketch", dest="sketch", action="store_false",
                        help="stage 1 (data grids) only")
    args = parser.parse_args(argv)

    def run() -> int:
        print(f"wrote {builtin_grid(args.out, args.seed)}")
        shared = shared_data_grid(args.out, args.data)
        print(f"wrote {shared}" if shared else f"no shared data at {args.data}; skipped its grid")
        return sketch_stage(args) if args.sketch else 0

    return common.cli("demo", run,
                        interrupted="stopped part way; run it again to finish")


if __name__ == "__main__":
    sys.exit(main())
