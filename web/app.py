"""The browser teleoperation UI (viser), a bridge to the bus: ``python -m web`` / ``seiko web``.

    python -m web [--host 127.0.0.1] [--port 8080] [--connect tcp/127.0.0.1:7448 | --zenoh-config F]
                  [--prefix seiko] [--rate 25] [--wait 120] [--api-token-file FILE]

With a token (``--api-token-file`` or ``SEIKO_API_TOKEN``, the API's) the page is behind a login
(``web/gate.py``): viser listens on 127.0.0.1 only and the gate on ``--host``/``--port``. Off loopback
a token is required.

It talks to the other nodes only through Zenoh (docs/protocol.md): at start it asks for the robot
(``P/robot/info`` with its URDF text, ``P/robot/mesh`` for each mesh) and for what the control node
accepts (``P/control/info``: modes, scenarios, speed bound); then it reads ``P/robot/truth``,
``P/control/state``, ``P/control/events``, ``P/robot/status``, the liveliness tokens ``P/alive/**``
and the world (``P/robot/world``), and sends every operator action as a ``P/control/command`` query.

Threads: Zenoh's callbacks fill the bus client's slots; viser's callbacks queue commands; one
sender thread sends them; one world thread fetches ``P/robot/world``; and the UI loop here, at
``--rate`` Hz, mutates the viser handles (the 3D scene every tick, the text panels at ``PANEL_HZ``
and the plots at ``PLOT_HZ``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

from seiko_teleop.server.bus import make_config  # noqa: E402
from seiko_teleop.server.messages import WorldMessage  # noqa: E402
from seiko_teleop.server.protocol import DEFAULT_PREFIX  # noqa: E402

log = logging.getLogger("web")
PLOT_HZ = 4.0
PANEL_HZ = 5.0
#: Accepted replies of these streamed commands update the reply line without a notification.
QUIET_TYPES = ("move", "push", "velocity")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="seiko web", description="SEIKO Teleop browser UI (viser), a bus front end")
    p.add_argument("--host", default="127.0.0.1", help="HTTP host (default 127.0.0.1: loopback only)")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (the next free one if busy; default 8080)")
    p.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config (default: loopback peer)")
    p.add_argument("--connect", metavar="ENDPOINT", action="append", default=[],
                   help="Zenoh endpoint of the hub (default tcp/127.0.0.1:7448; repeatable)")
    p.add_argument("--listen", metavar="ENDPOINT", action="append", default=[],
                   help="be a peer listening on ENDPOINT instead of a client of the hub")
    p.add_argument("--prefix", default=DEFAULT_PREFIX, help="key prefix P (default seiko)")
    p.add_argument("--wait", type=float, default=120.0,
                   help="seconds to wait for the robot and control nodes' descriptions at start (default 120)")
    p.add_argument("--rate", type=float, default=float(os.environ.get("SEIKO_WEB_RATE", 25.0)),
                   help="3D scene updates per second (default 25, or env SEIKO_WEB_RATE)")
    p.add_argument("--quiet", action="store_true", help="no viser banner")
    p.add_argument("--api-token-file", metavar="FILE",
                   help="the service's token (one line; else env SEIKO_API_TOKEN): the page then needs a login")
    return p.parse_args(argv)


class WorldFetcher(threading.Thread):
    """Fetches ``P/robot/world`` at start, after a reset and whenever the robot node (re)appears."""

    def __init__(self, bus):
        super().__init__(name="web-world", daemon=True)
        self.bus = bus
        self.wanted = threading.Event()
        self.wanted.set()
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.result: tuple[list, list] | None = None     # (entries, shapes)
        self.seq = 0

    def run(self) -> None:
        while not self.stop.is_set():
            if not self.wanted.wait(timeout=0.5):
                continue
            raw = self.bus.query_json(self.bus.keys.robot_world, timeout=2.0)
            objects = world_objects(raw)
            shapes = world_shapes(raw)
            if objects is None or shapes is None:
                self.stop.wait(1.0)        # no robot node yet (or a refused reply, logged): retry
                continue
            self.wanted.clear()
            with self.lock:
                self.result, self.seq = (objects, shapes), self.seq + 1


def world_objects(raw) -> list | None:
    """The object list of a ``P/robot/world`` reply (a list, or a dict with ``world``/``objects``)."""
    if isinstance(raw, list):
        return raw
    if isinstance(raw, dict):
        for k in ("world", "objects"):
            if isinstance(raw.get(k), list):
                return raw[k]
    return None


def world_shapes(raw) -> list | None:
    """The boxes of a ``P/robot/world`` reply (:class:`server.messages.WorldMessage`), or ``None``."""
    if not isinstance(raw, dict) or "shapes" not in raw:
        return None
    try:
        return WorldMessage.model_validate(raw).shapes
    except ValueError as exc:
        log.warning("P/robot/world refused: %s", exc)
        return None


class WebApp:
    """Everything the UI owns; :meth:`run` is the UI loop."""

    def __init__(self, args: argparse.Namespace, token: str | None = None):
        import viser

        from seiko_teleop.web import viser_events
        from seiko_teleop.web.bus import BusClient
        from seiko_teleop.web.panels import ContactPanel, ControlPanel, TargetPanel
        from seiko_teleop.web.plots import PlotsPanel
        from seiko_teleop.web.robot_model import fetch_robot
        from seiko_teleop.web.scene import SceneView
        from seiko_teleop.web.status import StatusPanel

        self.args = args
        conf = make_config(config_file=args.zenoh_config, connect=args.connect or None, listen=args.listen or None)
        self.bus = BusClient(conf, prefix=args.prefix)
        try:
            self.robot = fetch_robot(self.bus, timeout=args.wait)
        except BaseException:
            self.bus.close()
            raise
        viser_events.install()           # before the server creates its message buffers
        host, port = ("127.0.0.1", 0) if token else (args.host, args.port)   # behind the gate: loopback only
        self.server = viser.ViserServer(host=host, port=port, label="SEIKO Teleop", verbose=not args.quiet)
        self.gate = None
        if token:
            from seiko_teleop.web.gate import GateServer
            try:
                self.gate = GateServer(token, args.host, args.port, ("127.0.0.1", self.server.get_port()))
            except BaseException:
                self.server.stop()
                self.bus.close()
                raise
        self.server.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        self.status = StatusPanel(self.server)
        self.scene = SceneView(self.server, self.robot, self._mesh, self.bus.send)
        self.contacts = ContactPanel(self.server, self.robot, self.bus.send)
        self.targets = TargetPanel(self.server, self.robot, self.scene.targets)
        self.control = ControlPanel(self.server, self.bus.send, self.robot.scenarios, self.robot.modes)
        self.plots = PlotsPanel(self.server, list(self.robot.effectors), self.robot.joint_names)
        self.world = WorldFetcher(self.bus)
        self.stop = threading.Event()
        self._world_seq = 0
        self._robot_alive = False
        self._last_seq, self._last_panel, self._last_plot = -1, 0.0, 0.0

    def _mesh(self, uri: str) -> bytes | None:
        return self.bus.query_bytes(self.bus.keys.robot_mesh, {"uri": uri})

    @property
    def url(self) -> str:
        host, port = (self.gate.host, self.gate.port) if self.gate else (self.server.get_host(), self.server.get_port())
        host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
        return f"http://{host}:{port}"

    def run(self) -> None:
        self.world.start()
        period = 1.0 / max(self.args.rate, 1.0)
        while not self.stop.is_set():
            t0 = time.monotonic()
            try:
                self._tick(t0)
            except Exception:   # noqa: BLE001 - a bad payload must not kill the UI
                log.exception("UI update failed")
            self.stop.wait(max(0.0, period - (time.monotonic() - t0)))

    def _tick(self, now: float) -> None:
        """One UI update: replies, events, liveliness and the 3D scene every tick; the text panels
        at ``PANEL_HZ`` and the plots at ``PLOT_HZ`` (GUI updates re-layout the page)."""
        for reply in self.bus.pop_replies():
            self.status.show_reply(reply, notify=not reply.ok or reply.command.get("type") not in QUIET_TYPES)
            if reply.ok and reply.command.get("type") == "reset":
                self.world.wanted.set()
        self.status.add_events(self.bus.pop_events())
        alive = self.bus.alive()
        if ("robot" in alive) != self._robot_alive:
            self._robot_alive = "robot" in alive
            if self._robot_alive:
                self.world.wanted.set()
        with self.world.lock:
            world, wseq = self.world.result, self.world.seq
        if wseq != self._world_seq and world is not None:
            self._world_seq = wseq
            self.scene.set_world(*world)
        _, truth, _ = self.bus.latest("truth")
        seq, state, age = self.bus.latest("state")
        self.scene.update(truth, state, show_ghost=self.targets.show_ghost.value)
        self.status.update_connection(alive)
        if state is not None and seq != self._last_seq:
            self.plots.add(state)
            self._last_seq = seq
        if now - self._last_panel >= 1.0 / PANEL_HZ:
            self._last_panel = now
            _, status, _ = self.bus.latest("status")
            self.status.update(state, age, truth, status)
            self.contacts.update(state)
            self.targets.update(state)
            self.control.update(state)
        if now - self._last_plot >= 1.0 / PLOT_HZ:
            self._last_plot = now
            self.plots.refresh(state)

    def close(self) -> None:
        self.stop.set()
        self.world.stop.set()
        try:
            if self.gate is not None:
                self.gate.close()
            self.server.stop()
        finally:
            self.bus.close()


def main(argv=None) -> int:
    args = parse_args(argv)
    from seiko_teleop.server.access import TokenError, loopback, read_token
    try:
        token = read_token(args.api_token_file)
    except TokenError as exc:
        print(f"web: {exc}", file=sys.stderr, flush=True)
        return 2
    if not loopback(args.host) and not token:
        print(f"web: refusing --host {args.host}: it is not a loopback address and the UI would be open to the "
              f"network; give --api-token-file FILE or set SEIKO_API_TOKEN (the page then needs a login)",
              file=sys.stderr, flush=True)
        return 2
    logging.basicConfig(level=logging.INFO, format="web: %(levelname)s %(message)s")
    try:
        app = WebApp(args, token)
    except (TimeoutError, ValueError, OSError) as exc:   # no robot/control node, a bad description, a busy port
        print(f"web: {exc}", file=sys.stderr, flush=True)
        return 1
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: app.stop.set())
    print(f"web: {app.url}" + (" (behind a login: the service's token)" if app.gate else ""), flush=True)
    try:
        app.run()
    finally:
        app.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
