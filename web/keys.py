"""Key names and the Zenoh session config of the web node (docs/protocol.md).

The live service's own helpers (``server.protocol.Keys``, ``server.bus.make_config``) are used when
they are importable, so the UI and the nodes cannot drift apart; the fallbacks below follow
``docs/protocol.md`` (a client of the hub on ``tcp/127.0.0.1:7448``, multicast scouting and gossip
off) so the UI also runs against any node that speaks the protocol.
"""

from __future__ import annotations

import json
from pathlib import Path

import zenoh

try:
    from server.bus import make_config as _make_config
    from server.protocol import DEFAULT_PREFIX, Keys
except ImportError:                      # the live service is not installed: documented defaults
    _make_config = None
    DEFAULT_PREFIX = "seiko"

    class Keys:                          # the subset of ``server.protocol.Keys`` the UI uses
        def __init__(self, prefix: str = DEFAULT_PREFIX):
            p = prefix.strip("/")
            if not p or any(c in p for c in "*$#?"):
                raise ValueError(f"prefix: {prefix!r} is not a plain key expression")
            self.prefix = p
            self.robot_info = f"{p}/robot/info"
            self.robot_world = f"{p}/robot/world"
            self.robot_truth = f"{p}/robot/truth"
            self.robot_status = f"{p}/robot/status"
            self.control_state = f"{p}/control/state"
            self.control_command = f"{p}/control/command"
            self.control_events = f"{p}/control/events"
            self.alive_all = f"{p}/alive/**"

        def alive(self, node: str) -> str:
            return f"{self.prefix}/alive/{node}"

        def node_of(self, alive_key: str) -> str:
            return str(alive_key).rsplit("/", 1)[-1]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7448"

__all__ = ["DEFAULT_PREFIX", "Keys", "session_config"]


def session_config(config_file: str | Path | None = None, connect: list[str] | None = None,
                   listen: list[str] | None = None) -> zenoh.Config:
    """``config_file`` (JSON5) if given; else a peer on ``listen`` or a client of ``connect``.

    Multicast scouting and gossip are off, and nothing listens on a non-loopback interface unless
    asked to.
    """
    if _make_config is not None:
        return _make_config(listen=listen or None, connect=connect or None, config_file=config_file)
    if config_file is not None:
        return zenoh.Config.from_file(str(config_file))
    conf = zenoh.Config()
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        conf.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    else:
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps(list(connect or [DEFAULT_ENDPOINT])))
    return conf
