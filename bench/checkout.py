"""Import the project from a given checkout, whichever environment's interpreter runs it.

The project installs as the namespace ``seiko_teleop`` mapped onto the repository's folders
(``pyproject.toml``); an editable install maps it onto *its own* checkout. To run another checkout
(a git worktree, an older tree being compared) with that interpreter, put a directory on the front
of ``sys.path`` whose ``seiko_teleop/`` holds links to the other checkout's folders: Python's path
finder looks there before the editable install's finder.

    PYTHONPATH=$(.venv/bin/python bench/checkout.py /path/to/worktree) .venv/bin/python -m pytest ...

prints that directory (made once per checkout under the temporary directory). From Python,
:func:`use_checkout` puts it on ``sys.path`` of the running process.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
from pathlib import Path

PACKAGES = ("controller", "sim", "server", "web", "scenarios")   # the folders of pyproject.toml's mapping
NAMESPACE = "seiko_teleop"


def namespace_dir(checkout: str | Path) -> Path:
    """A directory holding ``seiko_teleop/<package>`` links to ``checkout``'s folders."""
    root = Path(checkout).resolve()
    missing = [p for p in PACKAGES if not (root / p / "__init__.py").is_file()]
    if missing:
        raise SystemExit(f"checkout: {root} is not a checkout of the project (no {', '.join(missing)})")
    tag = hashlib.sha256(str(root).encode()).hexdigest()[:10]
    base = Path(tempfile.gettempdir()) / f"seiko-checkout-{tag}"
    ns = base / NAMESPACE
    ns.mkdir(parents=True, exist_ok=True)
    for p in PACKAGES:
        link = ns / p
        if not link.is_symlink():
            link.symlink_to(root / p, target_is_directory=True)
    return base


def use_checkout(checkout: str | Path) -> Path:
    """Import ``seiko_teleop`` from ``checkout`` in this process (call before the first import of it)."""
    base = namespace_dir(checkout)
    sys.path.insert(0, str(base))
    return base


if __name__ == "__main__":
    if len(sys.argv) != 2:
        raise SystemExit("usage: checkout.py CHECKOUT   (prints a directory for PYTHONPATH)")
    print(namespace_dir(sys.argv[1]))
