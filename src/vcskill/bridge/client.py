"""RemotePegInHoleEnv: the peg-in-hole env on a robot reached over the socket protocol.

``gymnasium.make("vcskill/PegInHole2D-v0", robot="tcp://host:port")`` builds one. It has the
same spaces, the same normalization and the same ``info`` keys as the local
:class:`~vcskill.env.PegInHoleEnv`; with the simulator behind ``vcskill serve-sim`` the same
seed gives bit-identical observations and rewards. The wire carries physical SI units; this
class converts from and to the normalized spaces with the limits the robot announces.

Safety and failure behaviour: NaN/inf or wrongly shaped actions raise ``ValueError`` here and
are never sent; out-of-range actions are clipped here and again on the robot. Every request has
a reply deadline (``timeout``); connecting retries with exponential back-off for at most
``connect_timeout`` seconds (``busy`` for at most ``busy_timeout``), and a lost connection is
re-established (resuming the session) on the next ``reset``. A connection lost mid-episode
cannot be resumed: ``step`` raises :class:`~vcskill.bridge.protocol.RobotConnectionError` until
the next ``reset``. At every reconnect the robot's announced task, limits and ``on_overload`` are
compared with the ones this env was built with: a robot that changed raises
:class:`~vcskill.bridge.protocol.RobotChangedError` naming each difference (unless
``accept_changed_robot``).

The learner's inputs beyond observation (8) — the measured tilt (``TaskConfig.observe_tilt``) and lateral
tip position (``observe_position``) — are the learner's choice, taken from the ``task`` passed (else as the
robot announces them); the wire carries (8), and this class appends them from the reply's ``info.pose`` and
``info.tip_position`` with the local env's own function (:func:`vcskill.env.learner_observation`).
"""

from __future__ import annotations

import itertools
import json
import logging
import math
import os
import socket
import time
import warnings

import gymnasium as gym
import numpy as np

from vcskill import __version__
from vcskill.bridge.announce import LIMIT_FIELDS, robot_differences, task_from_hello
from vcskill.bridge.protocol import (
    MAX_REPLY_BYTES,
    PROTOCOL_VERSION,
    TOKEN_ENV_VAR,
    BridgeError,
    ConnectionClosed,
    LineReader,
    LineTooLong,
    ProtocolError,
    RemoteError,
    RobotBusyError,
    RobotChangedError,
    RobotConnectionError,
    RobotTimeoutError,
    encode,
    info_from_wire,
    parse_robot_url,
    remote_error,
)
from vcskill.env import LEARNER_INPUT_SOURCES, ON_OVERLOAD_MODES, decode_action, learner_observation, make_spaces
from vcskill.task import TaskConfig, normalize_action

LEARNER_INPUTS = tuple(LEARNER_INPUT_SOURCES)
"""TaskConfig fields that are the learner's, not the robot's: which inputs it appends to observation (8)."""

_NOT_RETRIED = ("unauthorized", "version_mismatch")


class RemotePegInHoleEnv(gym.Env):
    """The peg-in-hole env of a robot at ``robot = "tcp://host:port"`` (see the module docstring).

    Arguments: ``token`` (default ``$VCSKILL_ROBOT_TOKEN``), ``timeout`` the reply deadline per
    request [s], ``connect_timeout`` the most time spent (re)connecting with back-off [s],
    ``busy_timeout`` the most time spent retrying a robot that answers ``busy`` (another learner
    holds it, e.g. a frozen one until the server's slot grace frees it) [s; 0: no retry],
    ``normalized`` as for the local env. ``task`` and ``on_overload`` are optional expectations:
    when given they must match what the robot announces (the robot decides them), else
    ``ValueError`` — except the learner's own inputs (:data:`LEARNER_INPUTS`), which ``task`` sets
    whatever the robot announces. ``accept_changed_robot``: adopt a robot that announces another task,
    limits or mode at a reconnect instead of raising :class:`RobotChangedError`.
    """

    metadata = {"render_modes": [], "render_fps": 2}

    def __init__(
        self,
        robot: str,
        *,
        token: str | None = None,
        timeout: float = 10.0,
        connect_timeout: float = 10.0,
        busy_timeout: float = 15.0,
        normalized: bool = True,
        task: TaskConfig | None = None,
        on_overload: str | None = None,
        accept_changed_robot: bool = False,
        render_mode: str | None = None,
    ):
        self._init_args = dict(robot=robot, timeout=timeout, connect_timeout=connect_timeout,
                               busy_timeout=busy_timeout, normalized=normalized, task=task,
                               on_overload=on_overload, accept_changed_robot=accept_changed_robot)
        self.host, self.port = parse_robot_url(robot)
        self.url = robot
        _check_arguments(timeout, connect_timeout, busy_timeout, on_overload, render_mode)
        self.token = token if token is not None else os.environ.get(TOKEN_ENV_VAR) or None
        self.timeout = float(timeout)
        self.connect_timeout = float(connect_timeout)
        self.busy_timeout = float(busy_timeout)
        self.normalized = bool(normalized)
        self.accept_changed_robot = bool(accept_changed_robot)
        self.render_mode = None
        self.dtype = np.dtype(np.float32)  # the same spaces as the local PegInHoleEnv (float32, as SB3 expects)

        self._sock: socket.socket | None = None
        self._reader: LineReader | None = None
        self._session: str | None = None
        self._ids = itertools.count(1)
        self._in_episode = False
        self._lost_mid_episode = False
        self._lost_because = ""
        self.task: TaskConfig | None = None  # set from the first hello, compared at every later one
        self._inputs = None if task is None else {name: getattr(task, name) for name in LEARNER_INPUTS}
        """The learner's inputs (``task``'s LEARNER_INPUTS) over the robot's announcement; None: the robot's."""
        self.on_overload: str | None = None
        self.hello: dict = {}
        """The robot's hello reply (limits, watchdog timeout, on_overload, task ...)."""
        self.last_round_trip_s = math.nan
        """Wall time of the last request, send to reply [s] (kept out of ``info`` so that it equals the local
        env's)."""
        self.last_server_s = math.nan
        """Time the robot spent on the last request, as it reports it (``elapsed_s``), else NaN [s]."""

        self._connect()
        try:
            self._check_expectations(task, on_overload)
        except Exception:
            self.close()  # free the robot's learner slot at once
            raise

    def _check_expectations(self, task: TaskConfig | None, on_overload: str | None) -> None:
        if task is not None:
            differences = robot_differences(task, self.on_overload, self.task, self.on_overload, LIMIT_FIELDS)
            if differences:
                raise ValueError(f"the robot at {self.url} differs from the task you passed: {'; '.join(differences)}")
            for name in ("stall_escape_after", "stall_escape_frees_rotation", "stall_escape_upright_above_deg"):
                if getattr(task, name) != getattr(self.task, name):
                    warnings.warn(f"you train with {name} = {getattr(task, name)}, the robot at {self.url} runs "
                                  f"{getattr(self.task, name)} (the default also when its hello has no task object): "
                                  "its own task decides (ImpedanceBackend's task, or `vcskill serve-sim "
                                  "--stall-escape-after N` / a --task file)", stacklevel=3)
        if on_overload is not None and on_overload != self.on_overload:
            raise ValueError(f"the robot at {self.url} runs on_overload={self.on_overload!r}, you asked for "
                             f"{on_overload!r}; start the robot side with that mode")

    # --- pickling (training checkpoints): a real robot's state cannot be saved, only how to reach it.
    # The token is not written to disk; an unpickled env reads it from $VCSKILL_ROBOT_TOKEN again.
    def __getstate__(self) -> dict:
        return {"init_args": self._init_args}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state["init_args"])

    # --- conversion, as the local env does it (vcskill.env's public helpers) --------------------
    def encode_action(self, physical_action: np.ndarray) -> np.ndarray:
        """A physical action (6,) in this env's action space (normalized or not)."""
        physical_action = np.asarray(physical_action, dtype=float)
        return (normalize_action(physical_action, self.task) if self.normalized else physical_action).astype(
            self.dtype)

    def decode_action(self, action) -> tuple[np.ndarray, bool]:
        """Validate and clip an action of this env's space; return (physical action (6,), clipped?)."""
        return decode_action(action, self.task, self.normalized, self.action_space)

    def _emit(self, obs_physical: np.ndarray, info: dict) -> np.ndarray:
        """The local env's observation: the state (8) and the learner's inputs from ``info``."""
        for flag, key in LEARNER_INPUT_SOURCES.items():
            if getattr(self.task, flag):
                value = info.get(key)
                size = self.task.n_dof - (0 if key == "pose" else len(self.task.rotational))
                if not (isinstance(value, np.ndarray) and value.shape == (size,) and np.all(np.isfinite(value))):
                    raise self._bad_reply(f"TaskConfig.{flag} needs 'info.{key}', {size} finite numbers "
                                          f"(docs/protocol.md, \"Learner inputs beyond (8)\"); got {value!r}")
        return learner_observation(obs_physical, info, self.task, self.normalized).astype(self.dtype)

    # --- gymnasium ----------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not (isinstance(seed, (int, np.integer)) and seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        super().reset(seed=seed)
        message = {"type": "reset", "seed": None if seed is None else int(seed),
                   "options": _jsonable_options(options)}
        self._lost_mid_episode = False
        self._in_episode = False
        reply = self._request(message, retry=True)
        obs_physical = _vector(reply, "obs", self.task.state_dim)
        self._in_episode = True
        info = info_from_wire(reply.get("info", {}))
        return self._emit(obs_physical, info), info

    def step(self, action):
        physical, clipped = self.decode_action(action)
        if self._lost_mid_episode or (self._sock is None and self._in_episode):
            raise RobotConnectionError(
                f"the connection to the robot at {self.url} was lost during the episode ({self._lost_because}). "
                f"Call reset() to reconnect and start a new episode."
            )
        reply = self._request({"type": "step", "action": physical.tolist()}, retry=False)
        obs_physical = _vector(reply, "obs", self.task.state_dim)
        reward = reply.get("reward")
        terminated, truncated = reply.get("terminated"), reply.get("truncated")
        if not (isinstance(reward, (int, float)) and not isinstance(reward, bool) and math.isfinite(reward)):
            raise self._bad_reply("'reward' is not a finite number")
        if not (isinstance(terminated, bool) and isinstance(truncated, bool)):
            raise self._bad_reply("'terminated' and 'truncated' must be booleans")
        info = info_from_wire(reply.get("info", {}))
        info["clipped"] = bool(clipped or info["clipped"])
        if terminated or truncated:
            self._in_episode = False
        return self._emit(obs_physical, info), float(reward), terminated, truncated, info

    def close(self):
        if self._sock is not None:
            try:
                self._sock.settimeout(min(self.timeout, 1.0))
                self._sock.sendall(encode({"type": "bye", "id": next(self._ids)}))
                self._reader.read_line(time.monotonic() + min(self.timeout, 1.0))
            except (OSError, BridgeError):
                pass
            self._drop()
        super().close()

    def ping(self) -> float:
        """One ``ping`` round trip [s] (protocol overhead without the robot)."""
        self._request({"type": "ping"}, retry=True)
        return self.last_round_trip_s

    # --- connection ------------------------------------------------------------------------------
    def _connect(self) -> None:
        """Connect and say hello, retrying with exponential back-off: a robot that cannot be
        reached for at most ``connect_timeout``, one that answers ``busy`` for at most
        ``busy_timeout`` (both counted from now, hard limits)."""
        start = time.monotonic()
        delay, attempts, last_error = 0.05, 0, None
        while True:
            attempts += 1
            busy = False
            deadline = start + max(self.connect_timeout, self.busy_timeout if isinstance(last_error, RobotBusyError)
                                   else 0.0)
            try:
                self._open_and_greet(deadline)
                return
            except RemoteError as exc:
                self._drop()
                if exc.code in _NOT_RETRIED or (exc.code == "busy" and self.busy_timeout == 0):
                    raise
                busy, last_error = exc.code == "busy", exc
            except RobotChangedError:
                raise
            except (OSError, BridgeError) as exc:
                self._drop()
                last_error = exc
            limit = start + (self.busy_timeout if busy else self.connect_timeout)
            if time.monotonic() + delay >= limit:
                break
            time.sleep(delay)
            delay = min(2 * delay, 1.0)
        if isinstance(last_error, RobotBusyError):
            raise last_error
        raise RobotConnectionError(
            f"could not connect to the robot at {self.url} ({attempts} attempts in "
            f"{time.monotonic() - start:.2f} s, connect_timeout {self.connect_timeout:g} s): "
            f"{last_error}. Is `vcskill serve-sim` (or the robot's server) running there?"
        ) from last_error

    def _open_and_greet(self, deadline: float) -> None:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise RobotTimeoutError(f"no time left to connect to the robot at {self.url}")
        sock = socket.create_connection((self.host, self.port), timeout=min(remaining, self.timeout))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock, self._reader = sock, LineReader(sock, MAX_REPLY_BYTES)
        hello = {"type": "hello", "version": PROTOCOL_VERSION, "client": f"vcskill {__version__}"}
        if self.token is not None:
            hello["token"] = self.token
        if self._session is not None:
            hello["session"] = self._session
        reply = self._exchange(hello, deadline)
        if reply.get("type") != "hello" or reply.get("version") != PROTOCOL_VERSION:
            raise self._bad_reply(f"expected a hello reply of version {PROTOCOL_VERSION}")
        if reply.get("units", "SI") != "SI":
            raise self._bad_reply(f"units {reply.get('units')!r} are not supported (only SI)")
        self._adopt(reply)

    def _adopt(self, hello: dict) -> None:
        """Take the robot's announcement: the first one builds the task and the spaces; a later
        one must announce the same robot (or ``accept_changed_robot``)."""
        task, mode = task_from_hello(hello), str(hello.get("on_overload", "recover"))
        if self._inputs is not None:
            try:
                task = task.replace(**self._inputs)
            except ValueError as exc:  # e.g. the position input (planar only) on a robot of six DOFs
                self.close()
                raise ValueError(f"the robot at {self.url} cannot give the inputs you asked for: {exc}") from None
        if self.task is not None:
            differences = robot_differences(self.task, self.on_overload, task, mode)
            if differences and not self.accept_changed_robot:
                self.close()  # free the slot: this learner must not drive that robot
                raise RobotChangedError(self.url, differences)
            if differences:
                logging.getLogger("vcskill.bridge").warning("the robot at %s changed, adopted: %s", self.url,
                                                            "; ".join(differences))
        self.task, self.on_overload = task, mode
        self.action_space, self.observation_space = make_spaces(task, self.normalized, self.dtype)
        self.hello = hello
        self._session = hello.get("session") if isinstance(hello.get("session"), str) else None

    def _drop(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock, self._reader = None, None

    def _request(self, message: dict, *, retry: bool) -> dict:
        """Send one request and return its (non-error) reply. ``retry``: on a lost connection,
        reconnect and send it once more (only for requests that are safe to repeat)."""
        for attempt in (0, 1):
            if self._sock is None:
                self._connect()
            try:
                return self._exchange(dict(message))
            except RobotTimeoutError:
                self._drop()
                self._lost(f"the robot did not answer within {self.timeout:g} s: the server may be frozen "
                           f"and cannot be assumed to have held the robot (its watchdog holds it if it runs)")
                raise
            except RobotConnectionError as exc:
                self._drop()
                if retry and attempt == 0:
                    continue
                self._lost(str(exc))
                raise
        raise AssertionError("unreachable")

    def _lost(self, why: str) -> None:
        if self._in_episode:
            self._lost_mid_episode = True
            self._lost_because = why

    def _exchange(self, message: dict, deadline: float | None = None) -> dict:
        """One request/reply on the open socket within ``timeout`` (and ``deadline``); typed errors."""
        message_id = next(self._ids)
        message["id"] = message_id
        data = encode(message)
        t0 = time.perf_counter()
        deadline = min(time.monotonic() + self.timeout, math.inf if deadline is None else deadline)
        try:
            self._sock.settimeout(max(1e-3, deadline - time.monotonic()))
            self._sock.sendall(data)
            line = self._reader.read_line(deadline)
        except TimeoutError:
            raise RobotTimeoutError(
                f"the robot at {self.url} did not answer {message['type']!r} in time"
            ) from None
        except (OSError, ConnectionClosed) as exc:
            raise RobotConnectionError(
                f"connection to the robot at {self.url} lost during {message['type']!r} ({exc}) without a "
                f"message from the server: if it is alive it holds the robot (x_d <- x); if it died, "
                f"it cannot have — check the robot") from None
        except LineTooLong as exc:
            self._drop()
            raise self._bad_reply(str(exc)) from None
        self.last_round_trip_s = time.perf_counter() - t0
        self.last_server_s = math.nan
        try:
            reply = json.loads(line)
        except ValueError:
            self._drop()
            raise self._bad_reply("not JSON") from None
        if not isinstance(reply, dict):
            self._drop()
            raise self._bad_reply("not an object")
        if reply.get("type") == "error":
            self._raise_error_reply(reply)
        if reply.get("id") != message_id:
            self._drop()
            raise self._bad_reply(f"reply id {reply.get('id')!r} does not answer request {message_id}")
        elapsed = reply.get("elapsed_s")
        if isinstance(elapsed, (int, float)) and not isinstance(elapsed, bool):
            self.last_server_s = float(elapsed)
        return reply

    def _raise_error_reply(self, reply: dict):
        code, text = str(reply.get("code")), str(reply.get("message", ""))
        if reply.get("id") is None and reply.get("fatal", True):
            # unsolicited (e.g. the server's idle timeout) before it closed: the connection is gone
            self._drop()
            raise RobotConnectionError(f"the robot at {self.url} closed the connection ({code}: {text}); "
                                       f"the server holds the robot (x_d <- x) when it closes a learner")
        if reply.get("fatal", True):
            self._drop()
            self._lost(f"the robot answered {code}: {text}")
        raise remote_error(code, text, self.url)

    def _bad_reply(self, why: str) -> ProtocolError:
        self._drop()
        return ProtocolError("bad_request", f"malformed reply from the robot at {self.url}: {why}")

    def __repr__(self) -> str:
        return f"RemotePegInHoleEnv({self.url!r}, normalized={self.normalized})"


def _check_arguments(timeout, connect_timeout, busy_timeout, on_overload, render_mode) -> None:
    def seconds(value) -> bool:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)

    for name, value in (("timeout", timeout), ("connect_timeout", connect_timeout)):
        if not (seconds(value) and value > 0):
            raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    if not (seconds(busy_timeout) and busy_timeout >= 0):
        raise ValueError(f"busy_timeout must be a number of seconds >= 0, got {busy_timeout!r}")
    if render_mode is not None:
        raise ValueError("rendering is not available through the robot bridge (render_mode must be None)")
    if on_overload is not None and on_overload not in ON_OVERLOAD_MODES:
        raise ValueError(f"on_overload must be one of {ON_OVERLOAD_MODES}, got {on_overload!r}")


def _vector(reply: dict, key: str, size: int) -> np.ndarray:
    values = reply.get(key)
    if not (isinstance(values, list) and len(values) == size
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)):
        raise ProtocolError("bad_request", f"reply '{key}' must be a list of {size} numbers")
    array = np.array(values, dtype=float)
    if not np.all(np.isfinite(array)):
        raise ProtocolError("bad_request", f"reply '{key}' has non-finite entries")
    return array


def _jsonable_options(options: dict | None) -> dict:
    out = {}
    for key, value in dict(options or {}).items():
        if isinstance(value, (bool, np.bool_)):
            out[key] = bool(value)
        elif isinstance(value, (int, float, np.integer, np.floating)):
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"reset option {key!r} must be finite, got {value}")
            out[key] = value
        else:
            raise ValueError(f"reset option {key!r} must be a number or a boolean, got {value!r}")
    return out
