"""The UI gate's session cookie and header rule (web/gate.py), without processes.

The gate itself is tested on real processes from a second network namespace, with a browser, in
tests/test_access.py; here the cookie's signature and expiry, which those tests cannot reach in
12 hours."""

from __future__ import annotations

from seiko_teleop.web.gate import COOKIE, SESSION_S, UiGate

TOKEN = "tok-gate"


class Clock:
    def __init__(self, t: float):
        self.t = t

    def __call__(self) -> float:
        return self.t


def cookie_header(value: str) -> list[tuple[bytes, bytes]]:
    return [(b"cookie", f"theme=dark; {COOKIE}={value}; other=1".encode())]


def test_a_session_cookie_is_valid_until_it_expires_and_only_from_its_own_gate():
    clock = Clock(1.8e9)
    gate = UiGate(TOKEN, ("127.0.0.1", 1), clock=clock)
    value = gate.session_cookie()
    expiry, _, signature = value.partition(".")
    assert int(expiry) == int(1.8e9 + SESSION_S) and len(signature) == 64
    assert gate.valid_session(value) and gate.allowed(cookie_header(value))
    clock.t += SESSION_S - 1.0
    assert gate.valid_session(value)
    clock.t += 2.0                                                   # 1 s past the expiry
    assert not gate.valid_session(value) and not gate.allowed(cookie_header(value))
    clock.t = 1.8e9
    later = str(int(expiry) + 3600)
    assert not gate.valid_session(f"{later}.{signature}")            # the expiry moved: the signature fails
    flipped = signature[:-1] + ("0" if signature[-1] != "0" else "1")
    assert not gate.valid_session(f"{expiry}.{flipped}")
    for junk in ("", ".", "abc", f"{expiry}", f"-{expiry}.{signature}", f"{expiry}.{signature}x"):
        assert not gate.valid_session(junk), junk
    other = UiGate(TOKEN, ("127.0.0.1", 1), clock=clock)             # another process: another key
    assert not other.valid_session(value)


def test_the_header_rule_is_the_apis_exact_bearer_token():
    gate = UiGate(TOKEN, ("127.0.0.1", 1))
    assert gate.allowed([(b"authorization", f"Bearer {TOKEN}".encode())])
    for wrong in (f"Bearer {TOKEN}!", f"bearer {TOKEN}", TOKEN, f"Bearer {TOKEN[:-1]}", ""):
        assert not gate.allowed([(b"authorization", wrong.encode())]), wrong
    twice = [(b"authorization", f"Bearer {TOKEN}".encode())] * 2
    assert not gate.allowed(twice)
    # a wrong header is not rescued by a valid cookie
    assert not gate.allowed([(b"authorization", b"Bearer no"), *cookie_header(gate.session_cookie())])
    assert not gate.allowed([])
