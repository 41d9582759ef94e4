"""Imports: the packages' rules (deployment never imports a trainer, nothing imports a command
line or the studio, no import loops), quiet imports (MJX's note about its optional Warp backend
included), and no MuJoCo before a command line has chosen its OpenGL backend."""

import ast
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PACKAGES = ("core", "data", "sac", "commander", "stroker", "deploy", "recipes", "cli", "studio")
ALLOWED = {
    "core": set(),
    "data": {"core"},
    "sac": {"core"},
    "commander": {"core", "data", "sac"},
    "stroker": {"core", "sac"},
    "deploy": {"core", "data", "sac", "commander", "stroker"},
    "recipes": {"core", "data", "sac", "commander", "stroker", "deploy"},
    "cli": set(PACKAGES) - {"studio"},
    "studio": set(PACKAGES) - {"cli"},
}
"""Which packages each package may import: a layered order, so no loop between packages. The
commands and the studio are the two front ends: neither imports the other."""
TRAINERS = {"ddhrl.commander.train", "ddhrl.stroker.train", "ddhrl.sac.driver"}
"""What only training needs: deployment (loading actors, sketching, exporting) never imports it."""
ENTRY_POINTS = {"ddhrl.eval", "ddhrl.export"}
"""Thin ``__main__`` modules outside ``ddhrl.cli``, kept for the names the design card and the
docs use."""


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def imported_modules(path: Path) -> set[str]:
    """Every ``ddhrl`` module ``path`` imports, at the top or inside a function."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{alias.name}" for alias in node.names}
    return {n for n in names if n.startswith("ddhrl.")}


MODULES = {module_name(p): p for p in sorted((ROOT / "ddhrl").rglob("*.py"))}
IMPORTS = {m: {n for n in imported_modules(p) if n in MODULES} for m, p in MODULES.items()}


def package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 2 or parts[-1] in PACKAGES else None


def test_every_module_lives_in_a_package():
    loose = {m for m in MODULES if package_of(m) is None} - ENTRY_POINTS - {"ddhrl"}
    assert loose == set()


def test_packages_import_only_the_layers_below():
    offenders = {}
    for module, imported in IMPORTS.items():
        package = package_of(module)
        if package is None:
            continue
        bad = {n for n in imported if package_of(n) not in ALLOWED[package] | {package}}
        if bad:
            offenders[module] = sorted(bad)
    assert offenders == {}


def test_deployment_imports_no_trainer():
    """Loading an actor and sketching with it pull in no discriminator, run driver or replay."""
    offenders = {m: sorted(i & TRAINERS) for m, i in IMPORTS.items()
                 if package_of(m) == "deploy" and i & TRAINERS}
    assert offenders == {}
    done = subprocess.run(
        [sys.executable, "-c", "import sys, ddhrl.deploy.rollout, ddhrl.deploy.deployer, "
         "ddhrl.deploy.policy; print(sorted(m for m in sys.modules if m in "
         f"{sorted(TRAINERS | {'ddhrl.commander.discriminator'})}))"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_nothing_outside_the_commands_imports_a_command():
    commands = {m for m in MODULES if package_of(m) == "cli"} - {"ddhrl.cli", "ddhrl.cli.common",
                                                                 "ddhrl.cli.interrupts"}
    offenders = {m: sorted(i & commands) for m, i in IMPORTS.items()
                 if m not in ENTRY_POINTS and i & commands and package_of(m) != "cli"}
    assert offenders == {}
    for path in sorted((ROOT / "experiments").rglob("*.py")) + sorted(ROOT.glob("tests/*.py")):
        used = imported_modules(path) & commands
        assert path.parent.name == "tests" or not used, (path, used)


def test_nothing_outside_the_studio_imports_it_and_the_library_needs_no_web_layer():
    studio = {m for m in MODULES if package_of(m) == "studio"}
    offenders = {m: sorted(i & studio) for m, i in IMPORTS.items()
                 if i & studio and package_of(m) != "studio"}
    assert offenders == {}
    done = subprocess.run(
        [sys.executable, "-c", "import sys, ddhrl.deploy.deployer, ddhrl.deploy.trajectory, "
         "ddhrl.cli.eval, ddhrl.cli.export; print(sorted(m for m in sys.modules if "
         "m.split('.')[0] in ('starlette', 'uvicorn', 'httpx')))"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_no_import_loop_between_modules():
    """Top-level imports only (a function's own import runs after its module has loaded)."""
    top = {}
    for module, path in MODULES.items():
        names = set()
        for node in ast.parse(path.read_text()).body:
            if isinstance(node, ast.ImportFrom) and node.module:
                names |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
            elif isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
        top[module] = {n for n in names if n in MODULES and n != module}
    state: dict[str, int] = {}

    def visit(module, trail):
        if state.get(module) == 1:
            raise AssertionError(" -> ".join(trail[trail.index(module):] + [module]))
        if state.get(module) == 2:
            return
        state[module] = 1
        for n in sorted(top[module]):
            if n != package_of(n) and not module.startswith(n + "."):
                visit(n, trail + [module])
        state[module] = 2

    for module in MODULES:
        visit(module, [])


def test_sac_imports_no_env():
    """SAC is generic: the env hands it what it needs (e.g. its feature function)."""
    done = subprocess.run(
        [sys.executable, "-c", "import sys, ddhrl.sac.train, ddhrl.sac.driver; print(sorted(m "
         "for m in sys.modules if m.startswith(('ddhrl.commander', 'ddhrl.stroker'))))"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"


def test_importing_ddhrl_prints_nothing():
    done = subprocess.run(
        [sys.executable, "-c", "import ddhrl.eval, ddhrl.cli.eval, ddhrl.cli.train_stroker, "
         "ddhrl.cli.train_commander"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout == ""
    assert "warp" not in done.stderr


def test_the_package_leaves_mujoco_unimported_until_a_cli_sets_mujoco_gl():
    """MuJoCo reads MUJOCO_GL once, when first imported: ``python -m ddhrl.cli.demo`` imports the
    package ``ddhrl`` before its own module sets MUJOCO_GL, so the package must not import it."""
    code = "import os, sys, ddhrl, ddhrl.cli; print('mujoco' in sys.modules)"
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"
