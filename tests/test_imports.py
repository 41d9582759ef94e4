"""Imports: quiet (MJX's note about its optional Warp backend included), no CLI module under the
library, and no MuJoCo before a command line has chosen its OpenGL backend."""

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


def test_the_library_imports_no_command_line_module():
    """Deployment and training are library modules: none of them pulls in a CLI."""
    code = ("import sys, ddhrl.rollout, ddhrl.policy, ddhrl.commander, ddhrl.stroker, "
            "ddhrl.training, ddhrl.native; "
            "print(sorted(m for m in sys.modules if m in CLI))")
    cli = {"ddhrl.train_commander", "ddhrl.train_stroker", "ddhrl.eval", "ddhrl.demo"}
    done = subprocess.run([sys.executable, "-c", f"CLI = {sorted(cli)!r}; {code}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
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
