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
A connection's socket is written only by its own thread (:mod:`vcskill.bridge.connection`):
other threads ask it to close through ``Connection.kick`` (or ``_stop``), and it sends the fatal
error itself at its next poll. The limits are a :class:`~vcskill.bridge.config.TransportConfig`.
"""

from __future__ import annotations

import logging
import secrets
import socket
import threading
import time

from vcskill.bridge.access import FailedPeers, RateLimitedWarnings, eviction_victim, secrets_match, token_refusal
from vcskill.bridge.announce import announce
from vcskill.bridge.backend import RobotBackend, check_backend
from vcskill.bridge.config import TransportConfig
from vcskill.bridge.connection import POLL_S, Connection, peer_host, peer_name, shutdown_socket
from vcskill.bridge.guard import RobotGuard
from vcskill.bridge.protocol import (
    DEFAULT_PORT,
    PROTOCOL_VERSION,
    ConnectionClosed,
    LineTooLong,
    ProtocolError,
    check_id,
    decode,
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

BUSY_GRACE_S = 0.5
"""A hello that finds the learner slot taken waits this long for it to be freed before ``busy``:
the learner that closed its connection and reconnects at once must not race its own FIN."""
FATAL_SEND_S = 0.2
"""A fatal error (the last line before closing) is given this long to fit into the socket."""
STOP_JOIN_S = 0.8
"""shutdown() waits this long in all for the connection threads, then cuts their sockets."""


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
        self._connections: set[Connection] = set()
        self._learner: Connection | None = None
        self._session: str | None = None
        self.error_counts: dict[str, int] = {}
        """Error replies sent, by code."""
        self.connections_served = 0
        self.evictions = 0
        """Connections closed to make room for newer ones under the unauthenticated budget."""
        self.refused_connections = 0
        """Connections closed on arrival because their host keeps overrunning the budget before hello."""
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
        listener.settimeout(POLL_S)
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
            shutdown_socket(self._listener)  # wakes the accept() at once (Linux)
        # each connection thread sees _stop within a poll period, sends shutting_down and closes
        deadline = time.monotonic() + STOP_JOIN_S
        for conn in connections:
            if conn.thread is not None and conn.thread is not threading.current_thread():
                conn.thread.join(timeout=max(0.0, deadline - time.monotonic()))
        for conn in connections:
            if conn.thread is not None and conn.thread.is_alive():
                shutdown_socket(conn.sock)  # its blocked call fails at once and the thread ends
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
            if self._failed_peers.refused(peer_host(peer)):
                self.refused_connections += 1
                self._refusals.warning("closing a connection from %s on arrival: its host sent more than %d "
                                       "bytes without hello %d times in 1 s", peer_name(peer),
                                       self.config.max_hello_bytes, self.config.max_failed_per_s)
                sock.close()
                continue
            conn = Connection.accepted(sock, peer, self.config.max_hello_bytes)  # the learner's limit after hello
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

    def _make_room(self) -> Connection | None:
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

    def _serve_connection(self, conn: Connection) -> None:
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

    def _serve_lines(self, conn: Connection) -> None:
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
                    conn.reader.fill(POLL_S)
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
                conn.send(reply, FATAL_SEND_S, self._stop)
                return conn.close(self._stop.is_set(), self.config.max_hello_bytes)
            if not conn.send(reply, self.config.message_timeout, self._stop):
                stopping = self._stop.is_set()
                return self._fatal(conn, "shutting_down" if stopping else "timeout",
                                   "the server is stopping" if stopping else
                                   f"the reply could not be delivered within {self.config.message_timeout:g} s")

    def _over_budget(self, conn: Connection, why: str) -> None:
        """A connection without hello sent more than it may make the server parse: closed, and
        its host counted, so that one reconnecting in a loop is refused on arrival."""
        self._failed_peers.failed(conn.host)
        self._fatal(conn, "too_large", f"{why}: at most {self.config.max_hello_bytes} bytes before a successful hello")

    def _time_limit_expired(self, conn: Connection, now: float, last_line: float,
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
    def _handle(self, conn: Connection, line: bytes) -> tuple[dict, bool]:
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

    def _hello(self, conn: Connection, message: dict, rid) -> dict:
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

    def _claim_slot(self, conn: Connection, session: str | None) -> None:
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

    def _take_over(self, conn: Connection) -> None:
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

    def _check_learner(self, conn: Connection) -> None:
        """Under the lock, before the robot moves."""
        if self._stop.is_set():
            raise ProtocolError("shutting_down", "the server is stopping")
        if self._learner is not conn:
            raise ProtocolError("busy", "this connection is no longer the active learner")

    def _reset(self, conn: Connection, message: dict, rid) -> dict:
        seed, options = parse_reset(message)
        with self._lock:
            self._check_learner(conn)
            obs, info, elapsed = self.guard.reset(seed, options)
            return {"type": "reset", "id": rid, "obs": obs.tolist(), "info": to_jsonable(info), "elapsed_s": elapsed}

    def _step(self, conn: Connection, message: dict, rid) -> dict:
        action = parse_action(message, self.backend.task.action_names)  # sized by the robot's DOFs
        with self._lock:
            self._check_learner(conn)
            obs, reward, terminated, truncated, info, elapsed = self.guard.step(action)
            return {"type": "step", "id": rid, "obs": obs.tolist(), "reward": reward, "terminated": terminated,
                    "truncated": truncated, "info": to_jsonable(info), "elapsed_s": elapsed}

    # --- ending a connection ----------------------------------------------------------------
    def _release(self, conn: Connection, reason: str = "disconnect") -> None:
        """The connection stops being the learner (holding the robot if it was armed)."""
        with self._lock:
            if self._learner is conn:
                if self.guard.armed:
                    self.guard.hold(reason)
                self._learner = None
                self._session = None
                self._slot_freed.notify_all()
                log.info("learner %s left", conn.peer)

    def _fatal(self, conn: Connection, code: str, message: str) -> None:
        self._count(code)
        self._release(conn)
        conn.send(error_message(code, message), FATAL_SEND_S, self._stop)
        conn.close(self._stop.is_set(), self.config.max_hello_bytes)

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


__all__ = ["DEFAULT_PORT", "BridgeServer", "RobotSideEnv", "SimServer", "TransportConfig"]
