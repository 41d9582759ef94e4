"""Export a trained pair's actors for deployment (``ddhrl.deploy.policy``).

    python -m ddhrl.cli.policy export RUN DEST [--force]

``RUN`` holds ``commander/`` and ``stroker/`` run directories (or is one of them); ``DEST`` gets
each policy's ``config.json`` and ``actor.msgpack``, a few MB, loadable like the run itself.
``DEST`` is replaced whole, so it must be absent, empty or an earlier export (or ``--force``).
"""

from __future__ import annotations

if __name__ == "__main__":  # before the heavy imports: an interrupt while they load is one line
    from ddhrl.cli.interrupts import quiet_until_ready

    quiet_until_ready("policy")

import argparse
import signal
import sys
from pathlib import Path

from ddhrl.core.checkpoint import (
    CONFIG_FILE,
    CheckpointError,
)
from ddhrl.deploy.policy import export_pair, export_run


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.cli.policy",
                                 description="Export a trained pair's actors for deployment.")
    sub = ap.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write DEST/{commander,stroker}/ from pair RUN, or "
                                           "DEST/ from one trainer's run directory")
    export.add_argument("run", help="run dir with commander/ and stroker/, or one of them")
    export.add_argument("dest", type=Path, help="absent, empty, or an earlier export, which "
                                                "is replaced whole; never inside RUN")
    export.add_argument("--force", action="store_true",
                        help="replace DEST even if it holds other files")
    args = ap.parse_args(argv)
    single = (Path(args.run) / CONFIG_FILE).is_file()
    signal.signal(signal.SIGINT, signal.default_int_handler)  # from quiet_until_ready's
    try:
        dest = (export_run if single else export_pair)(args.run, args.dest, args.force)
        size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    except (CheckpointError, ValueError) as error:
        print(f"policy: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # e.g. DEST's folder unreadable
        print(f"policy: cannot export to {args.dest}: {error.strerror or error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # each actor is staged and renamed in: none is half written
        print(f"policy: interrupted; {args.dest} holds no half-written actor", file=sys.stderr)
        return 130
    print(f"policy: exported {args.run} to {dest} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
