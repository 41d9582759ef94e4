"""The image-target options that ``ddhrl.eval`` and ``ddhrl.export`` share
(``ddhrl.data.preprocess``).

``add_arguments(ap)`` adds ``--contrast P``, ``--edges``, ``--edge-sigma PX``,
``--edge-thresholds LOW,HIGH`` and ``--invert auto|yes|no``; ``load_image(args, size)`` is the
target an image file of ``--targets`` makes with them (``None`` for any other spec, refused with
a ``ValueError`` if one of these options was given: they prepare one image file), with the
picture of each stage to write (``write_stages``). An image file is prepared even without the
options (the defaults load it as ``ddhrl.data.load`` does), so its stages are always pictured.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddhrl.data import DataError, Drawings, images, preprocess

OPTIONS = ("--contrast", "--edges", "--edge-sigma", "--edge-thresholds", "--invert")


def add_arguments(ap: argparse.ArgumentParser) -> None:
    group = ap.add_argument_group(
        "an image file as the target (ddhrl.data.preprocess; each stage pictured in --out)")
    defaults = preprocess.Preprocess()
    group.add_argument("--contrast", type=float, metavar="P",
                       help="stretch the grey levels: the P-th percentile black, the "
                            "(100 - P)-th white (default 0: no stretch; 2 suits a photo)")
    group.add_argument("--edges", action="store_true",
                       help="for a photo: draw its Canny-like edge map, not its dark areas")
    group.add_argument("--edge-sigma", type=float, metavar="PX",
                       help=f"with --edges: the blur before the gradient, px at twice the "
                            f"target's size (default {defaults.sigma:g})")
    group.add_argument("--edge-thresholds", metavar="LOW,HIGH",
                       help=f"with --edges: the hysteresis thresholds, fractions of the "
                            f"strongest gradient (default {defaults.low:g},{defaults.high:g})")
    group.add_argument("--invert", choices=preprocess.INVERT,
                       help="make the ink bright: auto (the default: when the paper, the "
                            "border's median, is light), yes (dark ink on light paper), no")


def options(args: argparse.Namespace) -> tuple[preprocess.Preprocess, list[str]]:
    """``(Preprocess of args, the options of OPTIONS given)``, checked."""
    given = [name for name in OPTIONS
             if getattr(args, name[2:].replace("-", "_")) not in (None, False)]
    if not args.edges and ({"--edge-sigma", "--edge-thresholds"} & set(given)):
        raise ValueError("--edge-sigma and --edge-thresholds shape the edges of --edges; "
                         "add --edges or drop them")
    fields = {}
    if args.contrast is not None:
        fields["contrast"] = args.contrast
    if args.edge_sigma is not None:
        fields["sigma"] = args.edge_sigma
    if args.edge_thresholds is not None:
        try:
            low, high = (float(x) for x in args.edge_thresholds.split(","))
        except ValueError:
            raise ValueError(f"--edge-thresholds must be LOW,HIGH, got "
                             f"{args.edge_thresholds!r}") from None
        fields.update(low=low, high=high)
    if args.invert is not None:
        fields["invert"] = args.invert
    return preprocess.Preprocess(edges=args.edges, **fields).check(), given


def check(args: argparse.Namespace) -> None:
    """The options checked before any work (``load_image`` checks them again)."""
    options(args)


def load_image(args: argparse.Namespace, size: int
               ) -> tuple[Drawings, preprocess.Prepared] | None:
    """``(the one target of size px, its stages)`` when ``--targets`` is an image file (any
    file, given a preprocessing option: a text file is then refused as not an image), else
    ``None``; ``DataError`` for an unreadable file or one with no ink left."""
    prep, given = options(args)
    path = preprocess.image_file(args.targets)
    if path is None or not (given or preprocess.is_image_name(path)):
        if given:
            verb = "prepares" if len(given) == 1 else "prepare"
            raise ValueError(f"{', '.join(given)} {verb} one image file (PNG or JPEG); "
                             f"--targets {args.targets} is not one")
        return None
    prepared = preprocess.prepare(path, size, prep, name=str(path))
    if images.is_blank(prepared.canvas[None])[0]:
        raise DataError(f"{path}: no ink left after preprocessing (no pixel reaches "
                        f"{images.BLANK_INK}); try --invert or --edges")
    drawings = Drawings(images=prepared.canvas[None], labels=None, source=args.targets,
                        available=1, dropped=0)
    return drawings, prepared


def write_stages(prepared: preprocess.Prepared | None, folder: Path) -> list[Path]:
    """The stage pictures into ``folder`` (nothing without a prepared image)."""
    return [] if prepared is None else preprocess.save_stages(prepared, folder)
