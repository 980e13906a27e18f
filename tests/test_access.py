"""One access rule for the API: the token on every request, exact, before the body, never in argv.

Real processes: a hub and the API (uvicorn) on loopback, reached with raw sockets; then, from a
second network namespace this test creates (``ip netns add`` + a veth pair on 10.199.x.0/30; the
test skips where the machine cannot make one), the API, the web UI and ``seiko run`` bound to the
veth address. Issue 15, item 1: before, reads and downloads needed no token, ``Bearer <token> ``
was accepted, an unauthenticated 30 MB POST took 5.3 s to get its 401, no body was too large, the
token of ``seiko run`` was in every child's environment, and the viser UI was served off loopback
with no authentication; now it is behind a login (web/gate.py).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import types
import uuid
from pathlib import Path

import pytest
from conftest import RERUN_ONCE

from seiko_teleop.server import SEIKO_CLI
from seiko_teleop.server.nodes.harness import LocalStack, free_port

pytestmark = pytest.mark.timeout(300)
TOKEN = "tok-" + uuid.uuid4().hex           # a fresh token per run
BIG = 50 * 1024 * 1024                       # bytes: the 30–100 MB bodies of the issue
FAST_S = 1.0                                 # s: a refusal that reads no body (measured ≈ 0.01 s)
CHROMIUM = Path("/usr/bin/chromium")
# the browser end-to-end test's flags (tests/test_web_e2e.py): headless, software WebGL, no network extras
CHROME_ARGS = ["--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
               "--ignore-gpu-blocklist", "--disable-gpu-rasterization", "--disable-accelerated-2d-canvas",
               "--disable-quic", "--no-first-run", "--disable-background-networking", "--disable-component-update",
               "--disable-sync"]
READS = ("/api/health", "/api/state", "/api/events", "/api/scenarios", "/api/recordings",
         "/api/recordings/tiny.rrd", "/openapi.json", "/docs")


def tiny_recording(folder: Path) -> Path:
    """A real, small .rrd for the download route."""
    import numpy as np
    import rerun as rr

    folder.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("access_test")
    rec.set_sinks(rr.FileSink(str(folder / "tiny.rrd")))
    t = np.arange(10) * 0.02
    rr.send_columns("x", indexes=[rr.TimeColumn("sim_time", duration=t)], columns=rr.Scalars.columns(scalars=t),
                    recording=rec)
    rec.disconnect()
    return folder / "tiny.rrd"


def start_api(st: LocalStack, *args: str, name: str = "api", env: dict | None = None):
    saved = st.env
    st.env = {**saved, **(env or {})}
    try:
        return st.start("api", *args, name=name)
    finally:
        st.env = saved


@pytest.fixture(scope="module")
def api(tmp_path_factory):
    with LocalStack(tmp_path_factory.mktemp("access_logs")) as st:
        st.recordings = tmp_path_factory.mktemp("access_recordings")
        tiny_recording(st.recordings)
        st.api_port = free_port()
        start_api(st, "--port", str(st.api_port), "--recordings-dir", str(st.recordings),
                  env={"SEIKO_API_TOKEN": TOKEN})
        LocalStack.wait_port(st.api_port, 90)
        yield st


def request(host: str, port: int, head: str, body_source=None, timeout: float = 30.0) -> tuple[int, bytes, float]:
    """``(status, response bytes, seconds to the status line)`` of a raw HTTP/1.1 request; the body
    (an iterable of byte chunks) is sent from a thread while the response is awaited."""
    s = socket.create_connection((host, port), timeout=timeout)
    t0 = time.monotonic()
    s.sendall(head.encode("latin-1"))

    def pump():
        try:
            for chunk in body_source or ():
                s.sendall(chunk)
        except OSError:
            pass                                            # the server closed: it did not read the body
    sender = threading.Thread(target=pump, daemon=True)
    sender.start()
    data = b""
    try:
        while b"\r\n\r\n" not in data:
            got = s.recv(65536)
            if not got:
                break
            data += got
        elapsed = time.monotonic() - t0
        head_end = data.find(b"\r\n\r\n")
        length = next((int(line.split(b":")[1]) for line in data[:head_end].split(b"\r\n")
                       if line.lower().startswith(b"content-length:")), 0)
        while len(data) < head_end + 4 + length:
            got = s.recv(65536)
            if not got:
                break
            data += got
    finally:
        s.close()
    return int(data.split(b" ")[1]), data[data.find(b"\r\n\r\n") + 4:], elapsed


def head(method: str, path: str, auth: str | None, extra: str = "") -> str:
    return (f"{method} {path} HTTP/1.1\r\nHost: seiko\r\n" + (f"Authorization: {auth}\r\n" if auth is not None else "")
            + extra + "\r\n")


def test_every_read_write_and_download_needs_the_exact_token(api):
    port = api.api_port
    writes = [("POST", "/api/controller", b'{"mode": "seiko"}'), ("POST", "/api/recording/stop", b""),
              ("POST", "/api/push/left_foot", b'{"normal_force": null}')]
    wrong = [None, "", f"Bearer {TOKEN} ", f"Bearer {TOKEN}\t", f"bearer {TOKEN}", f"Bearer  {TOKEN}",
             f"Bearer {TOKEN}x",
             f"Bearer {TOKEN[:-1]}", "Bearer", f"Basic {TOKEN}", TOKEN]
    for auth in wrong:
        for path in READS:
            status, body, _ = request("127.0.0.1", port, head("GET", path, auth))
            assert status == 401, (path, auth, body)
            assert json.loads(body)["error"]["field"] == "authorization"
        for method, path, data in writes:
            status, _, _ = request("127.0.0.1", port, head(method, path, auth, f"Content-Length: {len(data)}\r\n"),
                                   [data])
            assert status == 401, (path, auth)
    for tail in (" ", "\t", ""):           # the header line split across two TCP writes
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.sendall(f"GET /api/events HTTP/1.1\r\nHost: seiko\r\nAuthorization: Bearer {TOKEN}".encode())
        time.sleep(0.2)
        s.sendall(f"{tail}\r\n\r\n".encode())
        status = int(s.recv(4096).split(b" ")[1])
        s.close()
        assert status == (200 if tail == "" else 401), (repr(tail), status)
    twice = f"Authorization: Bearer {TOKEN}\r\n"
    assert request("127.0.0.1", port, head("GET", "/api/events", f"Bearer {TOKEN}", twice))[0] == 401
    for path in READS:                     # the token opens every door (503: no control node here)
        status, body, _ = request("127.0.0.1", port, head("GET", path, f"Bearer {TOKEN}"))
        assert status in (200, 503), (path, status, body[:200])
    status, body, _ = request("127.0.0.1", port, head("GET", "/api/recordings/tiny.rrd", f"Bearer {TOKEN}"))
    assert status == 200 and body == (api.recordings / "tiny.rrd").read_bytes()


def test_auth_and_size_are_checked_before_the_body(api):
    port = api.api_port
    chunks = [b"x" * (1024 * 1024)] * (BIG // (1024 * 1024))
    big = f"Content-Type: application/json\r\nContent-Length: {BIG}\r\n"
    status, body, t = request("127.0.0.1", port, head("POST", "/api/controller", None, big), chunks)
    print(f"unauthenticated {BIG >> 20} MB POST: {status} after {t * 1e3:.1f} ms")
    assert status == 401 and t < FAST_S
    status, body, t = request("127.0.0.1", port, head("POST", "/api/controller", f"Bearer {TOKEN}", big), chunks)
    print(f"authenticated {BIG >> 20} MB POST: {status} after {t * 1e3:.1f} ms")
    assert status == 413 and t < FAST_S and json.loads(body)["error"]["field"] == "body"

    def chunked():
        for c in chunks:
            yield f"{len(c):x}\r\n".encode() + c + b"\r\n"
        yield b"0\r\n\r\n"
    chunked_head = "Content-Type: application/json\r\nTransfer-Encoding: chunked\r\n"
    status, body, t = request("127.0.0.1", port, head("POST", "/api/disturbance", f"Bearer {TOKEN}", chunked_head),
                              chunked())
    print(f"chunked {BIG >> 20} MB POST: {status} after {t * 1e3:.1f} ms")
    assert status == 413 and t < FAST_S

    stop, worst = threading.Event(), []

    def upload():                           # big bodies keep arriving while the health route is asked
        while not stop.is_set():
            request("127.0.0.1", port, head("POST", "/api/controller", f"Bearer {TOKEN}", big), chunks[:8])
    uploader = threading.Thread(target=upload, daemon=True)
    uploader.start()
    try:
        for _ in range(10):
            status, _, t = request("127.0.0.1", port, head("GET", "/api/health", f"Bearer {TOKEN}"))
            assert status == 200
            worst.append(t)
    finally:
        stop.set()
        uploader.join(30)
    print(f"/api/health during uploads: worst {max(worst) * 1e3:.1f} ms")
    assert max(worst) < FAST_S


def test_the_token_never_comes_from_argv(api, tmp_path):
    out = subprocess.run([*SEIKO_CLI, "api", "--api-token", TOKEN, "--connect",
                          api.endpoint, "--prefix", api.prefix], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "ps" in out.stderr and "--api-token-file" in out.stderr, out.stderr
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n")
    port = free_port()
    proc = start_api(api, "--port", str(port), "--api-token-file", str(token_file), name="file_api",
                     env={"SEIKO_API_TOKEN": ""})
    LocalStack.wait_port(port, 90)
    assert TOKEN.encode() not in Path(f"/proc/{proc.pid}/cmdline").read_bytes()
    assert TOKEN.encode() not in Path(f"/proc/{proc.pid}/environ").read_bytes()
    assert request("127.0.0.1", port, head("GET", "/api/events", None))[0] == 401
    assert request("127.0.0.1", port, head("GET", "/api/events", f"Bearer {TOKEN}"))[0] == 200
    api.stop("file_api")


# --- off loopback, from a second network namespace -------------------------------------------------------
def sh(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=30)


@pytest.fixture(scope="module")
def netns():
    """A namespace joined to this one by a veth pair: host 10.199.<k>.1, namespace 10.199.<k>.2."""
    tag = uuid.uuid4().hex[:6]
    ns, here, there = f"seiko_{tag}", f"vs{tag}a", f"vs{tag}b"
    k = int(tag[:2], 16)
    host_ip, ns_ip = f"10.199.{k}.1", f"10.199.{k}.2"
    steps = [("ip", "netns", "add", ns), ("ip", "link", "add", here, "type", "veth", "peer", "name", there),
             ("ip", "link", "set", there, "netns", ns), ("ip", "addr", "add", f"{host_ip}/30", "dev", here),
             ("ip", "link", "set", here, "up"),
             ("ip", "netns", "exec", ns, "ip", "addr", "add", f"{ns_ip}/30", "dev", there),
             ("ip", "netns", "exec", ns, "ip", "link", "set", there, "up"),
             ("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")]
    try:
        for step in steps:
            done = sh(*step)
            if done.returncode != 0:
                pytest.skip(f"cannot make a network namespace here ({' '.join(step)}: {done.stderr.strip()})")
        yield ns, host_ip
    finally:
        sh("ip", "netns", "del", ns)           # takes the veth pair with it
        sh("ip", "link", "del", here)


def from_namespace(ns: str, host: str, port: int, paths: list[tuple[str, str]], token: str | None) -> list[int]:
    """Statuses of requests made by a client process inside ``ns``."""
    code = ("import http.client, json, sys\n"
            "host, port, token, paths = sys.argv[1], int(sys.argv[2]), sys.argv[3], json.loads(sys.argv[4])\n"
            "out = []\n"
            "for method, path in paths:\n"
            "    c = http.client.HTTPConnection(host, port, timeout=20)\n"
            "    h = {'Authorization': 'Bearer ' + token} if token else {}\n"
            "    body = b'{}' if method == 'POST' else None\n"
            "    if body is not None: h['Content-Type'] = 'application/json'\n"
            "    c.request(method, path, body=body, headers=h)\n"
            "    out.append(c.getresponse().status)\n"
            "    c.close()\n"
            "print(json.dumps(out))\n")
    done = subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", code, host, str(port), token or "",
                           json.dumps(paths)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_off_loopback_every_door_is_shut_without_the_token(api, netns):
    ns, host_ip = netns
    out = subprocess.run([*SEIKO_CLI, "api", "--host", host_ip, "--connect", api.endpoint,
                          "--prefix", api.prefix], capture_output=True, text=True, timeout=60,
                         env={**api.env, "SEIKO_API_TOKEN": ""})
    assert out.returncode == 2 and "not a loopback address" in out.stderr
    port = free_port()
    start_api(api, "--host", host_ip, "--port", str(port), "--recordings-dir", str(api.recordings), name="off_api",
              env={"SEIKO_API_TOKEN": TOKEN})
    deadline = time.monotonic() + 90
    while socket.socket().connect_ex((host_ip, port)) != 0:
        assert time.monotonic() < deadline, api.log("off_api")
        time.sleep(0.2)
    paths = [("GET", p) for p in READS] + [("POST", "/api/controller"), ("POST", "/api/recording/stop")]
    assert from_namespace(ns, host_ip, port, paths, None) == [401] * len(paths)
    assert from_namespace(ns, host_ip, port, paths, TOKEN + " ") == [401] * len(paths)
    with_token = from_namespace(ns, host_ip, port, paths, TOKEN)
    assert 401 not in with_token and with_token[READS.index("/api/recordings/tiny.rrd")] == 200, with_token
    api.stop("off_api")


UI_CLIENT = """
import asyncio, http.client, json, sys, urllib.parse
import websockets.asyncio.client as wsc, websockets.exceptions as wse
host, port, token, part = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
out = {}

def get(path, headers=None, method="GET", body=None):
    c = http.client.HTTPConnection(host, port, timeout=30)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, dict((k.lower(), v) for k, v in r.getheaders()), data

def login(value):
    return get("/login", {"Content-Type": "application/x-www-form-urlencoded"}, "POST",
               urllib.parse.urlencode({"token": value}))

async def socket(headers):
    try:
        async with wsc.connect(f"ws://{host}:{port}/", subprotocols=["viser-v1.1.1"], additional_headers=headers,
                               max_size=None, open_timeout=20) as ws:
            first = await asyncio.wait_for(ws.recv(), 20)
            return [101, ws.subprotocol, isinstance(first, bytes), len(first)]
    except wse.InvalidStatus as exc:
        return [exc.response.status_code]

if part == "doors":
    status, headers, _ = get("/", {"Accept": "text/html"})
    out["page without login"] = [status, headers.get("location")]
    out["post without login"] = get("/", method="POST", body=b"{}")[0]
    out["login form"] = get("/login")[0]
    out["wrong bearer"] = get("/", {"Authorization": "Bearer " + token + " "})[0]
    out["bearer"] = get("/", {"Authorization": "Bearer " + token})[0]
    out["wrong tokens"] = [login(t)[0] for t in ("", token + " ", token[:-1], token.upper())]
    status, headers, _ = login(token)
    cookie = headers.get("set-cookie", "").split(";")[0]
    out["login"] = [status, headers.get("location"), cookie.split("=")[0], "HttpOnly" in headers.get("set-cookie", ""),
                    "SameSite=Strict" in headers.get("set-cookie", "")]
    status, _, page = get("/", {"Cookie": cookie, "Accept-Encoding": "identity"})
    out["page with login"] = [status, b"<!doctype html>" in page[:200].lower()]
    status, headers, body = get("/", {"Cookie": cookie, "Accept-Encoding": "identity"}, "HEAD")
    out["head with login"] = [status, int(headers.get("content-length", -1)) == len(page), body == b""]
    out["forged cookie"] = get("/", {"Cookie": "seiko_ui=9999999999.00", "Accept": "text/html"})[0]
    out["socket without login"] = asyncio.run(socket({}))
    out["socket with login"] = asyncio.run(socket({"Cookie": cookie}))
else:
    out["brute force"] = [login("x" + str(i))[0] for i in range(5)] + [login(token)[0]]
print(json.dumps(out))
"""


@pytest.fixture(scope="module")
def gated(api, netns, tmp_path_factory):
    """``seiko run --host <veth address>`` with a token: the UI behind its login (web/gate.py)."""
    ns, host_ip = netns
    tmp = tmp_path_factory.mktemp("gated")
    token_file = tmp / "token"
    token_file.write_text(TOKEN + "\n")
    ports = {k: free_port() for k in ("api", "web", "bus")}
    run = subprocess.Popen([*SEIKO_CLI, "run", "--host", host_ip, "--api-token-file",
                            str(token_file), "--api-port", str(ports["api"]), "--web-port", str(ports["web"]),
                            "--bus-port", str(ports["bus"]), "--prefix", f"access_{uuid.uuid4().hex[:6]}",
                            "--recordings-dir", str(tmp / "rec"), "--no-restart", "--realtime", "off"],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                           env={**api.env, "SEIKO_API_TOKEN": ""}, start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(run.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 180
        for port in (ports["api"], ports["web"]):
            while socket.socket().connect_ex((host_ip, port)) != 0:
                assert run.poll() is None and time.monotonic() < deadline, "".join(lines)
                time.sleep(0.3)
        yield types.SimpleNamespace(ns=ns, host=host_ip, ports=ports, run=run, lines=lines)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGTERM)
        try:
            run.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
        reader.join(10)
        print("".join(lines))


def ui_client(gated, part: str) -> dict:
    done = subprocess.run(["ip", "netns", "exec", gated.ns, sys.executable, "-c", UI_CLIENT, gated.host,
                           str(gated.ports["web"]), TOKEN, part], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    print(done.stdout)
    return json.loads(done.stdout)


def test_off_loopback_the_web_ui_needs_a_login_and_seiko_run_puts_it_behind_one(api, gated):
    """Issue 15 item 1, the UI's door: before, viser was served to the network with no authentication
    (then, refused off loopback). Now ``seiko web`` off loopback needs the token, and ``seiko run
    --host X`` serves the UI on X behind a login (web/gate.py), viser itself on 127.0.0.1 only."""
    web = subprocess.run([*SEIKO_CLI, "web", "--host", gated.host, "--port", str(free_port()),
                          "--connect", api.endpoint, "--prefix", api.prefix], capture_output=True, text=True,
                         timeout=120, env={**api.env, "SEIKO_API_TOKEN": ""})
    assert web.returncode == 2 and "not a loopback address" in web.stderr, web.stderr

    kids = [int(p) for p in Path(f"/proc/{gated.run.pid}/task/{gated.run.pid}/children").read_text().split()]
    assert len(kids) >= 5
    for pid in kids:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        environ = Path(f"/proc/{pid}/environ").read_bytes()
        assert TOKEN.encode() not in b" ".join(argv) and TOKEN.encode() not in environ, argv
        assert b"SEIKO_API_TOKEN=" not in environ, argv
        if argv[3:4] == [b"web"]:
            assert argv[argv.index(b"--host") + 1] == gated.host.encode() and b"--api-token-file" in argv, argv
    ns, host, ports = gated.ns, gated.host, gated.ports
    assert from_namespace(ns, host, ports["api"], [("GET", "/api/events")] * 2, None) == [401, 401]
    assert from_namespace(ns, host, ports["api"], [("GET", "/api/events")], TOKEN) == [200]
    ui = ui_client(gated, "doors")
    assert ui["page without login"] == [303, "/login"]
    assert ui["post without login"] == 401 and ui["login form"] == 200
    assert ui["wrong bearer"] == 401 and ui["bearer"] == 200
    assert ui["wrong tokens"] == [401] * 4
    assert ui["login"] == [303, "/", "seiko_ui", True, True]
    assert ui["page with login"] == [200, True]          # viser's page, through the gate
    assert ui["head with login"] == [200, True, True]
    assert ui["forged cookie"] == 303
    assert ui["socket without login"] == [403]
    status, subprotocol, binary, size = ui["socket with login"]
    assert status == 101 and subprotocol == "viser-v1.1.1" and binary and size > 0   # viser's first message
    out = "".join(gated.lines)
    assert f"web     http://{host}:{ports['web']}   (behind a login" in out, out
    assert "web: INFO server listening on 127.0.0.1:" in out, out          # viser itself: loopback only


@RERUN_ONCE           # a browser: the one kind of flakiness a rerun is for
def test_a_browser_off_loopback_logs_in_and_gets_the_live_ui(gated, tmp_path):
    """Chromium, run inside the second namespace, is sent to the login, refused a wrong token, and
    after the right one gets viser's page and its live state (the control node's indicator up)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")
    if not CHROMIUM.exists():
        pytest.skip("Debian's chromium is missing (scripts/install_chromium.sh installs it; make test runs it)")
    wrapper = tmp_path / "chromium-in-namespace"
    wrapper.write_text(f'#!/bin/sh\nexec ip netns exec {gated.ns} {CHROMIUM} "$@"\n')
    wrapper.chmod(0o755)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=str(wrapper),
                                                        headless=True, args=CHROME_ARGS,
                                                        viewport={"width": 960, "height": 640})
        try:
            browser.set_default_timeout(180_000)
            page = browser.new_page()
            page.goto(f"http://{gated.host}:{gated.ports['web']}/")
            assert page.url.endswith("/login")
            page.fill("#token", TOKEN + "x")
            page.click("input[type=submit]")
            assert page.locator(".error").inner_text() == "That is not the token." and page.url.endswith("/login")
            page.fill("#token", TOKEN)
            page.click("input[type=submit]")
            t0 = time.monotonic()
            page.locator('[data-node="control"][data-state="up"]').wait_for()
            print(f"logged in: live UI after {time.monotonic() - t0:.1f} s")
            assert page.url == f"http://{gated.host}:{gated.ports['web']}/"
            cookie = next(c for c in browser.cookies() if c["name"] == "seiko_ui")
            assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
        finally:
            browser.close()


def test_off_loopback_wrong_logins_are_limited(gated):
    """After 5 wrong tokens from one address in 60 s, even the right one waits (429). Last in the
    module: it locks the namespace's address out of the login for a minute."""
    assert ui_client(gated, "brute")["brute force"] == [401] * 5 + [429]
