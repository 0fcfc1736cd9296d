"""BridgeServer: the socket transport in front of a robot backend; SimServer: the simulator's.

The robot side of ``docs/protocol.md``. The transport owns everything that is not the robot:

- strict framing and decoding (size limits, UTF-8 JSON objects, no NaN/Infinity tokens, no
  overflowing numbers, no duplicate keys); every line gets exactly one reply;
- access: one active learner (others get ``busy``), a token checked first in the handshake
  (:mod:`vcskill.bridge.access`), a budget of connections without hello, and a budget of bytes
  such a connection may make the server parse (``max_hello_bytes``);
- time limits: handshake, message, idle, and the slot grace — a learner silent for
  ``slot_grace`` seconds while the robot holds loses its slot, so a frozen learner cannot block
  the robot;
- the robot's safety (:class:`~vcskill.bridge.guard.RobotGuard`): clipping, the watchdog, a hold
  on every exit path, and containment of whatever the backend raises.

Threads: one accepting, one per connection, one watchdog; all robot access is under one lock.
A connection's socket is written only by its own thread: other threads ask it to close through
``_Connection.kick`` (or ``_stop``), and it sends the fatal error itself at its next poll.
"""

from __future__ import annotations

import logging
import math
import secrets
import socket
import threading
import time
from dataclasses import dataclass, field

from vcskill.bridge.access import (
    FailedPeers,
    RateLimitedWarnings,
    check_token,
    eviction_victim,
    secrets_match,
    token_refusal,
)
from vcskill.bridge.announce import announce
from vcskill.bridge.backend import RobotBackend, check_backend
from vcskill.bridge.guard import RobotGuard
from vcskill.bridge.protocol import (
    DEFAULT_PORT,
    DEFAULT_WATCHDOG_S,
    MAX_MESSAGE_BYTES,
    PROTOCOL_VERSION,
    ConnectionClosed,
    LineReader,
    LineTooLong,
    ProtocolError,
    check_id,
    decode,
    encode,
    error_message,
    parse_action,
    parse_hello,
    parse_reset,
    request_id,
    request_type,
    to_jsonable,
)
from vcskill.bridge.sim import RobotSideEnv, SimBackend
from vcskill.sim import PhysicsConfig
from vcskill.task import TaskConfig

log = logging.getLogger("vcskill.bridge")

_POLL_S = 0.1  # how often blocked reads and sends wake up to check time limits, kicks and shutdown
BUSY_GRACE_S = 0.5
"""A hello that finds the learner slot taken waits this long for it to be freed before ``busy``:
the learner that closed its connection and reconnects at once must not race its own FIN."""
FATAL_SEND_S = 0.2
"""A fatal error (the last line before closing) is given this long to fit into the socket."""
STOP_JOIN_S = 0.8
"""shutdown() waits this long in all for the connection threads, then cuts their sockets."""


@dataclass(frozen=True)
class TransportConfig:
    """The transport's limits (docs/protocol.md §5.6, §7); every time in seconds."""

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None
    timeout: float = DEFAULT_WATCHDOG_S
    """The watchdog period."""
    idle_timeout: float = 300.0
    """A learner that sends nothing this long is closed (the robot armed or not)."""
    slot_grace: float = 10.0
    """A learner that sends nothing this long while the robot is not armed loses its slot."""
    handshake_timeout: float = 2.0
    message_timeout: float = 5.0
    """Time to finish a started line, and to deliver a reply."""
    max_message_bytes: int = MAX_MESSAGE_BYTES
    max_hello_bytes: int = 4096
    """What a connection may send before a successful hello (all its lines together)."""
    max_failed_per_s: int = 20
    """A host whose connections overran ``max_hello_bytes`` this many times in the last second has
    its new connections closed on arrival (no thread, nothing parsed) until its rate drops."""
    max_connections: int = 8

    def __post_init__(self):
        for name in ("timeout", "idle_timeout", "slot_grace", "handshake_timeout", "message_timeout"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if not (isinstance(self.port, int) and 0 <= self.port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535], got {self.port!r}")
        if not (isinstance(self.max_message_bytes, int) and 256 <= self.max_message_bytes <= 1 << 24):
            raise ValueError(f"max_message_bytes must be an integer in [256, 16 MiB], got {self.max_message_bytes!r}")
        if not (isinstance(self.max_hello_bytes, int) and 256 <= self.max_hello_bytes <= self.max_message_bytes):
            raise ValueError(f"max_hello_bytes must be an integer in [256, max_message_bytes], "
                             f"got {self.max_hello_bytes!r}")
        if not (isinstance(self.max_failed_per_s, int) and self.max_failed_per_s >= 1):
            raise ValueError(f"max_failed_per_s must be an integer >= 1, got {self.max_failed_per_s!r}")
        if not (isinstance(self.max_connections, int) and 2 <= self.max_connections <= 1024):
            raise ValueError(f"max_connections must be an integer in [2, 1024] (the learner plus at least one "
                             f"connection saying hello), got {self.max_connections!r}")
        check_token(self.token, self.host)


@dataclass(eq=False)
class _Connection:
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


class BridgeServer:
    """A :class:`~vcskill.bridge.backend.RobotBackend` served over TCP. ``start()`` runs it in
    background threads. The options are the fields of :class:`TransportConfig` (or pass one as
    ``config``); port 0 picks a free port, see :attr:`address`."""

    def __init__(self, backend: RobotBackend, config: TransportConfig | None = None, **options):
        check_backend(backend)
        if config is not None and options:
            raise TypeError("pass either config or transport options, not both")
        self.config = config if config is not None else TransportConfig(**options)
        self.backend = backend
        self.guard = RobotGuard(backend, self.config.timeout)
        self.max_pending = self.config.max_connections - 1
        """Connections that have not said hello share this many slots; the last one is the learner's."""
        self._lock = threading.RLock()
        self._slot_freed = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._connections: set[_Connection] = set()
        self._learner: _Connection | None = None
        self._session: str | None = None
        self.error_counts: dict[str, int] = {}
        """Error replies sent, by code."""
        self.connections_served = 0
        self.evictions = 0
        """Connections closed to make room for newer ones under the unauthenticated budget."""
        self.refused_connections = 0
        """Connections closed on arrival because their host keeps failing to say hello."""
        self._refusals = RateLimitedWarnings()
        self._failed_peers = FailedPeers(self.config.max_failed_per_s)

    def __getattr__(self, name):  # the limits read as attributes (server.timeout, server.max_connections ...)
        config = self.__dict__.get("config")
        if config is not None and name in TransportConfig.__dataclass_fields__:
            return getattr(config, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # --- life cycle -------------------------------------------------------------------------
    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); the real port when constructed with port 0."""
        if self._listener is None:
            raise RuntimeError("the server is not started")
        host, port = self._listener.getsockname()[:2]
        return host, port

    @property
    def url(self) -> str:
        host, port = self.address
        return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"

    def start(self) -> BridgeServer:
        """Bind, listen and serve in background threads; returns self."""
        if self._listener is not None:
            raise RuntimeError("the server is already started")
        infos = socket.getaddrinfo(self.config.host, self.config.port, type=socket.SOCK_STREAM,
                                   flags=socket.AI_PASSIVE)
        family, _, _, _, sockaddr = infos[0]
        listener = socket.socket(family, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            listener.bind(sockaddr)
            listener.listen(16)
        except OSError:
            listener.close()
            raise
        listener.settimeout(_POLL_S)
        self._listener = listener
        for target, name in ((self._accept_loop, "vcskill-accept"), (self._watchdog_loop, "vcskill-watchdog")):
            thread = threading.Thread(target=target, name=name, daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info("serving %s on %s (protocol v%d, watchdog %.3g s%s)", self.backend.name, self.url,
                 PROTOCOL_VERSION, self.config.timeout, ", token required" if self.config.token else "")
        return self

    def serve_forever(self) -> None:
        """Start (if needed) and block until :meth:`shutdown` (or KeyboardInterrupt)."""
        if self._listener is None:
            self.start()
        try:
            while not self._stop.wait(0.5):
                pass
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        """Stop serving: hold the robot, tell every connection ``shutting_down`` and close it, join
        the threads — within about a second even when a peer does not read. Idempotent."""
        if self._stop.is_set() and self._listener is None:
            return
        with self._lock:
            self._stop.set()  # under the lock: no reset or step can re-arm the robot after the hold
            if self.guard.armed or self.guard.fault is not None:
                self.guard.hold("shutdown")  # the robot first, before anything that can block
            self._slot_freed.notify_all()  # a hello waiting for the slot gets shutting_down
            connections = list(self._connections)
        if self._listener is not None:
            _shutdown_socket(self._listener)  # wakes the accept() at once (Linux)
        # each connection thread sees _stop within a poll period, sends shutting_down and closes
        deadline = time.monotonic() + STOP_JOIN_S
        for conn in connections:
            if conn.thread is not None and conn.thread is not threading.current_thread():
                conn.thread.join(timeout=max(0.0, deadline - time.monotonic()))
        for conn in connections:
            if conn.thread is not None and conn.thread.is_alive():
                _shutdown_socket(conn.sock)  # its blocked call fails at once and the thread ends
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=1.0)
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        self._refusals.flush()
        try:
            self.backend.close()
        except Exception as exc:
            log.error("robot backend close() failed: %s: %s", type(exc).__name__, exc)

    def __enter__(self) -> BridgeServer:
        return self.start() if self._listener is None else self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # --- state the tests look at ------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.guard.armed

    @property
    def episode_active(self) -> bool:
        return self.guard.episode_active

    @property
    def has_learner(self) -> bool:
        return self._learner is not None

    @property
    def holds(self) -> list[dict]:
        """Every hold (x_d ← x), see :attr:`RobotGuard.holds`."""
        return self.guard.holds

    # --- threads ----------------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, peer = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    break
                time.sleep(0.05)
                continue
            if self._failed_peers.refused(_peer_host(peer)):
                self.refused_connections += 1
                self._refusals.warning("closing a connection from %s on arrival: its host sent more than %d "
                                       "bytes without hello %d times in 1 s", _peer_name(peer),
                                       self.config.max_hello_bytes, self.config.max_failed_per_s)
                sock.close()
                continue
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
            except OSError:
                pass
            conn = _Connection(sock, _peer_name(peer), _peer_host(peer),
                               LineReader(sock, self.config.max_hello_bytes))  # the learner's limit after hello
            conn.thread = threading.Thread(target=self._serve_connection, args=(conn,),
                                           name=f"vcskill-conn-{conn.peer}", daemon=True)
            with self._lock:  # published with its thread started: shutdown() may join it at once
                victim = self._make_room()
                self._connections.add(conn)
                self.connections_served += 1
                conn.thread.start()
            if victim is not None:
                self._refusals.warning("too many connections without hello (limit %d): closing the oldest, "
                                       "from %s, for a new one from %s", self.max_pending, victim.peer, conn.peer)

    def _make_room(self) -> _Connection | None:
        """Under the lock, before a new connection is added: evict one connection without hello if
        they fill their budget (a new connection is never refused, so idle peers cannot lock the
        learner out)."""
        pending = [c for c in self._connections if not (c.greeted or c.closing)]
        victim = eviction_victim(pending, self.max_pending)
        if victim is not None:
            victim.closing = True
            victim.kick = ("busy", f"too many connections without hello (limit {self.max_pending}); "
                                   f"the oldest is closed to make room")
            self.evictions += 1
        return victim

    def _watchdog_loop(self) -> None:
        period = min(0.05, self.config.timeout / 20)
        wait = period
        while not self._stop.wait(wait):
            try:
                with self._lock:  # wake up right at the deadline, not up to a period after it
                    wait = min(period, self.guard.watchdog(time.monotonic()) + 1e-4)
            except Exception:  # the watchdog must outlive any fault: log it and keep watching
                log.exception("watchdog tick failed")
                wait = period

    def _serve_connection(self, conn: _Connection) -> None:
        log.debug("connection from %s", conn.peer)
        try:
            self._serve_lines(conn)
        except (ConnectionClosed, OSError) as exc:
            log.debug("connection from %s ended: %s", conn.peer, exc)
        except Exception:  # never let a connection take the server down
            log.exception("unexpected error on the connection from %s", conn.peer)
        finally:
            conn.closing = True
            try:
                self._release(conn)
            finally:  # the slot and the connection are freed whatever the release did
                with self._lock:
                    if self._learner is conn:
                        self._learner, self._session = None, None
                        self._slot_freed.notify_all()
                    self._connections.discard(conn)
                try:
                    conn.sock.close()
                except OSError:
                    pass

    def _serve_lines(self, conn: _Connection) -> None:
        """Read, handle and answer lines until the connection ends (EOF raises ConnectionClosed)."""
        last_line = time.monotonic()
        partial_since: float | None = None
        while True:
            if self._stop.is_set():
                return self._fatal(conn, "shutting_down", "the server is stopping")
            if conn.kick is not None:
                return self._fatal(conn, *conn.kick)
            try:
                line = conn.reader.pop_line()
            except LineTooLong as exc:
                if not conn.greeted:
                    return self._over_budget(conn, str(exc))
                return self._fatal(conn, "too_large", f"{exc} (max_message_bytes = {self.config.max_message_bytes})")
            now = time.monotonic()
            if line is None:
                partial_since = (partial_since or now) if conn.reader.pending() else None
                expired = self._time_limit_expired(conn, now, last_line, partial_since)
                if expired:
                    return self._fatal(conn, "timeout", expired)
                try:
                    conn.reader.fill(_POLL_S)
                except TimeoutError:
                    pass
                continue
            last_line = now
            partial_since = now if conn.reader.pending() else None
            if not conn.greeted:  # what a peer without hello may make the server parse is budgeted
                conn.unauthenticated_bytes += len(line) + 1
                if conn.unauthenticated_bytes > self.config.max_hello_bytes:
                    return self._over_budget(conn, "too many bytes")
            reply, close = self._handle(conn, line)
            if reply.get("type") == "error":
                self._count(reply["code"])
            if close:
                conn.closing = True
                self._release(conn, "bye" if reply.get("type") == "bye" else "disconnect")
                self._send(conn, reply, FATAL_SEND_S)
                return self._close(conn)
            if not self._send(conn, reply, self.config.message_timeout):
                stopping = self._stop.is_set()
                return self._fatal(conn, "shutting_down" if stopping else "timeout",
                                   "the server is stopping" if stopping else
                                   f"the reply could not be delivered within {self.config.message_timeout:g} s")

    def _over_budget(self, conn: _Connection, why: str) -> None:
        """A connection without hello sent more than it may make the server parse: closed, and
        its host counted, so that one reconnecting in a loop is refused on arrival."""
        self._failed_peers.failed(conn.host)
        self._fatal(conn, "too_large", f"{why}: at most {self.config.max_hello_bytes} bytes before a successful hello")

    def _time_limit_expired(self, conn: _Connection, now: float, last_line: float,
                            partial_since: float | None) -> str | None:
        """Why the connection has to time out (§7 of the spec), or None."""
        c = self.config
        if partial_since is not None and now - partial_since > c.message_timeout:
            return f"message not finished within {c.message_timeout:g} s"
        if not conn.greeted and now - conn.opened > c.handshake_timeout:
            return f"no hello within {c.handshake_timeout:g} s"
        if conn.greeted and now - last_line > c.idle_timeout:
            return f"no request for {c.idle_timeout:g} s"
        if self._learner is conn and not self.guard.armed and now - last_line > c.slot_grace:
            return f"no request for {c.slot_grace:g} s while the robot holds: the learner slot is freed"
        return None

    # --- requests ---------------------------------------------------------------------------
    def _handle(self, conn: _Connection, line: bytes) -> tuple[dict, bool]:
        """(reply, close the connection after it?) for one line."""
        rid = None
        try:
            message = decode(line)
            rid = request_id(message)
            check_id(message)
            kind = request_type(message)
            if kind == "bye":
                return {"type": "bye", "id": rid}, True
            if kind == "hello":
                return self._hello(conn, message, rid), False
            if not conn.greeted:
                raise ProtocolError("handshake_required", f"send hello (protocol version {PROTOCOL_VERSION}) first")
            if kind == "ping":
                return {"type": "pong", "id": rid, **self.guard.status()}, False
            if kind == "reset":
                return self._reset(conn, message, rid), False
            return self._step(conn, message, rid), False
        except ProtocolError as exc:
            return error_message(exc.code, exc.message, rid), exc.fatal
        except Exception as exc:  # a bug of the transport: hold, report, keep serving
            log.exception("error while serving %s", conn.peer)
            with self._lock:
                if self.guard.armed and self._learner is conn:
                    self.guard.hold("robot_error")
            return error_message("robot_error", f"{type(exc).__name__}: {exc}"[:500], rid), False

    def _hello(self, conn: _Connection, message: dict, rid) -> dict:
        if conn.greeted:
            raise ProtocolError("bad_request", "hello was already done on this connection")
        reason = token_refusal(self.config.token, message)  # first: a peer without it learns nothing else
        if reason is not None:
            self._refusals.warning("refused a hello from %s: %s", conn.peer, reason)
            raise ProtocolError("unauthorized", "missing or wrong token")
        version, _, session = parse_hello(message)
        if version != PROTOCOL_VERSION:
            raise ProtocolError(
                "version_mismatch",
                f"this robot speaks protocol version {PROTOCOL_VERSION}, the client asked for {str(version)[:40]}",
            )
        with self._lock:
            self._claim_slot(conn, session)
            conn.reader.limit = self.config.max_message_bytes
            return self._hello_reply(rid)

    def _claim_slot(self, conn: _Connection, session: str | None) -> None:
        """Under the lock: make ``conn`` the learner with a new session, or raise ``busy``."""
        resumes = session is not None and self._session is not None and secrets_match(session, self._session)
        if self._learner is not None and not resumes:
            # the learner may have just closed (FIN) and reconnected: let its thread free the slot
            self._slot_freed.wait_for(lambda: self._learner is None or self._stop.is_set(), BUSY_GRACE_S)
        if self._stop.is_set():
            raise ProtocolError("shutting_down", "the server is stopping")
        if conn.kick is not None:  # evicted while it waited
            raise ProtocolError(*conn.kick)
        if self._learner is not None:
            if not resumes:
                raise ProtocolError("busy", f"another learner ({self._learner.peer}) is driving the robot")
            self._take_over(conn)
        self._learner = conn
        self._session = secrets.token_hex(16)
        self.guard.episode_end = "no reset yet in this session"
        conn.greeted = True
        log.info("learner %s connected", conn.peer)

    def _take_over(self, conn: _Connection) -> None:
        """Under the lock: the session's old connection is held, kicked and loses the slot."""
        old = self._learner
        log.info("learner %s takes over the session of %s", conn.peer, old.peer)
        if self.guard.armed:
            self.guard.hold("takeover")
        old.closing = True
        old.kick = ("busy", f"the session was taken over by a new connection from {conn.peer}")
        self._learner = None

    def _hello_reply(self, rid) -> dict:
        c = self.config
        return {
            "type": "hello", "id": rid, "version": PROTOCOL_VERSION, "server": str(self.backend.name),
            "session": self._session, "units": "SI", "timeout_s": c.timeout, "idle_timeout_s": c.idle_timeout,
            "slot_grace_s": c.slot_grace, "handshake_timeout_s": c.handshake_timeout,
            "max_message_bytes": c.max_message_bytes, "max_hello_bytes": c.max_hello_bytes,
            "max_connections": c.max_connections, **announce(self.backend.task, self.backend.on_overload),
        }

    def _check_learner(self, conn: _Connection) -> None:
        """Under the lock, before the robot moves."""
        if self._stop.is_set():
            raise ProtocolError("shutting_down", "the server is stopping")
        if self._learner is not conn:
            raise ProtocolError("busy", "this connection is no longer the active learner")

    def _reset(self, conn: _Connection, message: dict, rid) -> dict:
        seed, options = parse_reset(message)
        with self._lock:
            self._check_learner(conn)
            obs, info, elapsed = self.guard.reset(seed, options)
            return {"type": "reset", "id": rid, "obs": obs.tolist(), "info": to_jsonable(info), "elapsed_s": elapsed}

    def _step(self, conn: _Connection, message: dict, rid) -> dict:
        action = parse_action(message)
        with self._lock:
            self._check_learner(conn)
            obs, reward, terminated, truncated, info, elapsed = self.guard.step(action)
            return {"type": "step", "id": rid, "obs": obs.tolist(), "reward": reward, "terminated": terminated,
                    "truncated": truncated, "info": to_jsonable(info), "elapsed_s": elapsed}

    # --- ending a connection ----------------------------------------------------------------
    def _release(self, conn: _Connection, reason: str = "disconnect") -> None:
        """The connection stops being the learner (holding the robot if it was armed)."""
        with self._lock:
            if self._learner is conn:
                if self.guard.armed:
                    self.guard.hold(reason)
                self._learner = None
                self._session = None
                self._slot_freed.notify_all()
                log.info("learner %s left", conn.peer)

    def _fatal(self, conn: _Connection, code: str, message: str) -> None:
        self._count(code)
        self._release(conn)
        self._send(conn, error_message(code, message), FATAL_SEND_S)
        self._close(conn)

    def _close(self, conn: _Connection) -> None:
        # a peer that never said hello gets no long drain (it may be the one flooding), nor does any when stopping
        if conn.greeted:
            _close_gracefully(conn.sock, linger_s=0.2 if self._stop.is_set() else 0.5)
        else:
            _close_gracefully(conn.sock, linger_s=0.1, max_bytes=self.config.max_hello_bytes)

    def _send(self, conn: _Connection, reply: dict, within_s: float) -> bool:
        """Deliver one reply line within ``within_s``; False when it could not be (the server
        stopping abandons it at once). A line cut off mid-way marks the connection ``cut``."""
        if conn.cut:
            return False
        try:
            data = encode(reply)
        except (TypeError, ValueError) as exc:  # cannot happen after to_jsonable; stay typed if it does
            log.error("unencodable reply %r: %s", reply.get("type"), exc)
            data = encode(error_message("robot_error", "the server could not encode its reply", reply.get("id")))
        view, sent = memoryview(data), 0
        deadline = time.monotonic() + within_s
        fatal = reply.get("fatal", False) or reply.get("type") == "bye"
        try:
            while sent < len(data):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or (self._stop.is_set() and not fatal):
                    conn.cut = sent > 0
                    log.warning("a reply to %s could not be delivered (%d of %d bytes sent)%s", conn.peer, sent,
                                len(data), ": the server stops" if self._stop.is_set() else "")
                    return False
                conn.sock.settimeout(min(_POLL_S, remaining))
                try:
                    sent += conn.sock.send(view[sent:])
                except TimeoutError:
                    continue
            return True
        except OSError as exc:
            log.debug("send to %s failed: %s", conn.peer, exc)
            conn.cut = True
            return False

    def _count(self, code: str) -> None:
        with self._lock:
            self.error_counts[code] = self.error_counts.get(code, 0) + 1


class SimServer(BridgeServer):
    """The simulated robot served over TCP (``vcskill serve-sim``).

    >>> with SimServer(port=0) as server:   # doctest: +SKIP
    ...     env = RemotePegInHoleEnv(server.url)

    ``env`` replaces the simulator (a :class:`~vcskill.bridge.sim.RobotSideEnv`); otherwise one
    is built from ``task``, ``on_overload`` and ``physics``. The other options are those of
    :class:`TransportConfig`.
    """

    def __init__(self, *, task: TaskConfig | None = None, on_overload: str = "recover",
                 physics: PhysicsConfig | None = None, env: RobotSideEnv | None = None, **transport):
        config = TransportConfig(**transport)  # validated before the simulator is built
        super().__init__(SimBackend(task, on_overload=on_overload, physics=physics, env=env), config)

    @property
    def env(self) -> RobotSideEnv:
        return self.backend.env


def _peer_name(peer) -> str:
    try:
        return f"{peer[0]}:{peer[1]}"
    except (TypeError, IndexError):
        return str(peer)


def _peer_host(peer) -> str:
    try:
        return str(peer[0])
    except (TypeError, IndexError):
        return str(peer)


def _shutdown_socket(sock: socket.socket) -> None:
    try:
        sock.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass


def _close_gracefully(sock: socket.socket, linger_s: float = 0.5, max_bytes: int = 4 << 20) -> None:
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


__all__ = ["DEFAULT_PORT", "BridgeServer", "RobotSideEnv", "SimServer", "TransportConfig"]
