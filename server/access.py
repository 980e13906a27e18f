"""One access rule for the HTTP doors of the live service (the API; the web UI's start-up check).

- **The token** comes from a file (``--api-token-file FILE``, one line; a final newline is not part
  of it) or the environment (``SEIKO_API_TOKEN``), never from the command line, where ``ps`` and
  every child's argv would show it. ``seiko run`` hands it to its children in a private file
  (mode 0600) and takes it out of their environment.
- **With a token every request needs it**, reads and downloads as well as writes:
  ``Authorization: Bearer <token>``, compared byte for byte in constant time
  (:func:`hmac.compare_digest`): a token with a trailing space, another case or another scheme is
  refused with 401.
- **Before the body**: :class:`Gate` is ASGI middleware in front of FastAPI; it checks the token
  from the headers before one byte of the body is read, then refuses a body larger than
  :data:`MAX_BODY_BYTES` (413) from its ``Content-Length``, or, for a chunked body, as soon as the
  bytes received pass the limit. A refused request never reaches the JSON parser.
- Off loopback a token is required (the API and the web UI refuse to start without one).

Every refusal is the API's error envelope ``{"ok": false, "protocol": 1, "error": {"field",
"message", "kind"}}``.
"""

from __future__ import annotations

import hmac
import ipaddress
import json
import os
import re
import tempfile
from pathlib import Path

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from seiko_teleop.server.protocol import PROTOCOL

TOKEN_ENV = "SEIKO_API_TOKEN"
MAX_BODY_BYTES = 64 * 1024          # the largest command is < 1 KiB
ARGV_REFUSAL = ("--api-token puts the token on the command line, where `ps` shows it to every user; "
                "give --api-token-file FILE (one line) or set SEIKO_API_TOKEN")


class TokenError(ValueError):
    """The token file cannot be read, or holds no token."""


def loopback(host: str) -> bool:
    """Whether a bind address reaches only this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(path: str | Path | None = None, environ=os.environ) -> str | None:
    """The token from ``path`` (its first line, the final newline dropped, nothing else stripped)
    or else from ``SEIKO_API_TOKEN``; None when neither gives one. :class:`TokenError` when the
    file is unreadable or empty."""
    if path is not None:
        try:
            text = Path(path).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise TokenError(f"--api-token-file {path}: {exc}") from None
        token = text.split("\n", 1)[0].removesuffix("\r")
        if not token:
            raise TokenError(f"--api-token-file {path}: the first line is empty")
        return token
    return environ.get(TOKEN_ENV) or None


def write_token_file(token: str) -> Path:
    """A private file (0600, in a fresh 0700 directory) holding ``token``, for child processes."""
    folder = Path(tempfile.mkdtemp(prefix="seiko_token_"))
    path = folder / "api-token"
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    return path


def remove_token_file(path: Path | None) -> None:
    if path is not None:
        path.unlink(missing_ok=True)
        path.parent.rmdir()


def authorised(header: bytes | None, token: str) -> bool:
    """Whether an ``Authorization`` header value is exactly ``Bearer <token>`` (constant time)."""
    return hmac.compare_digest(header or b"", b"Bearer " + token.encode("utf-8"))


def envelope(field: str, message: str, kind: str) -> bytes:
    return json.dumps({"ok": False, "protocol": PROTOCOL,
                       "error": {"field": field, "message": message, "kind": kind}}).encode()


class Gate:
    """ASGI middleware: the token (when set) on every HTTP request, then the body-size limit, both
    before the application reads the body. WebSocket and lifespan scopes pass through unchanged
    (the API serves none)."""

    def __init__(self, app, token: str | None, max_body: int = MAX_BODY_BYTES):
        self.app, self.token, self.max_body = app, token, int(max_body)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {}
        for k, v in scope.get("headers", ()):
            headers.setdefault(k.lower(), []).append(v)
        if self.token is not None:
            given = headers.get(b"authorization", [])
            if len(given) != 1 or not authorised(given[0], self.token):
                return await _refuse(send, 401, "authorization", "a valid 'Authorization: Bearer <token>' header "
                                     "is required for every request to this server", "invalid",
                                     [(b"www-authenticate", b'Bearer realm="seiko"')])
        length = headers.get(b"content-length", [])
        if length:
            try:
                n = int(length[0])
            except ValueError:
                return await _refuse(send, 400, "content-length", f"not a number: {length[0][:40]!r}", "invalid")
            if n > self.max_body:
                return await _refuse(send, 413, "body", f"{n} bytes; the limit is {self.max_body} bytes",
                                     "invalid")
            return await self.app(scope, receive, send)
        if scope.get("method") in ("GET", "HEAD", "OPTIONS", "DELETE"):
            return await self.app(scope, receive, send)
        return await self._chunked(scope, receive, send)

    async def _chunked(self, scope, receive, send):
        """A body without ``Content-Length``: read it here up to the limit, then replay it."""
        try:
            body = await read_body(receive, self.max_body)
        except BodyTooLarge:
            return await _refuse(send, 413, "body", f"more than {self.max_body} bytes; the limit is "
                                 f"{self.max_body} bytes", "invalid")
        if body is None:
            return
        done = False

        async def replay():
            nonlocal done
            if done:
                return await receive()
            done = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await self.app(scope, replay, send)


class BodyTooLarge(ValueError):
    """A request body passed the limit :func:`read_body` was given."""


async def read_body(receive, limit: int) -> bytes | None:
    """The whole body of an ASGI HTTP request, counted as it arrives: :class:`BodyTooLarge` as soon
    as it passes ``limit`` bytes (the rest is never read), None if the client went away."""
    parts, size = [], 0
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return None
        size += len(message.get("body", b""))
        if size > limit:
            raise BodyTooLarge(size)
        parts.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(parts)


_PADDED_AUTH = re.compile(rb"(?im)^(authorization[ \t]*:[^\r\n]*?)([ \t]+)(\r?)$")


class ExactHeaderProtocol(H11Protocol):
    """uvicorn's h11 protocol, except that whitespace ending an ``Authorization`` header line is
    kept as part of the value (as ``!``): HTTP parsers drop it (RFC 9110 §5.5), which would make
    ``Bearer <token> `` equal to the token. While a request's headers are incomplete, a partial last
    line (< 8 KiB) is held back until its end arrives, so a line split across TCP reads is seen whole."""

    _held = b""

    def data_received(self, data: bytes) -> None:
        data, self._held = self._held + data, b""
        if self.conn.their_state is h11.IDLE and b"\r\n\r\n" not in data and b"\n\n" not in data:
            cut = data.rfind(b"\n") + 1
            if len(data) - cut < 8192:
                data, self._held = data[:cut], data[cut:]
        if b"uthorization" in data or b"UTHORIZATION" in data:
            data = _PADDED_AUTH.sub(lambda m: m.group(1) + b"!" * len(m.group(2)) + m.group(3), data)
        if data:
            super().data_received(data)


async def _refuse(send, status: int, field: str, message: str, kind: str, extra=()) -> None:
    body = envelope(field, message, kind)
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close"), *extra]})
    await send({"type": "http.response.body", "body": body})
