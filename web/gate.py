"""The web UI's door: a login in front of viser when the service has a token (issue 15, item 1).

viser (1.1) serves its page and its WebSocket with no authentication hook. When the service has a
token (``--api-token-file FILE`` or ``SEIKO_API_TOKEN``, the API's token, ``server/access.py``),
``seiko web`` binds viser to 127.0.0.1 on a free port and puts this gate on the host and port the
user asked for. The rule is the API's rule, written for a browser:

- ``GET /login`` is a form for the token. ``POST /login`` (form field ``token``, body ≤
  :data:`MAX_LOGIN_BYTES`) compares it with the token byte for byte in constant time; when it is
  exact, the answer sets the session cookie and redirects to ``/`` (303). A wrong token gets 401
  and the form again; after :data:`MAX_FAILURES` wrong ones from one address within
  :data:`FAILURE_WINDOW_S`, that address gets 429 until the window has passed.
- Every other request needs the session cookie, or ``Authorization: Bearer <token>`` as on the API.
  Then an HTTP ``GET``/``HEAD`` is forwarded to viser and a WebSocket is relayed to viser's, both
  ways. Without either, a ``GET`` is redirected to ``/login``; a wrong ``Authorization`` header, or
  any other method, gets 401 with the API's error envelope; a WebSocket is refused at its handshake
  (403).
- The cookie is ``seiko_ui=<expiry>.<HMAC-SHA256(key, expiry)>`` (expiry in Unix seconds, the key
  random per process: a restart of the UI ends every session), ``HttpOnly; SameSite=Strict;
  Path=/``, valid :data:`SESSION_S`. ``GET /logout`` clears it.

The gate speaks plain HTTP, like the API. On a network you do not trust, put TLS in front of both
(a reverse proxy) or reach them through an SSH tunnel (docs/ui.md, *Access*).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import html
import secrets
import threading
import time
from collections import deque
from urllib.parse import parse_qs

import h11

from seiko_teleop.server.access import BodyTooLarge, ExactHeaderProtocol, authorised, envelope, read_body

COOKIE = "seiko_ui"
SESSION_S = 12 * 3600            # s a login lasts
MAX_LOGIN_BYTES = 4096           # the login form's body
MAX_FAILURES, FAILURE_WINDOW_S = 5, 60.0
MAX_WS_BYTES = 64 * 1024 * 1024  # viser's own limit is 50 MB per message
UPSTREAM_TIMEOUT_S = 10.0

LOGIN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>SEIKO Teleop: log in</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>body{{font-family:sans-serif;max-width:24rem;margin:4rem auto;padding:0 1rem}}
input{{width:100%;padding:.5rem;margin:.5rem 0;box-sizing:border-box}}.error{{color:#b00020}}</style></head>
<body><h1>SEIKO Teleop</h1>
<p>This robot's service needs its access token (the one given to <code>seiko run</code> with
<code>--api-token-file</code> or <code>SEIKO_API_TOKEN</code>).</p>
{error}
<form method="post" action="/login">
<label for="token">Token</label>
<input id="token" name="token" type="password" autocomplete="current-password" autofocus required>
<input type="submit" value="Log in"></form></body></html>
"""


class UiGate:
    """ASGI application: the login, then viser's HTTP and WebSocket relayed from ``upstream``.

    ``token``: the service's token (str). ``upstream``: (host, port) of the viser server.
    ``clock``: Unix time in s (the cookie's expiry)."""

    def __init__(self, token: str, upstream: tuple[str, int], clock=time.time):
        self.token = token.encode("utf-8")
        self.upstream = upstream
        self.clock = clock
        self._key = secrets.token_bytes(32)
        self._failures: dict[str, deque] = {}

    # --- the cookie -------------------------------------------------------------------------------
    def _signature(self, expiry: str) -> str:
        return hmac.new(self._key, expiry.encode(), hashlib.sha256).hexdigest()

    def session_cookie(self) -> str:
        """A fresh session's cookie value."""
        expiry = str(int(self.clock() + SESSION_S))
        return f"{expiry}.{self._signature(expiry)}"

    def valid_session(self, value: str) -> bool:
        """Whether a cookie value is one this gate signed and has not expired."""
        expiry, _, signature = value.partition(".")
        if not expiry.isdigit() or not hmac.compare_digest(signature.encode(), self._signature(expiry).encode()):
            return False
        return int(expiry) > self.clock()

    def allowed(self, headers: list[tuple[bytes, bytes]]) -> bool:
        """Whether a request's headers carry a valid session cookie or exactly ``Bearer <token>``."""
        auth = [v for k, v in headers if k.lower() == b"authorization"]
        if auth:
            return len(auth) == 1 and authorised(auth[0], self.token.decode("utf-8"))
        for k, v in headers:
            if k.lower() == b"cookie":
                for part in v.decode("latin-1").split(";"):
                    name, _, value = part.strip().partition("=")
                    if name == COOKIE and self.valid_session(value):
                        return True
        return False

    # --- ASGI -------------------------------------------------------------------------------------
    async def __call__(self, scope, receive, send):
        if scope["type"] == "http":
            return await self._http(scope, receive, send)
        if scope["type"] == "websocket":
            return await self._websocket(scope, receive, send)
        if scope["type"] == "lifespan":
            while True:
                message = await receive()
                kind = message["type"].rsplit(".", 1)[-1]
                await send({"type": f"lifespan.{kind}.complete"})
                if kind == "shutdown":
                    return

    async def _http(self, scope, receive, send):
        path, method = scope["path"], scope["method"]
        if path == "/login":
            if method == "POST":
                return await self._login(scope, receive, send)
            return await _respond(send, 200, _login_page(), "text/html; charset=utf-8")
        if path == "/logout":
            cleared = f"{COOKIE}=; Max-Age=0; Path=/; HttpOnly; SameSite=Strict".encode()
            return await _respond(send, 303, b"", "text/plain", [(b"location", b"/login"), (b"set-cookie", cleared)])
        if not self.allowed(scope["headers"]):
            if method in ("GET", "HEAD") and not any(k.lower() == b"authorization" for k, _ in scope["headers"]):
                return await _respond(send, 303, b"", "text/plain", [(b"location", b"/login")])
            return await _respond(send, 401, envelope("authorization", "log in at /login, or send "
                                                      "'Authorization: Bearer <token>'", "invalid"), "application/json")
        if method not in ("GET", "HEAD"):
            return await _respond(send, 405, envelope("method", f"{method}: the UI serves GET and HEAD only",
                                                      "invalid"), "application/json", [(b"allow", b"GET, HEAD")])
        encoding = next((v for k, v in scope["headers"] if k.lower() == b"accept-encoding"), b"identity")
        try:          # viser's server answers GET only: a HEAD is its GET without the body
            status, headers, body = await asyncio.wait_for(self._fetch(_target(scope), encoding), UPSTREAM_TIMEOUT_S)
        except (OSError, TimeoutError, h11.ProtocolError) as exc:
            return await _respond(send, 502, envelope("upstream", f"the viser server did not answer: {exc!r}",
                                                      "unavailable"), "application/json")
        keep = (b"content-type", b"content-encoding", b"cache-control", b"last-modified", b"etag")
        await send({"type": "http.response.start", "status": status,
                    "headers": [(k, v) for k, v in headers if k.lower() in keep]
                    + [(b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": b"" if method == "HEAD" else body})

    async def _login(self, scope, receive, send):
        client = (scope.get("client") or ("?", 0))[0]
        now = time.monotonic()
        for address in [a for a, times in self._failures.items() if not times or now - times[-1] > FAILURE_WINDOW_S]:
            del self._failures[address]                    # windows that have passed
        recent = self._failures.setdefault(client, deque())
        while recent and now - recent[0] > FAILURE_WINDOW_S:
            recent.popleft()
        if len(recent) >= MAX_FAILURES:
            wait = int(FAILURE_WINDOW_S - (now - recent[0])) + 1
            return await _respond(send, 429, _login_page(f"Too many wrong tokens from {client}: try again in "
                                                         f"{wait} s."), "text/html; charset=utf-8",
                                  [(b"retry-after", str(wait).encode())])
        try:
            body = await read_body(receive, MAX_LOGIN_BYTES)
        except BodyTooLarge:
            return await _respond(send, 413, envelope("body", f"more than {MAX_LOGIN_BYTES} bytes; the "
                                                      "login form is smaller", "invalid"), "application/json")
        if body is None:
            return
        try:
            given = parse_qs(body.decode("utf-8"), keep_blank_values=True).get("token", [])
        except UnicodeDecodeError:
            given = []
        if len(given) == 1 and hmac.compare_digest(given[0].encode("utf-8"), self.token):
            self._failures.pop(client, None)
            cookie = f"{COOKIE}={self.session_cookie()}; Max-Age={SESSION_S}; Path=/; HttpOnly; SameSite=Strict"
            return await _respond(send, 303, b"", "text/plain", [(b"location", b"/"), (b"set-cookie", cookie.encode())])
        recent.append(now)
        return await _respond(send, 401, _login_page("That is not the token."), "text/html; charset=utf-8")

    async def _fetch(self, target: str, encoding: bytes):
        """(status, headers, body) of one GET to viser (which answers with a length and closes)."""
        host, port = self.upstream
        reader, writer = await asyncio.open_connection(host, port)
        try:
            conn = h11.Connection(h11.CLIENT)
            writer.write(conn.send(h11.Request(method="GET", target=target, headers=[
                ("Host", f"{host}:{port}"), ("Accept-Encoding", encoding), ("Connection", "close")])))
            writer.write(conn.send(h11.EndOfMessage()))
            await writer.drain()
            status, headers, parts = 502, [], []
            while True:
                event = conn.next_event()
                if event is h11.NEED_DATA:
                    conn.receive_data(await reader.read(65536))
                elif isinstance(event, h11.Response):
                    status, headers = event.status_code, list(event.headers)
                elif isinstance(event, h11.Data):
                    parts.append(bytes(event.data))
                elif isinstance(event, h11.EndOfMessage | h11.ConnectionClosed):
                    return status, headers, b"".join(parts)
        finally:
            writer.close()

    async def _websocket(self, scope, receive, send):
        import websockets.asyncio.client
        import websockets.exceptions

        if (await receive())["type"] != "websocket.connect":
            return
        if not self.allowed(scope["headers"]):
            return await send({"type": "websocket.close", "code": 1008})      # before accept: 403
        host, port = self.upstream
        try:
            upstream = await websockets.asyncio.client.connect(
                f"ws://{host}:{port}{_target(scope)}", subprotocols=scope.get("subprotocols") or None,
                max_size=MAX_WS_BYTES, compression=None, open_timeout=UPSTREAM_TIMEOUT_S)
        except (OSError, TimeoutError, websockets.exceptions.WebSocketException):
            return await send({"type": "websocket.close", "code": 1011})
        await send({"type": "websocket.accept", "subprotocol": upstream.subprotocol})

        async def to_viser():
            while True:
                message = await receive()
                if message["type"] == "websocket.disconnect":
                    return
                data = message.get("bytes")
                await upstream.send(data if data is not None else message.get("text", ""))

        async def to_browser():
            async for data in upstream:
                payload = {"bytes": data} if isinstance(data, bytes) else {"text": data}
                await send({"type": "websocket.send", **payload})
            await send({"type": "websocket.close", "code": 1000})

        tasks = [asyncio.ensure_future(to_viser()), asyncio.ensure_future(to_browser())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()


def _target(scope) -> str:
    """The request target (path and query, as received) of an ASGI scope."""
    path = scope.get("raw_path") or scope["path"].encode("utf-8")
    query = scope.get("query_string") or b""
    return (path + (b"?" + query if query else b"")).decode("latin-1")


def _login_page(error: str = "") -> bytes:
    return LOGIN_PAGE.format(error=f'<p class="error">{html.escape(error)}</p>' if error else "").encode()


async def _respond(send, status: int, body: bytes, content_type: str, extra=()) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", content_type.encode()), (b"content-length", str(len(body)).encode()),
                            (b"cache-control", b"no-store"), *extra]})
    await send({"type": "http.response.body", "body": body})


class GateServer:
    """:class:`UiGate` served by uvicorn on ``host:port`` in a daemon thread; :meth:`close` stops it."""

    def __init__(self, token: str, host: str, port: int, upstream: tuple[str, int]):
        import uvicorn

        self.host, self.port = host, port
        config = uvicorn.Config(UiGate(token, upstream), host=host, port=port, log_level="warning",
                                http=ExactHeaderProtocol, ws="websockets-sansio", ws_max_size=MAX_WS_BYTES,
                                ws_per_message_deflate=False, lifespan="on")
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, name="ui-gate", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 30.0
        while not self._server.started:
            if not self._thread.is_alive():
                raise OSError(f"the UI gate could not listen on {host}:{port}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"the UI gate did not start on {host}:{port} in 30 s")
            time.sleep(0.02)

    def close(self) -> None:
        self._server.should_exit = True
        self._thread.join(10.0)
