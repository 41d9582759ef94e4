"""Where a result came from: the checkout's commit and the command line that made it, recorded
beside the numbers (``ddhrl.eval``'s ``metrics.json``, the experiments' JSON) so that a result
file says how to make it again."""

from __future__ import annotations

import os
import shlex
import subprocess
from pathlib import Path

_CHECKOUT = Path(__file__).resolve().parents[2]


def git_commit() -> str:
    """The checkout's commit (``+dirty`` with uncommitted changes to tracked files);
    ``DDHRL_COMMIT`` overrides it, for copies of the tree whose ``.git`` is stale or absent (the
    GPU ``device``); "unknown" outside a git checkout."""
    if os.environ.get("DDHRL_COMMIT"):
        return os.environ["DDHRL_COMMIT"]
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True, cwd=_CHECKOUT)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, cwd=_CHECKOUT).stdout.strip()
        return out.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def command_line(module: str, argv: list[str]) -> str:
    """``python -m MODULE ARGV...`` quoted as a shell would need it typed."""
    return shlex.join(["python", "-m", module, *argv])
