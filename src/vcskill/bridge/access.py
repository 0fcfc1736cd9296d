"""Who may talk to the robot: token checks, the budget of connections without hello, and a
rate-limited log of refused peers (docs/protocol.md §5.6)."""

from __future__ import annotations

import hmac
import logging
import math
import threading
import time
from collections import Counter

from vcskill.bridge.protocol import is_loopback

log = logging.getLogger("vcskill.bridge")

MIN_TOKEN_CHARS = 16
MIN_TOKEN_DISTINCT_CHARS = 8
"""Minimum strength of a token when the server binds a non-loopback address."""


class RateLimitedWarnings:
    """Warnings about refused peers, at most ``burst`` per ``window_s``; the rest are counted and
    the count is reported with the next warning logged (or by :meth:`flush`), so that a flood of
    bad logins cannot flood the log."""

    def __init__(self, burst: int = 5, window_s: float = 10.0):
        self.burst, self.window_s = burst, window_s
        self._lock = threading.Lock()
        self._window_start = -math.inf
        self._logged = 0
        self._suppressed = 0

    def warning(self, fmt: str, *args) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._window_start >= self.window_s:
                self._flush_locked()
                self._window_start, self._logged = now, 0
            if self._logged < self.burst:
                self._logged += 1
                log.warning(fmt, *args)
            else:
                self._suppressed += 1

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_locked(self) -> None:
        if self._suppressed:
            log.warning("%d more refused connections not logged (at most %d per %g s)",
                        self._suppressed, self.burst, self.window_s)
            self._suppressed = 0


def utf8(text: str) -> bytes:
    """UTF-8 bytes for a constant-time comparison; JSON may carry lone surrogates (\\ud800)."""
    return text.encode("utf-8", errors="surrogatepass")


def secrets_match(given: str, expected: str) -> bool:
    """Constant-time comparison of two strings (tokens, session ids)."""
    return hmac.compare_digest(utf8(given), utf8(expected))


def token_refusal(expected: str | None, message: dict) -> str | None:
    """Why a hello is refused for its token ("no token", ...), or None when it may pass."""
    if expected is None:
        return None
    token = message.get("token")
    if token is None:
        return "no token"
    if not isinstance(token, str):
        return "a token that is not a string"
    if not secrets_match(token, expected):
        return "a wrong token"
    return None


def check_token(token: str | None, host: str) -> None:
    """Refuse a token that is empty or padded, and for a non-loopback ``host`` a missing or weak one."""
    if token is not None:
        if not isinstance(token, str) or not token.strip():
            raise ValueError("token must be a non-empty string (not only whitespace)")
        if token != token.strip():
            raise ValueError("token has leading or trailing whitespace (a stray newline from a file?); remove it")
    if is_loopback(host):
        return
    if token is None:
        raise ValueError(
            f"refusing to serve the robot on {host!r} without a token: anyone who can reach that address "
            f"could move the robot. Bind to 127.0.0.1 (the default), or pass --token (or set "
            f"$VCSKILL_ROBOT_TOKEN) and give the same token to the learner."
        )
    if len(token) < MIN_TOKEN_CHARS or len(set(token)) < MIN_TOKEN_DISTINCT_CHARS:
        raise ValueError(
            f"the token is too weak to serve the robot on {host!r}: it needs at least {MIN_TOKEN_CHARS} "
            f"characters, {MIN_TOKEN_DISTINCT_CHARS} of them different. Make one with "
            f"python -c \"import secrets; print(secrets.token_urlsafe(24))\""
        )


def eviction_victim(pending: list, budget: int):
    """The connection to evict before one more connection without hello is admitted, or None:
    the oldest of the host that holds the most of the ``pending`` ones (each has ``host`` and
    ``opened``), so a host that floods the budget evicts its own connections first."""
    if len(pending) < budget:
        return None
    per_host = Counter(c.host for c in pending)
    most = max(per_host.values())
    return min((c for c in pending if per_host[c.host] == most), key=lambda c: c.opened)


class FailedPeers:
    """Hosts whose connections keep overrunning the budget of bytes before hello. Beyond ``limit`` such ends
    within ``window_s``, :meth:`refused` is true for the host until the window moves on: the server
    then closes its new connections at once, before any thread or parsing, so a peer that
    reconnects in a loop costs one accept each and cannot slow the learner's loop."""

    def __init__(self, limit: int, window_s: float = 1.0):
        self.limit, self.window_s = limit, window_s
        self._lock = threading.Lock()
        self._ends: dict[str, list[float]] = {}

    def failed(self, host: str) -> None:
        now = time.monotonic()
        with self._lock:
            ends = [t for t in self._ends.get(host, ()) if now - t < self.window_s][-self.limit:]
            ends.append(now)
            self._ends[host] = ends
            if len(self._ends) > 4096:  # many hosts: forget the quiet ones
                self._ends = {h: e for h, e in self._ends.items() if now - e[-1] < self.window_s}

    def refused(self, host: str) -> bool:
        now = time.monotonic()
        with self._lock:
            ends = self._ends.get(host)
            return ends is not None and len(ends) >= self.limit and now - ends[-self.limit] < self.window_s
