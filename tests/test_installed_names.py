"""The installed import names are the project's own: the wheel installs one namespace, ``seiko_teleop``,
and nothing else at the top level, so a user's own packages called ``controller``, ``server``,
``sim``, ``web`` or ``scenarios`` (the repository's folder names) cannot collide with it.

The wheel is built from a copy of the project's files with setuptools, in-process and offline; it is
unpacked into a directory of its own (a pure-Python wheel's install), next to a directory of decoy
packages with the folders' names; a fresh interpreter imports both and runs a lockstep scenario
from the unpacked wheel.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from conftest import SUBPROCESS_HANG_S

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = ("controller", "sim", "server", "web", "scenarios")     # pyproject.toml's package-dir mapping
NAMESPACE = "seiko_teleop"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for folder in FOLDERS:
        shutil.copytree(ROOT / folder, src / folder, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    out = tmp_path_factory.mktemp("dist")
    build = subprocess.run([sys.executable, "-c", "import sys; from setuptools import build_meta as b; "
                            "print(b.build_wheel(sys.argv[1]))", str(out)],
                           cwd=src, capture_output=True, text=True, timeout=SUBPROCESS_HANG_S)
    assert build.returncode == 0, build.stderr[-3000:]
    return out / build.stdout.strip().splitlines()[-1]


def test_the_wheel_installs_only_the_namespace(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names}
    assert top == {NAMESPACE, "seiko_teleop-0.1.0.dist-info"}, top
    assert f"{NAMESPACE}/__init__.py" not in names                 # a namespace: others may add to it
    for folder in FOLDERS:                                         # every package and its data files
        assert f"{NAMESPACE}/{folder}/__init__.py" in names, folder
    for data in ("controller/robots/talos.toml", "controller/robots/g1.toml", "scenarios/wall_push.yaml",
                 "scenarios/g1/standing.yaml", "scenarios/grids/fig7.yaml", "server/nodes/control.py",
                 "server/grid/task.py"):
        assert f"{NAMESPACE}/{data}" in names, data
    shipped = {p.relative_to(ROOT).as_posix() for f in FOLDERS for p in (ROOT / f).rglob("*")
               if p.suffix in (".py", ".toml", ".yaml") and "__pycache__" not in p.parts}
    assert shipped <= {n.removeprefix(f"{NAMESPACE}/") for n in names}, shipped - set(names)
    entry = zipfile.ZipFile(wheel).read("seiko_teleop-0.1.0.dist-info/entry_points.txt").decode()
    assert "seiko = seiko_teleop.server.cli:main" in entry, entry


def test_user_packages_named_like_the_folders_do_not_collide(wheel, tmp_path):
    site = tmp_path / "site"                          # the wheel, installed (unpacked)
    zipfile.ZipFile(wheel).extractall(site)
    user = tmp_path / "user"                          # the user's own packages, with the folders' names
    for folder in FOLDERS:
        (user / folder).mkdir(parents=True)
        (user / folder / "__init__.py").write_text(f"OWNER = 'user {folder}'\n")
    code = f"""
import json, sys
sys.path[:0] = [{str(user)!r}, {str(site)!r}]
import controller, sim, server, web, scenarios
owners = [m.OWNER for m in (controller, sim, server, web, scenarios)]
from {NAMESPACE}.server.runner import ScenarioRunner
from {NAMESPACE}.server.scenario import list_scenarios
runner = ScenarioRunner("hand_push", controller="kinematic", meshes=False)
metrics = runner.run(duration=0.1)
project = sorted({{m.split(".")[1] for m in sys.modules if m.startswith("{NAMESPACE}.")}})
files = [getattr(m, "__file__", None) or "" for n, m in sys.modules.items() if n.startswith("{NAMESPACE}.")]
print(json.dumps({{"owners": owners, "owners_after": [sys.modules[f].OWNER for f in {FOLDERS!r}],
                  "scenarios": len(list_scenarios()), "ticks": runner.tick, "failures": metrics["solver_failures"],
                  "project": project, "outside": [f for f in files if not f.startswith({str(site)!r})]}}))
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True,
                         timeout=SUBPROCESS_HANG_S)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["owners"] == r["owners_after"] == [f"user {f}" for f in FOLDERS]   # the user's, before and after
    assert r["outside"] == []                         # every project module came from the installed wheel
    assert {"controller", "server", "sim", "scenarios"} <= set(r["project"])
    assert r["scenarios"] >= 16 and r["ticks"] == 50 and r["failures"] == 0        # 0.1 s at 2 ms
