"""Imports: quiet (MJX's note about its optional Warp backend included), no CLI module under the
library, and no MuJoCo before a command line has chosen its OpenGL backend."""

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_importing_ddhrl_prints_nothing():
    done = subprocess.run(
        [sys.executable, "-c", "import ddhrl.eval, ddhrl.train_stroker, ddhrl.train_commander"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
    assert "warp" not in done.stderr


CLI = {"ddhrl.train_commander", "ddhrl.train_stroker", "ddhrl.eval", "ddhrl.demo",
       "ddhrl.export"}
"""The command-line modules: nothing in the library imports them."""


def imported_modules(path: Path) -> set[str]:
    """Every ``ddhrl`` module ``path`` imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return {n for n in names if n == "ddhrl" or n.startswith("ddhrl.")}


def library_files():
    for path in sorted((ROOT / "ddhrl").rglob("*.py")):
        module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
        if module not in CLI:
            yield module.removesuffix(".__init__"), path


def test_the_library_imports_no_command_line_module():
    """Deployment and training are library modules: none of them pulls in a CLI."""
    offenders = {module: sorted(imported_modules(path) & CLI) for module, path in library_files()}
    assert {m: cli for m, cli in offenders.items() if cli} == {}


def test_sac_imports_no_env():
    """SAC is generic: the env hands it what it needs (e.g. its feature function)."""
    offenders = {
        module: sorted(n for n in imported_modules(path) if n.startswith("ddhrl.envs"))
        for module, path in library_files() if module.startswith("ddhrl.sac")
    }
    assert {m: envs for m, envs in offenders.items() if envs} == {}
    done = subprocess.run(
        [sys.executable, "-c", "import sys, ddhrl.sac; print(sorted(m for m in sys.modules "
         "if m.startswith('ddhrl.envs')))"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_the_package_leaves_mujoco_unimported_until_a_cli_sets_mujoco_gl():
    """MuJoCo reads MUJOCO_GL once, when first imported: ``python -m ddhrl.demo`` imports the
    package ``ddhrl`` before its own module sets MUJOCO_GL, so the package must not import it."""
    code = "import os, sys, ddhrl; print('mujoco' in sys.modules)"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
