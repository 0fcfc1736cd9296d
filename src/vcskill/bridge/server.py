"""SimServer: the MuJoCo robot behind the socket protocol (``vcskill serve-sim``).

The robot side of ``docs/protocol.md``. It owns one :class:`~vcskill.env.PegInHoleEnv` in
physical units and enforces, whatever the learner sends:

- strict framing and decoding (size limit, UTF-8 JSON objects, no NaN/Infinity tokens, no
  overflowing numbers, no duplicate keys); every line gets exactly one reply;
- the action limits of eq. (3) (clipped, reported as ``info["clipped"]``) and LPPR (eq. 5–7) on
  overload, through the env's ``on_overload`` mode;
- one active learner (others get ``busy``), an optional token checked first in the handshake
  with :func:`hmac.compare_digest` (failures logged, rate-limited), loopback-only binding unless
  a strong enough token is set;
- a connection budget: peers that have not said hello share ``max_connections - 1`` slots (a
  new one evicts the oldest of the most crowded peer host), so they can never lock out the
  learner, whose slot is kept apart;
- a watchdog: while the robot is armed (from a ``reset`` until it is held) and no command
  arrives within ``timeout`` seconds of the last reply, the robot holds, x_d ← x; a learner that
  disconnects is held at once.

Threads: one accepting, one per connection, one watchdog; all robot access is under one lock.
A connection's socket is written only by its own thread: other threads ask it to close through
``_Connection.kick`` (or ``_stop``), and it sends the fatal error itself at its next poll.
"""

from __future__ import annotations

import hmac
import logging
import math
import secrets
import socket
import threading
import time
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from vcskill import __version__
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
    is_loopback,
    parse_action,
    parse_hello,
    parse_reset,
    request_id,
    request_type,
    to_jsonable,
)
from vcskill.env import PegInHoleEnv
from vcskill.sim import PhysicsConfig
from vcskill.task import TaskConfig

log = logging.getLogger("vcskill.bridge")

_POLL_S = 0.2  # how often blocked reads wake up to check the time limits, kicks and shutdown
BUSY_GRACE_S = 0.5
"""A hello that finds the learner slot taken waits this long for it to be freed before ``busy``:
the learner that closed its connection and reconnects at once must not race its own FIN."""
MIN_TOKEN_CHARS = 16
MIN_TOKEN_DISTINCT_CHARS = 8
"""Minimum strength of a token when the server binds a non-loopback address."""


class RobotSideEnv(PegInHoleEnv):
    """The simulator as the robot side sees it: physical SI units, float64 observations,
    exact (float64) action bounds — so nothing is rounded before it reaches the wire."""

    def __init__(self, task: TaskConfig | None = None, **kwargs):
        kwargs["normalized"] = False
        kwargs["dtype"] = np.float64
        super().__init__(task, **kwargs)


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


class _RateLimitedWarnings:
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


class SimServer:
    """The simulated robot served over TCP. ``start()`` runs it in background threads.

    >>> with SimServer(port=0) as server:   # doctest: +SKIP
    ...     env = RemotePegInHoleEnv(server.url)

    Parameters: ``host``/``port`` to bind (port 0 picks a free port, see :attr:`address`);
    ``token`` required by the handshake (mandatory, and at least :data:`MIN_TOKEN_CHARS` long with
    :data:`MIN_TOKEN_DISTINCT_CHARS` different characters, for a non-loopback ``host``);
    ``timeout`` the watchdog period [s]; ``idle_timeout`` closes a learner that sends nothing for
    that long; ``handshake_timeout`` closes a connection that does not say hello in time;
    ``message_timeout`` bounds the time to finish a started line (and to send a reply);
    ``max_connections`` caps concurrent sockets: the learner plus ``max_connections - 1`` peers
    that have not said hello yet. ``env`` replaces the simulator (a :class:`RobotSideEnv`);
    otherwise one is built from ``task``, ``on_overload`` and ``physics``.
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        token: str | None = None,
        timeout: float = DEFAULT_WATCHDOG_S,
        idle_timeout: float = 300.0,
        handshake_timeout: float = 2.0,
        message_timeout: float = 5.0,
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        max_connections: int = 8,
        task: TaskConfig | None = None,
        on_overload: str = "recover",
        physics: PhysicsConfig | None = None,
        env: RobotSideEnv | None = None,
    ):
        for name, value in (("timeout", timeout), ("idle_timeout", idle_timeout),
                            ("handshake_timeout", handshake_timeout), ("message_timeout", message_timeout)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise ValueError(f"port must be an integer in [0, 65535], got {port!r}")
        if not (isinstance(max_message_bytes, int) and 256 <= max_message_bytes <= 1 << 24):
            raise ValueError(f"max_message_bytes must be an integer in [256, 16 MiB], got {max_message_bytes!r}")
        if not (isinstance(max_connections, int) and 2 <= max_connections <= 1024):
            raise ValueError(f"max_connections must be an integer in [2, 1024] (the learner plus at least one "
                             f"connection saying hello), got {max_connections!r}")
        _check_token(token, host)
        if env is not None and not isinstance(env, RobotSideEnv):
            raise ValueError("env must be a vcskill.bridge.server.RobotSideEnv (physical units, float64)")
        self.env = env if env is not None else RobotSideEnv(task, on_overload=on_overload, physics=physics)
        self.host, self.port = host, port
        self.token = token
        self.timeout = float(timeout)
        self.idle_timeout = float(idle_timeout)
        self.handshake_timeout = float(handshake_timeout)
        self.message_timeout = float(message_timeout)
        self.max_message_bytes = max_message_bytes
        self.max_connections = max_connections
        self.max_pending = max_connections - 1
        """Connections that have not said hello share this many slots; the last one is the learner's."""

        self._lock = threading.RLock()
        self._slot_freed = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._threads: list[threading.Thread] = []
        self._connections: set[_Connection] = set()
        self._learner: _Connection | None = None
        self._session: str | None = None
        self._armed = False  # the robot executes a learner's commands (from reset until held)
        self._episode_active = False
        self._episode_end = "no reset yet"
        self._force_fresh = False
        self._last_command = time.monotonic()
        self.holds: list[dict] = []
        """Every hold (x_d ← x): reason ("watchdog", "disconnect", "bye", "takeover", "robot_error",
        "shutdown"), monotonic time, pose and reference before the hold."""
        self.error_counts: dict[str, int] = {}
        """Error replies sent, by code."""
        self.connections_served = 0
        self.evictions = 0
        """Connections closed to make room for newer ones under the unauthenticated budget."""
        self._refusals = _RateLimitedWarnings()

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

    def start(self) -> SimServer:
        """Bind, listen and serve in background threads; returns self."""
        if self._listener is not None:
            raise RuntimeError("the server is already started")
        infos = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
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
        log.info("serving the simulated robot on %s (protocol v%d, watchdog %.3g s%s)", self.url,
                 PROTOCOL_VERSION, self.timeout, ", token required" if self.token else "")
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
        the threads. Idempotent."""
        if self._stop.is_set() and self._listener is None:
            return
        with self._lock:
            self._stop.set()  # under the lock: no reset or step can re-arm the robot after the hold
            if self._armed:
                self._hold("shutdown")  # the robot first, before anything that can block
            self._slot_freed.notify_all()  # a hello waiting for the slot gets shutting_down
            connections = list(self._connections)
        if self._listener is not None:
            _shutdown_socket(self._listener)  # wakes the accept() at once (Linux)
        # each connection thread sees _stop within a poll period, sends shutting_down and closes
        for conn in connections:
            if conn.thread is not None and conn.thread is not threading.current_thread():
                conn.thread.join(timeout=_POLL_S + self.message_timeout + 1.0)
                if conn.thread.is_alive():
                    _shutdown_socket(conn.sock)
        for thread in self._threads:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        self._refusals.flush()
        self.env.close()

    def __enter__(self) -> SimServer:
        return self.start() if self._listener is None else self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # --- state the tests look at ------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def episode_active(self) -> bool:
        return self._episode_active

    @property
    def has_learner(self) -> bool:
        return self._learner is not None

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
            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_KEEPALIVE, 1)
            except OSError:
                pass
            conn = _Connection(sock, _peer_name(peer), _peer_host(peer), LineReader(sock, self.max_message_bytes))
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
        """Under the lock, before a new connection is added: if the peers that have not said hello
        fill their budget, kick the oldest connection of the host that holds the most of them and
        return it. A new connection is never refused, so idle peers cannot lock the learner out;
        a peer host flooding the budget evicts its own connections first."""
        pending = [c for c in self._connections if not (c.greeted or c.closing)]
        if len(pending) < self.max_pending:
            return None
        per_host = Counter(c.host for c in pending)
        most = max(per_host.values())
        victim = min((c for c in pending if per_host[c.host] == most), key=lambda c: c.opened)
        victim.closing = True
        victim.kick = ("busy", f"too many connections without hello (limit {self.max_pending}); "
                               f"the oldest is closed to make room")
        self.evictions += 1
        return victim

    def _watchdog_loop(self) -> None:
        period = min(0.05, self.timeout / 20)
        wait = period
        while not self._stop.wait(wait):
            with self._lock:
                wait = period
                if self._armed:
                    remaining = self._last_command + self.timeout - time.monotonic()
                    if remaining <= 0:
                        self._hold("watchdog")
                    else:  # wake up right at the deadline, not up to a period after it
                        wait = min(period, remaining + 1e-4)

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
            self._release(conn)
            try:
                conn.sock.close()
            except OSError:
                pass
            with self._lock:
                self._connections.discard(conn)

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
                return self._fatal(conn, "too_large", f"{exc} (max_message_bytes = {self.max_message_bytes})")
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
            reply, close = self._handle(conn, line)
            if reply.get("type") == "error":
                self._count(reply["code"])
            if close:
                conn.closing = True
                self._release(conn, "bye" if reply.get("type") == "bye" else "disconnect")
                self._send(conn, reply)
                _close_gracefully(conn.sock)
                return
            if not self._send(conn, reply):
                return

    def _time_limit_expired(self, conn: _Connection, now: float, last_line: float,
                            partial_since: float | None) -> str | None:
        """Why the connection has to time out (§7 of the spec), or None."""
        if partial_since is not None and now - partial_since > self.message_timeout:
            return f"message not finished within {self.message_timeout:g} s"
        if not conn.greeted and now - conn.opened > self.handshake_timeout:
            return f"no hello within {self.handshake_timeout:g} s"
        if conn.greeted and now - last_line > self.idle_timeout:
            return f"no request for {self.idle_timeout:g} s"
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
                return {"type": "pong", "id": rid, "armed": self._armed, "episode_active": self._episode_active}, False
            if kind == "reset":
                return self._reset(conn, message, rid), False
            return self._step(conn, message, rid), False
        except ProtocolError as exc:
            return error_message(exc.code, exc.message, rid), exc.fatal
        except Exception as exc:  # a bug or a robot fault: hold, report, keep serving
            log.exception("error while serving %s", conn.peer)
            with self._lock:
                if self._armed and self._learner is conn:
                    self._hold("robot_error")
            return error_message("robot_error", f"{type(exc).__name__}: {exc}"[:500], rid), False

    def _hello(self, conn: _Connection, message: dict, rid) -> dict:
        if conn.greeted:
            raise ProtocolError("bad_request", "hello was already done on this connection")
        self._authenticate(conn, message)  # first: a peer without the token learns nothing else
        version, _, session = parse_hello(message)
        if version != PROTOCOL_VERSION:
            raise ProtocolError(
                "version_mismatch",
                f"this robot speaks protocol version {PROTOCOL_VERSION}, the client asked for {str(version)[:40]}",
            )
        with self._lock:
            self._claim_slot(conn, session)
            return self._hello_reply(rid)

    def _authenticate(self, conn: _Connection, message: dict) -> None:
        """Raise ``unauthorized`` (and log it, never the token) unless the hello has the token."""
        if self.token is None:
            return
        token = message.get("token")
        if token is None:
            reason = "no token"
        elif not isinstance(token, str):
            reason = "a token that is not a string"
        elif not hmac.compare_digest(_utf8(token), _utf8(self.token)):
            reason = "a wrong token"
        else:
            return
        self._refusals.warning("refused a hello from %s: %s", conn.peer, reason)
        raise ProtocolError("unauthorized", "missing or wrong token")

    def _claim_slot(self, conn: _Connection, session: str | None) -> None:
        """Under the lock: make ``conn`` the learner with a new session, or raise ``busy``."""
        resumes = (session is not None and self._session is not None
                   and hmac.compare_digest(_utf8(session), _utf8(self._session)))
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
        self._episode_end = "no reset yet in this session"
        conn.greeted = True
        log.info("learner %s connected", conn.peer)

    def _take_over(self, conn: _Connection) -> None:
        """Under the lock: the session's old connection is held, kicked and loses the slot."""
        old = self._learner
        log.info("learner %s takes over the session of %s", conn.peer, old.peer)
        if self._armed:
            self._hold("takeover")
        old.closing = True
        old.kick = ("busy", f"the session was taken over by a new connection from {conn.peer}")
        self._learner = None

    def _hello_reply(self, rid) -> dict:
        task = self.env.task
        return {
            "type": "hello",
            "id": rid,
            "version": PROTOCOL_VERSION,
            "server": f"vcskill-sim {__version__}",
            "session": self._session,
            "units": "SI",
            "timeout_s": self.timeout,
            "idle_timeout_s": self.idle_timeout,
            "handshake_timeout_s": self.handshake_timeout,
            "max_message_bytes": self.max_message_bytes,
            "max_connections": self.max_connections,
            "limits": {
                "step": task.step_limit.tolist(),
                "stiffness": task.stiffness_limit.tolist(),
                "force": task.force_limit.tolist(),
            },
            "max_steps": task.max_steps,
            "hole_depth": task.hole_depth,
            "success_depth_fraction": task.success_depth_fraction,
            "on_overload": self.env.on_overload,
            "task": to_jsonable(task.to_dict()),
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
            if self._force_fresh:
                options = {**options, "fresh": True}  # after a hold the held state is no start to recover from
            t0 = time.perf_counter()
            try:
                obs, info = self.env.reset(seed=seed, options=options)
            except ValueError as exc:
                raise ProtocolError("bad_options", str(exc)) from None
            except Exception as exc:
                self._hold("robot_error")
                raise ProtocolError("robot_error", f"reset failed: {type(exc).__name__}: {exc}"[:500]) from None
            if not np.all(np.isfinite(obs)):
                self._hold("robot_error")
                raise ProtocolError("robot_error", "the robot produced a non-finite observation")
            self._force_fresh = False
            self._armed = True
            self._episode_active = True
            self._episode_end = ""
            elapsed = time.perf_counter() - t0
            reply = {"type": "reset", "id": rid, "obs": obs.tolist(), "info": to_jsonable(info), "elapsed_s": elapsed}
            self._last_command = time.monotonic()
            return reply

    def _step(self, conn: _Connection, message: dict, rid) -> dict:
        action = parse_action(message)
        task = self.env.task
        physical = np.clip(action, task.action_low, task.action_high)  # eq. (3), exact SI bounds
        clipped = not np.array_equal(physical, action)
        with self._lock:
            self._check_learner(conn)
            if not self._episode_active:
                raise ProtocolError("no_episode", f"no active episode ({self._episode_end}); send reset")
            t0 = time.perf_counter()
            try:
                obs, reward, terminated, truncated, info = self.env.step(physical)
            except Exception as exc:
                self._hold("robot_error")
                raise ProtocolError("robot_error", f"step failed: {type(exc).__name__}: {exc}"[:500]) from None
            elapsed = time.perf_counter() - t0
            if not (np.all(np.isfinite(obs)) and math.isfinite(reward)):
                self._hold("robot_error")
                raise ProtocolError("robot_error", "the robot produced a non-finite observation or reward")
            info["clipped"] = bool(clipped or info.get("clipped", False))
            if terminated or truncated:
                self._episode_active = False
                self._episode_end = "the episode ended"
            reply = {
                "type": "step", "id": rid, "obs": obs.tolist(), "reward": float(reward),
                "terminated": bool(terminated), "truncated": bool(truncated), "info": to_jsonable(info),
                "elapsed_s": elapsed,
            }
            self._last_command = time.monotonic()
            return reply

    # --- robot safety -----------------------------------------------------------------------
    def _hold(self, reason: str) -> None:
        """x_d ← x; the episode is over and the next reset starts fresh. Call under the lock."""
        robot = self.env.robot
        before = robot.reference.copy()
        robot.hold()
        self.holds.append({"reason": reason, "time": time.monotonic(), "pose": robot.pose,
                           "reference_before": before})
        if self._episode_active:
            self._episode_end = {
                "watchdog": f"the watchdog held the robot after {self.timeout:g} s without a command",
                "disconnect": "the learner disconnected",
                "bye": "the learner said bye",
            }.get(reason, f"the robot was held ({reason})")
        self._armed = False
        self._episode_active = False
        self._force_fresh = True
        level = logging.INFO if reason in ("bye", "shutdown") else logging.WARNING
        log.log(level, "robot held (x_d <- x): %s", reason)

    def _release(self, conn: _Connection, reason: str = "disconnect") -> None:
        """The connection stops being the learner (holding the robot if it was armed)."""
        with self._lock:
            if self._learner is conn:
                if self._armed:
                    self._hold(reason)
                self._learner = None
                self._session = None
                self._slot_freed.notify_all()
                log.info("learner %s left", conn.peer)

    def _fatal(self, conn: _Connection, code: str, message: str) -> None:
        self._count(code)
        self._release(conn)
        self._send(conn, error_message(code, message))
        _close_gracefully(conn.sock)

    def _send(self, conn: _Connection, reply: dict) -> bool:
        try:
            data = encode(reply)
        except (TypeError, ValueError) as exc:  # cannot happen after to_jsonable; stay typed if it does
            log.error("unencodable reply %r: %s", reply.get("type"), exc)
            data = encode(error_message("robot_error", "the server could not encode its reply", reply.get("id")))
        try:
            conn.sock.settimeout(self.message_timeout)
            conn.sock.sendall(data)
            return True
        except OSError as exc:
            log.debug("send to %s failed: %s", conn.peer, exc)
            return False

    def _count(self, code: str) -> None:
        with self._lock:
            self.error_counts[code] = self.error_counts.get(code, 0) + 1


def _utf8(text: str) -> bytes:
    """UTF-8 bytes for a constant-time comparison; JSON may carry lone surrogates (\\ud800)."""
    return text.encode("utf-8", errors="surrogatepass")


def _check_token(token: str | None, host: str) -> None:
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


__all__ = ["DEFAULT_PORT", "RobotSideEnv", "SimServer"]
