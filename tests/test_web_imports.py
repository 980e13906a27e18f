"""The UI is a pure bus client: nothing under web/ imports the controller or the simulator, directly
(the AST of every web/*.py) or through what it imports (a fresh interpreter importing every web
module loads no ``controller`` or ``sim`` module). Both names count: the installed one
(``seiko_teleop.controller``) and the folder's plain one."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

from conftest import SUBPROCESS_HANG_S

WEB = Path(__file__).resolve().parents[1] / "web"
FORBIDDEN = ("controller", "sim")
NAMESPACE = "seiko_teleop."          # the installed name of the project's packages (pyproject.toml)


def _package(module: str) -> str:
    """The project package a module name belongs to, under either name ("seiko_teleop.sim.x" → "sim")."""
    return module.removeprefix(NAMESPACE).split(".")[0]


def _imported(tree: ast.AST) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # each name as module.name: ``from seiko_teleop import sim`` is an import of the simulator
            out += [(node.lineno, f"{node.module}.{a.name}") for a in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__") and node.args and isinstance(node.args[0], ast.Constant):
            out.append((node.lineno, str(node.args[0].value)))
    return out


def test_no_web_module_imports_controller_or_sim():
    files = sorted(WEB.glob("*.py"))
    assert len(files) >= 10, files
    bad = [f"web/{f.name}:{line}: {name}" for f in files
           for line, name in _imported(ast.parse(f.read_text(encoding="utf-8"), str(f)))
           if _package(name) in FORBIDDEN]
    assert not bad, "\n".join(bad)


def test_importing_the_ui_loads_neither_controller_nor_sim():
    modules = [f"{NAMESPACE}web.{f.stem}" for f in sorted(WEB.glob("*.py")) if f.stem != "__main__"]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in modules)
            + f"print(sorted(m for m in sys.modules if m.removeprefix({NAMESPACE!r}).split('.')[0] in {FORBIDDEN!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=SUBPROCESS_HANG_S,
                         cwd=WEB.parent)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]", out.stdout
