"""No robot is named in the code: every robot name and every joint name of every shipped robot is
absent from ``controller/``, ``sim/``, ``server/`` and ``web/`` (the robot configs in
``controller/robots/`` are where they live). A robot-specific number or name found in the code is
to be moved into the TOML (docs/adding_a_robot.md)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from seiko_teleop.controller.robot_config import ROBOTS_DIR, read_config, shipped
from tests.paper_runs import robot

ROOT = Path(__file__).parents[1]
CODE_DIRS = ("controller", "sim", "server", "web")


def code_files() -> list[Path]:
    out, robots = [], ROBOTS_DIR.resolve()      # (resolved: the package may be imported through a link)
    for d in CODE_DIRS:
        out += [p for p in (ROOT / d).rglob("*") if p.suffix in (".py", ".js", ".html", ".css")
                and robots not in p.resolve().parents]
    return sorted(out)


def forbidden_words() -> set[str]:
    """Robot names (config ``name`` and file stem, the vendors') and every joint name of each robot."""
    words = {"unitree", "pal robotics"}
    for name in shipped():
        words |= {name, read_config(name).name}
        words |= set(robot(name).joint_names)
    return {w.lower() for w in words}


def test_the_scan_sees_the_code_and_both_robots():
    files = code_files()
    assert len(files) > 50 and any(p.name == "retargeting.py" for p in files)
    words = forbidden_words()
    assert {"talos", "g1", "left_knee_joint", "leg_left_4_joint"} <= words and len(words) > 60


@pytest.mark.parametrize("directory", CODE_DIRS)
def test_no_robot_or_joint_name_in_the_code(directory):
    words = forbidden_words()
    pattern = re.compile(r"(?<![A-Za-z0-9_])(" + "|".join(re.escape(w) for w in sorted(words)) + r")(?![A-Za-z0-9_])",
                         re.IGNORECASE)
    hits = []
    for path in code_files():
        if path.relative_to(ROOT).parts[0] != directory:
            continue
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            hits += [f"{path.relative_to(ROOT)}:{i}: {m.group(1)!r}" for m in pattern.finditer(line)]
    assert not hits, "robot-specific names in the code (move them into controller/robots/*.toml):\n" + "\n".join(hits)
