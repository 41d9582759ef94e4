"""A command interrupted while it starts up ends with one line, not an import's traceback.

``quiet_until_ready(name)`` goes first in a command's ``__main__`` module, before its heavy
imports (JAX, MuJoCo, orbax take seconds): until ``ddhrl.cli.common.cli`` takes over the signals,
Ctrl-C or SIGTERM prints ``NAME: interrupted while starting; nothing was written`` and exits
130 or 143. Standard library only, so that it is in place at once.
"""

from __future__ import annotations

import os
import signal
import sys


def quiet_until_ready(name: str) -> None:
    """Ctrl-C and SIGTERM end the process at once with one line (nothing has run yet)."""

    def stop(signum, frame):
        sys.stderr.write(f"{name}: interrupted while starting; nothing was written\n")
        sys.stderr.flush()
        os._exit(128 + signum)

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
