"""Run a notebook headless, without Jupyter.

    python -m ddhrl.cli.notebook [NOTEBOOK] [--out DIR]

``make notebook`` runs ``experiments/sketch_demo.ipynb``, figures into ``runs/notebook/``. The
notebook's code cells run in order in one namespace, in this process, with matplotlib's Agg
backend; each figure a cell shows (``plt.show()``) or leaves open is saved as
``<out>/cell<NN>_fig<K>.png``, the printed text goes to stdout as it would under Jupyter. A
cell that raises stops the run: one line naming the cell on stderr, exit 2. The design card's
entry point thus runs where Jupyter is not installed, and its test needs nothing else.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "experiments" / "sketch_demo.ipynb"
OUT = Path("runs") / "notebook"


class NotebookError(Exception):
    """A notebook that cannot be read or whose cell fails, in one line."""


def code_cells(path: Path) -> list[str]:
    """The source of every code cell of the notebook at ``path``, in order."""
    try:
        notebook = json.loads(Path(path).read_text())
        cells = notebook["cells"]
        return ["".join(cell["source"]) for cell in cells if cell["cell_type"] == "code"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise NotebookError(f"cannot read notebook {path}: {error}") from error


def run_notebook(path: Path, out: Path) -> list[Path]:
    """Execute the code cells of ``path`` (see the module docstring); the figures saved."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    saved: list[Path] = []
    namespace: dict = {"__name__": "__main__"}
    show = plt.show
    for number, source in enumerate(code_cells(path), start=1):

        def save_open_figures(*_, number=number, **__):
            for k, fig_number in enumerate(plt.get_fignums(), start=1):
                figure = out / f"cell{number:02d}_fig{k}.png"
                plt.figure(fig_number).savefig(figure, dpi=100)
                saved.append(figure)
            plt.close("all")

        plt.show = save_open_figures
        try:
            exec(compile(source, f"{path.name} cell {number}", "exec"), namespace)
            save_open_figures()
        except Exception as error:
            raise NotebookError(f"{path.name} cell {number}: {type(error).__name__}: "
                                f"{error}") from error
        finally:
            plt.show = show
    return saved


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ddhrl.cli.notebook",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("notebook", nargs="?", type=Path, default=NOTEBOOK,
                    help=f"the notebook (default {NOTEBOOK.relative_to(ROOT)})")
    ap.add_argument("--out", type=Path, default=OUT, help=f"figures folder (default {OUT})")
    args = ap.parse_args(argv)
    out = args.out.resolve()
    try:
        figures = run_notebook(args.notebook.resolve(), out)
    except NotebookError as error:
        print(f"notebook: {error}", file=sys.stderr)
        return 2
    for figure in figures:
        print(f"wrote {figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
