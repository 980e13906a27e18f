"""Runtime: control loop, scenario runner, recording, bus, HTTP API and the ``seiko`` CLI."""

import sys

#: the command line of the ``seiko`` CLI in this interpreter (for the child processes of a stack)
SEIKO_CLI = (sys.executable, "-m", "seiko_teleop.server.cli")
