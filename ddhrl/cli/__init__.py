"""The command lines, each ``python -m ddhrl.cli.<name>``: thin shells over the library that
turn bad input into one line on stderr and exit 2 (``common.cli``).

* ``train_commander``: train the Commander (§III-C, §IV-A).
* ``train_stroker``: train the Stroker (§III-D, §IV-A).
* ``eval``: deploy a trained pair on targets and measure it (§III-E, §IV-B); also
  ``python -m ddhrl.eval``.
* ``demo``: data grids, then a shipped or a quickly trained pair sketching builtin targets.
* ``export``: one deployed sketch as a robot program, a trajectory, SVG or G-code.
* ``policy``: a trained pair's actors exported for deployment.
* ``recipes``: the named recipes: list, train one, reproduce a shipped pair.
* ``notebook``: a notebook run headless (the design card's demo notebook).
* ``common``: what the commands share: the trainers' flags and the error handling.
* ``interrupts``: one line, not a traceback, for an interrupt during start-up.
"""
