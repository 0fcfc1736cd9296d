"""One TCP connection of the bridge server: its state, and writing and closing it safely.

A connection's socket is written only by its own thread. Sending gives up when the peer does not
take the line in time, or at once when the server stops (``abandon``); a line cut off mid-way
marks the connection ``cut`` and nothing more is written to it (docs/protocol.md §1,
"Backpressure").
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from dataclasses import dataclass, field

from vcskill.bridge.protocol import LineReader, encode, error_message

log = logging.getLogger("vcskill.bridge")

POLL_S = 0.1
"""How often blocked reads and sends wake up to check time limits, kicks and shutdown."""


@dataclass(eq=False)
class Connection:
    sock: socket.socket
    peer: str  # "host:port", for messages
    host: str  # the peer's address, for the per-host eviction order
    reader: LineReader
    greeted: bool = False  # this connection is (or was) the learner
    closing: bool = False  # on its way out: no longer counts against the budget
    kick: tuple[str, str] | None = None  # (code, message) another thread asks it to close with
    thread: threading.Thread | None = None
    opened: float = field(default_factory=time.monotonic)
    unauthenticated_bytes: int = 0  # bytes of the lines handled before its hello
    cut: bool = False  # a reply was cut off mid-line: nothing more may be written

    @classmethod
    def accepted(cls, sock: socket.socket, peer, limit: int) -> Connection:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
        except OSError:
            pass
        return cls(sock, peer_name(peer), peer_host(peer), LineReader(sock, limit))

    def send(self, reply: dict, within_s: float, abandon: threading.Event) -> bool:
        """Deliver one reply line within ``within_s``; False when it could not be. A set
        ``abandon`` (the server stops) gives up at once, except on a fatal error or ``bye``,
        which are the last line anyway."""
        if self.cut:
            return False
        try:
            data = encode(reply)
        except (TypeError, ValueError) as exc:  # cannot happen after to_jsonable; stay typed if it does
            log.error("unencodable reply %r: %s", reply.get("type"), exc)
            data = encode(error_message("robot_error", "the server could not encode its reply", reply.get("id")))
        view, sent = memoryview(data), 0
        deadline = time.monotonic() + within_s
        last = reply.get("fatal", False) or reply.get("type") == "bye"
        try:
            while sent < len(data):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (abandon.is_set() and not last):
                    self.cut = sent > 0
                    log.warning("a reply to %s could not be delivered (%d of %d bytes sent)%s", self.peer, sent,
                                len(data), ": the server stops" if abandon.is_set() else "")
                    return False
                self.sock.settimeout(min(POLL_S, remaining))
                try:
                    sent += self.sock.send(view[sent:])
                except TimeoutError:
                    continue
            return True
        except OSError as exc:
            log.debug("send to %s failed: %s", self.peer, exc)
            self.cut = True
            return False

    def close(self, stopping: bool, max_hello_bytes: int) -> None:
        """Close after the last reply; a peer that never said hello gets no long drain (it may be
        the one flooding), nor does any when the server stops."""
        if self.greeted:
            close_gracefully(self.sock, linger_s=0.2 if stopping else 0.5)
        else:
            close_gracefully(self.sock, linger_s=0.1, max_bytes=max_hello_bytes)


def peer_name(peer) -> str:
    try:
        return f"{peer[0]}:{peer[1]}"
    except (TypeError, IndexError):
        return str(peer)


def peer_host(peer) -> str:
    try:
        return str(peer[0])
    except (TypeError, IndexError):
        return str(peer)


def shutdown_socket(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


def close_gracefully(sock: socket.socket, linger_s: float = 0.5, max_bytes: int = 4 << 20) -> None:
    """Half-close, then drain what the peer is still sending (so the last reply is not lost to a
    TCP reset), then close."""
    try:
        sock.shutdown(socket.SHUT_WR)
        deadline = time.monotonic() + linger_s
        drained = 0
        while drained < max_bytes:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            sock.settimeout(remaining)
            chunk = sock.recv(65536)
            if not chunk:
                break
            drained += len(chunk)
    except OSError:
        pass
    finally:
        try:
            sock.close()
        except OSError:
            pass
