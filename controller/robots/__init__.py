"""Shipped robot config files (TOML), one per robot; the only place robot names may appear."""

#: the robot a command, scenario or node uses when it names none
DEFAULT_ROBOT = "talos"
