"""The design card's notebook (``experiments/sketch_demo.ipynb``) and its headless runner
``ddhrl.cli.notebook`` (``make notebook``), which needs no Jupyter."""

from __future__ import annotations

import ast
import importlib
import importlib.util
import json
import re

import pytest

from ddhrl.cli import notebook

DEMO = notebook.NOTEBOOK


def _write_notebook(path, *cells: str, markdown: str = "# a title"):
    notebook_json = {"cells": [{"cell_type": "markdown", "source": [markdown]}]
                     + [{"cell_type": "code", "source": [cell]} for cell in cells],
                     "metadata": {}, "nbformat": 4, "nbformat_minor": 5}
    path.write_text(json.dumps(notebook_json))
    return path


def test_the_notebooks_cells_parse_and_import_only_modules_that_exist():
    cells = notebook.code_cells(DEMO)
    assert cells
    for source in cells:
        tree = ast.parse(source)  # a SyntaxError fails the test
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                for alias in node.names:
                    assert importlib.util.find_spec(alias.name), alias.name
            elif isinstance(node, ast.ImportFrom):
                module = importlib.import_module(node.module)
                for alias in node.names:
                    assert hasattr(module, alias.name) or importlib.util.find_spec(
                        f"{node.module}.{alias.name}"), f"from {node.module} import {alias.name}"


def test_the_notebooks_intro_names_only_folders_make_demo_writes():
    intro = "".join(json.loads(DEMO.read_text())["cells"][0]["source"])
    # make demo writes demo/*.png and demo/sketch/; demo/run only with --train-tiny.
    for sentence in re.split(r"(?<=[.;:)])\s", intro):
        if "`make demo`" in sentence and "demo/run" in sentence:
            pytest.fail(f"the intro says plain make demo writes demo/run: {sentence!r}")
    assert "make demo ARGS=--train-tiny" in intro and "make notebook" in intro


def test_the_runner_runs_cells_in_order_and_saves_their_figures(tmp_path, capsys):
    path = _write_notebook(
        tmp_path / "nb.ipynb",
        "import matplotlib.pyplot as plt\nvalue = 2\nprint('first', value)",
        "fig, ax = plt.subplots()\nax.plot([0, value])\nplt.show()",
        "plt.figure()\nprint('left open')",
    )
    out = tmp_path / "figures"
    assert notebook.main([str(path), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.index("first 2") < printed.index("left open")
    assert sorted(p.name for p in out.iterdir()) == ["cell02_fig1.png", "cell03_fig1.png"]
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in out.iterdir())


def test_a_failing_cell_or_a_bad_file_is_one_line_and_exit_2(tmp_path, capsys):
    path = _write_notebook(tmp_path / "nb.ipynb", "x = 1", "raise RuntimeError('no ink')")
    assert notebook.main([str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err == "notebook: nb.ipynb cell 2: RuntimeError: no ink\n"
    (tmp_path / "broken.ipynb").write_text("{not json")
    assert notebook.main([str(tmp_path / "broken.ipynb"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("notebook: cannot read notebook") and err.count("\n") == 1


def test_the_design_cards_notebook_runs_headless_with_the_shipped_models(tmp_path, monkeypatch):
    for name, value in {"DDHRL_CKPT": "pretrained", "DDHRL_TARGETS": "2",
                        "DDHRL_SIM": "kinematic"}.items():
        monkeypatch.setenv(name, value)
    monkeypatch.chdir(notebook.ROOT)
    out = tmp_path / "notebook"
    assert notebook.main([str(DEMO), "--out", str(out)]) == 0
    figures = sorted(p.name for p in out.iterdir())
    assert len(figures) == 2 and all(name.endswith("_fig1.png") for name in figures)
