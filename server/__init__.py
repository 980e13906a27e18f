"""Runtime: control loop, scenario runner, recording, bus, HTTP API and the ``seiko`` CLI."""
