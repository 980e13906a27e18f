"""End to end in a real browser: ``seiko run`` on loopback, Debian's chromium driven by Playwright.

One test, in order (each step reads the bus with its own Zenoh session to check the effect):

1. the page loads and renders the robot (the screenshot is not blank: pixel standard deviation
   > 12 and > 500 distinct colours, and settled; saved under ``test-artifacts/``);
2. a real mouse drag on the left hand's gizmo (its world +x arrow, located by projecting it with the
   camera given in the URL) moves the target and the retargeted hand forward (≥ 3 cm and ≥ 2 cm);
3. the deterministic path, the GUI's target number inputs, brings the hand in front of the wall;
4. "Enable left hand contact" (with the normal typed in) makes the bus say enabling;
5. a click on the left hand's push slider sets pushing mode: ``push_force`` on the bus equals the
   slider's value, the desired normal force rises above 15 N and the contact becomes enabled (on
   the bus and on the page); a push on the free right hand is refused and the page shows the
   refusal with the field it names (``push.…``);
6. a second browser, opened after the first closed, sees the same state (the left hand enabled and
   pushing) and takes the UI's screenshot (not blank; ``test-artifacts/web_e2e_ui.png``, and
   ``docs/ui.png`` — the README's image — when ``SEIKO_UPDATE_UI_PNG=1``);
7. on that page, stopping the push and disabling the contact unlock the gizmo; the HTTP API moves
   the hand's target 14 cm (another operator); a second real drag, grabbed where the bus says the
   target now is, pulls it back ≥ 3 cm: the gizmo had followed the target there;
8. killing the control node removes its liveliness token from the bus and turns that second page's
   connection indicator red.

Every wait polls (the bus or the page) against a generous deadline (``DEADLINE``): on a loaded
2-core machine software WebGL, the simulation and the browser share the CPU.

Chromium comes from ``scripts/install_chromium.sh`` (apt); the test skips, saying why, only if it
cannot be installed or Playwright is not installed.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import RERUN_ONCE

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.nodes.harness import STRETCH, Deadline

ROOT = Path(__file__).resolve().parents[1]
ARTIFACTS = ROOT / "test-artifacts"
CHROMIUM = Path("/usr/bin/chromium")
# software WebGL: ANGLE on SwiftShader in the GPU process, which also composites the page. Not
# --disable-gpu: that composites in software, so every WebGL frame is read back (glReadPixels) on
# the page's main thread, which then blocks for the whole SwiftShader frame (0.5-1 s here for the
# robot and its ghost, once a second even when idle: viser's heartbeat) and every Playwright call
# waited behind it (0.2-1.9 s per call, against 4-20 ms this way; docs/benchmarks.md, Test suite)
# The page's own content (the GUI panel's DOM, the plots' 2D canvases) is rasterised on the CPU by
# Skia, not through SwiftShader: --ignore-gpu-blocklist otherwise turns on GPU rasterisation, and the
# emulated GPU then also draws every tile of the panel. The robot was drawn 42-54 s after opening the
# page this way, against 89 s without (five and one loads beside `seiko run`, 2026-12-24,
# docs/benchmarks.md "Test suite"); the WebGL scene itself still renders on SwiftShader
CHROME_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--ignore-gpu-blocklist", "--disable-gpu-rasterization", "--disable-accelerated-2d-canvas",
               "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]
VIEW = {"width": 960, "height": 640}         # the interactive page (software WebGL: small is fast)
README_VIEW = {"width": 1280, "height": 800}  # the second browser, which takes docs/ui.png
# the 3D view's device pixel ratio (viser's fixedDpr): half the pixels' SwiftShader work; docs/ui.png at 1
DPR = float(os.environ.get("SEIKO_E2E_DPR", "0.5"))
# the robot from its left, the left hand on the wall, the robot left of the floating panel
README_CAMERA = ((0.4, 2.1, 1.45), (-0.35, 0.1, 0.8))
# the README view: these folders collapsed and the panel scrolled to "Contacts", so the left hand's
# contact and the normal force plots show; notifications hidden (the software-WebGL warning)
README_COLLAPSE = ("right hand", "Targets", "Control")
README_STYLE = ".mantine-Notification-root { visibility: hidden !important; }"
FOV = np.deg2rad(75.0)                        # viser's default vertical field of view
WALL_X = 0.56                                 # the wall's surface (m), in front of the left hand
DEADLINE = 60.0                               # s, for any one effect to show on the bus or the page
TRY_DEADLINE = 15.0                           # s, for one GUI action's effect before it is retried
UPDATE_UI_PNG = os.environ.get("SEIKO_UPDATE_UI_PNG", "") not in ("", "0")

# a loaded 2-core machine: ~5 min idle, much more under load
pytestmark = [pytest.mark.timeout(900), pytest.mark.live, pytest.mark.slow, RERUN_ONCE]

SCENARIO = f"""\
name: web_e2e
description: Double support and a wall in front of the left hand, no events (the browser drives).
robot: talos
duration: 600.0
controller: seiko
world:
  - {{type: wall, position: [{WALL_X}, 0.35, 1.0], normal: [-1.0, 0.0, 0.0], size: [0.8, 0.8]}}
initial: {{contacts: [left_foot, right_foot]}}
events: []
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


T0 = time.monotonic()


LOG_FILE = ARTIFACTS / "web_e2e.log"     # the steps of this attempt; the one before in web_e2e.previous.log


def log(text: str) -> None:
    line = f"[e2e {time.monotonic() - T0:6.1f} s] {text}"
    print(line, flush=True)
    with LOG_FILE.open("a", encoding="utf-8") as f:
        f.write(line + "\n")


def poll(pred, timeout: float, period: float = 0.2) -> bool:
    """Whether ``pred()`` became true within ``timeout`` s, stretched by the machine's measured stall
    and load (:class:`server.nodes.harness.Deadline`)."""
    deadline = Deadline(timeout)
    while not deadline.expired():
        if pred():
            return True
        deadline.sleep(period)
    return bool(pred())


def attempt(action, check, what: str, tries: int = 5, timeout: float = TRY_DEADLINE) -> None:
    """Do a GUI action until its effect shows on the bus. A click can land beside its element (the
    panel re-lays out while the mouse moves) and on a loaded machine the control node can refuse a
    command while the robot's sensor frames are late (``robot_link`` lost; the page shows that
    refusal), so an action is retried up to ``tries`` times, each after ``timeout`` s (stretched by
    the load): a command that arrives takes effect on the bus within a second. Every action here
    is idempotent or moves further in the checked direction, so a late effect is never a wrong one."""
    for i in range(tries):
        action()
        if poll(check, timeout):
            log(what + (f" (try {i + 1})" if i else ""))
            return
    raise AssertionError(f"{what}: not seen on the bus after {tries} tries")


def wait_for(pred, timeout: float, period: float = 0.1, what: str = ""):
    """``pred()``'s first true value, waiting ``timeout`` s stretched by the measured stall and load
    (:class:`server.nodes.harness.Deadline`; its message says how loaded the machine was)."""
    deadline = Deadline(timeout)
    while not deadline.expired():
        value = pred()
        if value:
            if what:
                log(what)
            return value
        deadline.sleep(period)
    value = pred()
    assert value, f"timed out waiting for {what} ({deadline})"
    if what:
        log(what)
    return value


@pytest.fixture(scope="module")
def chromium() -> Path:
    pytest.importorskip("playwright.sync_api", reason="Playwright is not installed (pip install playwright)")
    if not CHROMIUM.exists():
        script = ROOT / "scripts" / "install_chromium.sh"
        done = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=900)
        if done.returncode != 0 or not CHROMIUM.exists():
            pytest.skip(f"Debian's chromium is missing and scripts/install_chromium.sh failed "
                        f"(exit {done.returncode}): {(done.stderr or done.stdout).strip()[-300:]}")
    return CHROMIUM


class Live:
    """``seiko run`` as a subprocess on free loopback ports, its output collected on a thread.

    ``realtime``: None runs the README's ``seiko run`` with its default real-time policy (the test);
    ``"fifo"``, ``"nice"``, ``"off"`` add ``--realtime`` (``bench/bench_page_load.py``).
    ``scenario``: a shipped scenario's name instead of the test's own (``bench/ui_screenshot.py``)."""

    def __init__(self, tmp: Path, realtime: str | None = None, scenario: str | None = None):
        self.prefix = f"e2e{os.getpid()}"
        self.bus_port, self.api_port, self.web_port = free_port(), free_port(), free_port()
        if scenario is None:
            scenario = tmp / "web_e2e.yaml"
            scenario.write_text(SCENARIO, encoding="utf-8")
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [*SEIKO_CLI, "run", "--scenario", str(scenario), "--prefix", self.prefix,
             "--bus-port", str(self.bus_port), "--api-port", str(self.api_port), "--web-port", str(self.web_port),
             "--recordings-dir", str(tmp / "recordings"), "--no-restart"]
            + ([] if realtime is None else ["--realtime", realtime]),
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        self.lines: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())

    def output(self) -> str:
        return "\n".join(self.lines[-60:])

    def policy(self) -> str | None:
        """The real-time policy ``seiko run`` printed (its ``realtime`` line)."""
        for line in self.lines:
            m = re.match(r"\s*realtime\s+(.*)", line)
            if m:
                return m.group(1).strip()
        return None

    def pid_of(self, node: str) -> int | None:
        for line in self.lines:
            m = re.search(rf"\b{node} \(pid (\d+)\)", line)
            if m:
                return int(m.group(1))
        return None

    @property
    def url(self) -> str | None:
        for line in self.lines:                        # the web node's own line has the real port
            m = re.match(r"web: (http://\S+)", line)
            if m:
                return m.group(1)
        return None

    NODES = ("robot", "control", "recorder", "api", "web")

    def stop(self) -> None:
        """SIGTERM ``seiko run`` (it stops its nodes); after 30 s SIGKILL it and whichever of its
        nodes (each in its own session) still runs with this test's prefix."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
                return
            except subprocess.TimeoutExpired:
                log("seiko run still running 30 s after SIGTERM: SIGKILL")
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(timeout=10)
        for node in self.NODES:
            pid = self.pid_of(node)
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes() if pid else b""
            except OSError:
                continue                               # already gone
            if self.prefix.encode() in cmdline:        # not a recycled pid
                os.kill(pid, signal.SIGKILL)


class BusReader:
    """The test's own Zenoh client of the hub: the latest ``P/control/state`` and ``P/robot/status``,
    the ``P/control/events`` with their arrival time, and the nodes whose liveliness token
    ``P/alive/<node>`` is present."""

    def __init__(self, prefix: str, port: int):
        import zenoh

        from seiko_teleop.server.bus import make_config
        from seiko_teleop.server.protocol import Keys
        self.keys = Keys(prefix)
        self.session = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"]))
        self._lock = threading.Lock()
        self._state: dict | None = None
        self._status: bytes | None = None
        self.events: list[tuple[float, dict]] = []       # (monotonic s, event)
        self._alive: set[str] = set()
        self._subs = [self.session.declare_subscriber(self.keys.control_state, self._cb),
                      self.session.declare_subscriber(self.keys.robot_status, self._status_cb),
                      self.session.declare_subscriber(self.keys.control_events, self._event_cb),
                      self.session.liveliness().declare_subscriber(self.keys.alive_all, self._alive_cb,
                                                                   history=True)]

    def _cb(self, sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            self._state = data

    def _status_cb(self, sample) -> None:
        data = sample.payload.to_bytes()
        with self._lock:
            self._status = data

    def _event_cb(self, sample) -> None:
        event = json.loads(sample.payload.to_bytes())
        with self._lock:
            self.events.append((time.monotonic(), event))

    def status(self) -> dict | None:
        with self._lock:
            data = self._status
        return None if data is None else json.loads(data)

    def link_losses(self, since: float) -> int:
        """How many "robot link lost" events the control node sent after ``since`` (monotonic s)."""
        with self._lock:
            return sum(1 for t, e in self.events if t >= since and str(e.get("text", "")).startswith("robot link lost"))

    def _alive_cb(self, sample) -> None:
        import zenoh
        node = self.keys.node_of(sample.key_expr)
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(node)
            else:
                self._alive.discard(node)

    def alive(self) -> set[str]:
        with self._lock:
            return set(self._alive)

    def state(self) -> dict | None:
        with self._lock:
            data = self._state
        return None if data is None else json.loads(data)

    def contact(self, name: str) -> dict:
        return ((self.state() or {}).get("contacts") or {}).get(name) or {}

    def effector(self, name: str) -> dict:
        return ((self.state() or {}).get("effectors") or {}).get(name) or {}

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def api_move(port: int, effector: str, position) -> None:
    """``POST /api/targets/{effector}`` on the loopback API (no token there by default): a move at 0.1 m/s."""
    body = json.dumps({"position": [float(x) for x in position], "speed": 0.1}).encode()
    req = urllib.request.Request(f"http://127.0.0.1:{port}/api/targets/{effector}", data=body, method="POST",
                                 headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(req, timeout=30) as reply:
        assert reply.status == 200, reply.read()


def screen_point(X, cam_pos, look_at, view=VIEW) -> tuple[float, float]:
    """Pixel of world point X for a camera at cam_pos looking at look_at, world +z up (three.js
    PerspectiveCamera, vertical FOV 75°, the canvas filling the viewport)."""
    f = np.asarray(look_at, float) - cam_pos
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(X, float) - cam_pos
    z = d @ f
    t = np.tan(FOV / 2)
    w, h = view["width"], view["height"]
    return w / 2 + (d @ r) / (z * t * w / h) * w / 2, h / 2 - (d @ u) / (z * t) * h / 2


def hand_camera(hand) -> tuple:
    """A close-up camera on the left hand at ``hand`` (m, world), the hand left of centre (the panel
    floats on the right): (position, look-at)."""
    return hand + [0.25, -0.80, 0.25], hand + [0.18, 0.0, 0.0]


def launch(pw, chromium: Path = CHROMIUM):
    """Chromium with a fresh ``--user-data-dir`` (Playwright passes it itself for a persistent context)."""
    browser = pw.chromium.launch_persistent_context(
        tempfile.mkdtemp(prefix="chromium-"), executable_path=str(chromium), headless=True,
        args=CHROME_ARGS, viewport=VIEW)
    # software WebGL on a busy 2-core machine is slow: 2 min, stretched by the load as a Deadline is
    browser.set_default_timeout(120_000 * min(STRETCH, Deadline(1.0).overload()))
    return browser


def load_rgb(path: Path) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int32)


def image_stats(img: np.ndarray) -> tuple[float, int]:
    """Pixel standard deviation and number of distinct colours of an RGB image."""
    return float(img.std()), len(np.unique(img.reshape(-1, 3) @ np.array([65536, 256, 1])))


def label_row(page, text: str):
    """The row (label + input) of the GUI input labelled ``text``."""
    label = page.locator("label", has_text=re.compile(rf"^{re.escape(text)}$"))
    return label.locator("xpath=ancestor::div[contains(@class, 'mantine-Flex-root')][1]")


def set_vector(page, text: str, values) -> None:
    inputs = label_row(page, text).locator("input")
    for i, v in enumerate(values):
        inputs.nth(i).fill(f"{v:g}")       # the input event commits the value (no key press needed)


def open_page(browser, url: str, camera: tuple | None = None, view=VIEW):
    page = browser.new_page()
    page.set_viewport_size(view)
    url += f"?fixedDpr={1.0 if view is README_VIEW else DPR:g}"
    if camera is not None:
        pos, look = camera
        url += ("&initialCameraPosition=" + ",".join(f"{x:.4f}" for x in pos)
                + "&initialCameraLookAt=" + ",".join(f"{x:.4f}" for x in look))
    page.goto(url)                  # the context's default timeout (2 min)
    page.locator('[data-node="control"][data-state="up"]').wait_for()
    return page


ROBOT_COUNTERS = ("ticks", "deadline_misses", "late_commands", "resyncs")


def load_page(browser, live: Live, bus: BusReader, camera: tuple, shot: Path) -> tuple:
    """Open the page and wait for the first control state shown (the left foot's contact phase)
    and the robot drawn (:func:`wait_rendered`). Returns the page and what the load cost: seconds
    from opening the page to each, and the robot node's counters over the load — its periods,
    those whose step ended late, those stepped without the previous frame's command, schedule
    restarts — and the control node's "robot link lost" events."""
    before = bus.status() or {}
    t_open = time.monotonic()
    page = open_page(browser, live.url, camera)
    page.locator('[data-effector="left_foot"][data-phase="enabled"]').wait_for(state="attached")  # (folded)
    t_state = time.monotonic()
    close_notifications(page)
    wait_rendered(page, shot, "a rendered robot")
    t_drawn = time.monotonic()
    after = bus.status() or {}
    load = {"policy": (live.policy() or "?").split()[0], "state_shown_s": round(t_state - t_open, 1),
            "robot_drawn_s": round(t_drawn - t_open, 1), "link_losses": bus.link_losses(t_open),
            **{k: after.get(k, 0) - before.get(k, 0) for k in ROBOT_COUNTERS}}
    load["late_fraction"] = round(load["deadline_misses"] / max(load["ticks"], 1), 5)
    return page, load


def click_at(page, locator) -> None:
    """A real mouse click at the centre of ``locator``, scrolled into view first. Not Playwright's
    ``click()``: its actionability check waits for the element to keep its box over two animation
    frames, and the panel re-lays out five times a second (its text changes), so under software
    WebGL that wait took tens of seconds or never ended. A click that lands beside a moved element
    has no effect on the bus, which the callers check (``attempt``)."""
    locator.evaluate("e => e.scrollIntoView({block: 'center'})")
    box = locator.bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)


def close_notifications(page) -> None:
    """Close the open notifications (viser's "software WebGL" warning, command replies): a click
    event on each close button (no actionability wait: they slide in and out)."""
    for button in page.locator(".mantine-Notification-closeButton").all():
        try:
            button.dispatch_event("click", timeout=5000)
        except Exception:   # noqa: BLE001 - it closed by itself
            pass


SCENE_PART = 0.55      # of the page's width, left of the floating panel (960 px view: it starts at 560 px)


def wait_rendered(page, path: Path, what: str, style: str | None = None) -> tuple[float, int]:
    """Screenshot ``page`` to ``path`` until it is not blank — pixel standard deviation > 12 and more
    than 500 distinct colours — and settled: the 3D view (the left ``SCENE_PART`` of the width: the
    panel floats on the right, and its clock, event log and plots change every screenshot) the same
    as in the previous screenshot within 3 grey levels on average (the scene fades in, washed out,
    while it loads)."""
    shots: list[np.ndarray] = []

    def rendered():
        page.screenshot(path=path, timeout=120_000, style=style)
        shots.append(load_rgb(path))
        std, colours = image_stats(shots[-1])
        scene = slice(0, int(SCENE_PART * shots[-1].shape[1]))
        settled = len(shots) > 1 and shots[-2].shape == shots[-1].shape \
            and float(np.abs(shots[-1][:, scene] - shots[-2][:, scene]).mean()) < 3.0
        return std > 12 and colours > 500 and settled
    wait_for(rendered, 2 * DEADLINE, period=0.2, what=what)
    std, colours = image_stats(shots[-1])
    log(f"{path.name}: std {std:.1f}, {colours} colours ({len(shots)} screenshots)")
    return std, colours


def arrange_readme_view(page) -> None:
    """Collapse ``README_COLLAPSE`` and scroll the panel to "Contacts" (folders open or close per
    browser). Cosmetic: what fails is only logged. The clicks are dispatched to the folder labels
    (no actionability wait: the panel re-lays out five times a second)."""
    for name in README_COLLAPSE:
        try:
            page.get_by_text(name, exact=True).first.dispatch_event("click", timeout=30_000)
        except Exception as exc:   # noqa: BLE001 - the screenshot is still taken
            log(f"README view: could not collapse {name!r} ({type(exc).__name__})")
    try:
        page.get_by_text("Contacts", exact=True).first.evaluate("e => e.scrollIntoView({block: 'start'})",
                                                               timeout=30_000)
    except Exception as exc:   # noqa: BLE001
        log(f"README view: could not scroll to Contacts ({type(exc).__name__})")


def test_browser_teleoperation_end_to_end(chromium, tmp_path):
    from playwright.sync_api import sync_playwright

    global T0
    T0 = time.monotonic()
    ARTIFACTS.mkdir(exist_ok=True)
    for stale in ARTIFACTS.glob("web_e2e_drag_missed_*.png"):
        stale.unlink()                         # a previous run's
    # a failed attempt's log and screenshot are kept once (a rerun would otherwise erase them)
    for name, previous in ((LOG_FILE, "web_e2e.previous.log"), (ARTIFACTS / "web_e2e_failure.png",
                                                                "web_e2e_failure.previous.png")):
        if name.exists():
            name.replace(ARTIFACTS / previous)
    # what a user gets from the README's first command: `seiko run` with its default real-time
    # policy, whatever it is on this machine (ordinary priority on <= 2 cores), said in the log
    from seiko_teleop.server.live import choose_realtime
    default = choose_realtime("auto")
    log(f"seiko run's default real-time policy here: {default[0]} ({default[1]}); running it")
    live = Live(tmp_path)
    bus = None
    page = None
    try:
        wait_for(lambda: live.url or live.proc.poll() is not None, 120, what="the web URL of seiko run")
        assert live.proc.poll() is None, live.output()
        bus = BusReader(live.prefix, live.bus_port)
        wait_for(lambda: bus.effector("left_hand").get("target"), 120, what="P/control/state")
        hand0 = np.asarray(bus.effector("left_hand")["target"])
        desired0 = np.asarray(bus.effector("left_hand")["desired"])
        cam_pos, look_at = hand_camera(hand0)
        with sync_playwright() as pw:
            browser = launch(pw, chromium)
            try:
                # 1. the page shows the state and renders the robot; what the load cost is recorded
                page, load = load_page(browser, live, bus, (cam_pos, look_at), ARTIFACTS / "web_e2e_loaded.png")
                (ARTIFACTS / "web_e2e_load.json").write_text(json.dumps(load, indent=1) + "\n", encoding="utf-8")
                log(f"page load: {load}")

                # 2. a real drag on the gizmo's world +x arrow (from wherever the target is now),
                # grabbed a little further along the arrow on a retry
                drags = iter(enumerate((0.12, 0.10, 0.14, 0.11, 0.13)))

                def drag():
                    i, along = next(drags)
                    if i:
                        page.screenshot(path=ARTIFACTS / f"web_e2e_drag_missed_{i}.png", timeout=120_000)
                        log(f"drag {i} not seen; last reply: {page.get_by_test_id('last-reply').inner_text()!r}")
                    close_notifications(page)
                    p = np.asarray(bus.effector("left_hand")["target"])
                    grab = screen_point(p + [along, 0, 0], cam_pos, look_at)
                    drop = screen_point(p + [along + 0.10, 0, 0], cam_pos, look_at)
                    page.mouse.move(*grab, steps=3)          # hover the arrow first
                    page.mouse.down()
                    for s in np.linspace(0, 1, 6)[1:]:
                        page.mouse.move(grab[0] + s * (drop[0] - grab[0]), grab[1] + s * (drop[1] - grab[1]))
                    page.mouse.up()
                attempt(drag, lambda: bus.effector("left_hand")["target"][0] > hand0[0] + 0.03,
                        "the dragged target on the bus")
                wait_for(lambda: bus.effector("left_hand")["desired"][0] > desired0[0] + 0.02, DEADLINE,
                         what="the retargeted hand following the dragged target")

                # 3. the number inputs bring the hand in front of the wall (contact sphere 3 cm)
                goal = [WALL_X - 0.035, hand0[1], hand0[2]]
                set_vector(page, "Target position (m)", goal)
                attempt(lambda: click_at(page, page.get_by_role("button", name="Move target")),
                        lambda: np.linalg.norm(np.asarray(bus.effector("left_hand")["desired"]) - goal) < 0.02,
                        "the retargeted hand at the wall")

                # 4. enable the left hand's contact from the GUI
                set_vector(page, "left hand normal", [-1, 0, 0])
                attempt(lambda: click_at(page, page.get_by_role("button", name="Enable left hand contact")),
                        lambda: bus.contact("left_hand").get("phase") in ("enabling", "enabled"),
                        "left_hand enabling on the bus")
                # (it stays "enabling" until the retargeting loads it with its 10 N minimum: the push does)

                # 5. the push slider: a click on its track at ~40 N of 10..150 N
                row = label_row(page, "left hand push (N)")
                value_box = row.locator("input[type=text]")
                tries = iter(range(5))

                def click_slider():
                    row.evaluate("e => e.scrollIntoView({block: 'center'})")     # (see click_at)
                    box = row.locator(".mantine-Slider-root").bounding_box()
                    frac = (40 + 5 * next(tries) - 10) / 140     # a different value on a retry
                    page.mouse.click(box["x"] + box["width"] * frac, box["y"] + box["height"] / 2)
                    wait_for(lambda: float(value_box.input_value() or 0) > 5, DEADLINE, what="the slider's value")

                def pushing():
                    value = float(value_box.input_value() or 0)
                    return value > 5 and bus.contact("left_hand").get("push_force") == pytest.approx(value, abs=0.5)
                attempt(click_slider, pushing, "push_force on the bus = the slider's value")
                log(f"slider {value_box.input_value()} N, bus push_force {bus.contact('left_hand')['push_force']} N")
                wait_for(lambda: (bus.contact("left_hand").get("force_desired") or [0, 0, 0])[2] > 15.0, DEADLINE,
                         what="the desired normal force rising above 15 N")
                wait_for(lambda: bus.contact("left_hand").get("phase") == "enabled", DEADLINE,
                         what="left_hand enabled on the bus")
                page.locator('[data-effector="left_hand"][data-phase="enabled"]').wait_for()
                page.locator('[data-testid="last-reply"][data-ok="true"]').wait_for()
                # a refused command is shown with the field it names: a push on the free right hand
                row_r = label_row(page, "right hand push (N)")
                refused = page.locator('[data-testid="last-reply"][data-ok="false"][data-field^="push"]')
                fracs = iter((0.3, 0.4, 0.5, 0.35, 0.45))

                def click_right():
                    row_r.evaluate("e => e.scrollIntoView({block: 'center'})")
                    box = row_r.locator(".mantine-Slider-root").bounding_box()
                    page.mouse.click(box["x"] + box["width"] * next(fracs), box["y"] + box["height"] / 2)
                attempt(click_right, lambda: refused.count() > 0, "the refusal shown on the page")
                log(f"shown: {refused.inner_text()!r} (data-field {refused.get_attribute('data-field')!r})")

                # 6. a second browser, opened once the first has closed, sees the state the first left
                # (the left hand enabled, pushing) and takes the UI's screenshot: the robot, its ghost,
                # the force arrows, the panels and plots (the README's size only when its image is
                # updated: software WebGL fills every pixel). The first closes first: two pages each
                # redraw the scene on every state in one CPU-rendered GPU process
                page.close()
                page = None
                # (the README's camera for its image; else the first page's, which step 7 drags in)
                other_camera = README_CAMERA if UPDATE_UI_PNG else (cam_pos, look_at)
                other = open_page(browser, live.url, other_camera, view=README_VIEW if UPDATE_UI_PNG else VIEW)
                log("the second browser's page connected")
                other.locator('[data-effector="left_hand"][data-phase="enabled"]').wait_for()
                log("the second browser's page shows left_hand enabled")
                assert bus.contact("left_hand").get("phase") == "enabled"
                assert (bus.contact("left_hand").get("force_desired") or [0, 0, 0])[2] > 15.0
                if UPDATE_UI_PNG:        # the README's layout (cosmetic: its waits cost up to a minute)
                    arrange_readme_view(other)
                shot = ARTIFACTS / "web_e2e_ui.png"
                wait_rendered(other, shot, "the second browser's rendered UI", style=README_STYLE)
                if UPDATE_UI_PNG:
                    shutil.copy(shot, ROOT / "docs" / "ui.png")
                    log("copied to docs/ui.png")
                page = other

                # 7. the contact released, another operator (the HTTP API) moves the free hand: the
                # gizmo, locked on the contact pose while the contact was on, follows the target
                # again, and a second real drag (back along its x arrow) starts from there. The drag
                # is grabbed where the bus target projects on this page:
                # a gizmo left where it was (a drag state that stuck stops it following the
                # target) is 14 cm away and is not hit
                view = README_VIEW if UPDATE_UI_PNG else VIEW
                attempt(lambda: click_at(page, page.get_by_role("button", name="Stop left hand pushing")),
                        lambda: bus.contact("left_hand").get("push_force") is None, "pushing stopped on the bus")
                attempt(lambda: click_at(page, page.get_by_role("button", name="Disable left hand contact")),
                        lambda: bus.contact("left_hand").get("phase") in ("disabling", "disabled"),
                        "left_hand disabling on the bus")
                wait_for(lambda: bus.contact("left_hand").get("phase") == "disabled", DEADLINE,
                         what="left_hand disabled on the bus")
                page.locator('[data-effector="left_hand"][data-phase="disabled"]').wait_for()
                moved = np.asarray(bus.effector("left_hand")["target"]) + [-0.12, 0.0, 0.08]
                api_move(live.api_port, "left_hand", moved)
                wait_for(lambda: np.linalg.norm(np.asarray(bus.effector("left_hand")["target"]) - moved) < 0.005,
                         DEADLINE, what="the API's move of the left hand target on the bus")
                time.sleep(1.0)                      # the UI loop's next frames place the gizmo
                back = iter(enumerate((0.12, 0.10, 0.14, 0.11, 0.13)))

                def drag_back():
                    i, along = next(back)
                    if i:
                        page.screenshot(path=ARTIFACTS / f"web_e2e_drag_missed_back_{i}.png", timeout=120_000)
                    close_notifications(page)
                    grab = screen_point(moved + [along, 0, 0], *other_camera, view=view)
                    drop = screen_point(moved + [along - 0.10, 0, 0], *other_camera, view=view)
                    page.mouse.move(*grab, steps=3)
                    page.mouse.down()
                    for f in np.linspace(0, 1, 6)[1:]:
                        page.mouse.move(grab[0] + f * (drop[0] - grab[0]), grab[1] + f * (drop[1] - grab[1]))
                    page.mouse.up()
                attempt(drag_back, lambda: bus.effector("left_hand")["target"][0] < moved[0] - 0.03,
                        "the second drag, from the moved target, on the bus")
                final = np.asarray(bus.effector("left_hand")["target"])
                log(f"second drag: from {moved.round(3)} to {final.round(3)}")
                assert np.abs(final[1:] - moved[1:]).max() < 0.02, (final, moved)   # m: along the grabbed x arrow only

                # 8. kill the control node: its token leaves the bus and the page's indicator turns red
                pid = live.pid_of("control")
                assert pid is not None, live.output()
                assert "control" in bus.alive(), bus.alive()
                os.kill(pid, signal.SIGKILL)
                wait_for(lambda: "control" not in bus.alive(), DEADLINE, what="P/alive/control gone from the bus")
                page.locator('[data-node="control"][data-state="down"]').wait_for()
                colour = page.locator('[data-node="control"]').evaluate("e => getComputedStyle(e).color")
                assert colour == "rgb(214, 40, 40)", colour
                log("the connection indicator is red")
            except BaseException:
                if page is not None:
                    try:
                        page.screenshot(path=ARTIFACTS / "web_e2e_failure.png", timeout=30_000)
                    except Exception:   # noqa: BLE001 - the page itself may be what failed
                        pass
                raise
            finally:
                browser.close()
                log("browser closed")
    except BaseException:
        print(live.output())
        raise
    finally:
        if bus is not None:
            bus.close()
        live.stop()
        log("seiko run stopped")
