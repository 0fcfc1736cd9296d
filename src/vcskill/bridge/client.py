"""RemotePegInHoleEnv: the peg-in-hole env on a robot reached over the socket protocol.

``gymnasium.make("vcskill/PegInHole2D-v0", robot="tcp://host:port")`` builds one. It has the
same spaces, the same normalization and the same ``info`` keys as the local
:class:`~vcskill.env.PegInHoleEnv`; with the simulator behind ``vcskill serve-sim`` the same
seed gives bit-identical observations and rewards. The wire carries physical SI units; this
class converts from and to the normalized spaces with the limits the robot announces.

Safety and failure behaviour: NaN/inf or wrongly shaped actions raise ``ValueError`` here and
are never sent; out-of-range actions are clipped here and again on the robot. Every request has
a reply deadline (``timeout``); connecting retries with exponential back-off for up to
``connect_timeout`` seconds, and a lost connection is re-established (resuming the session) on
the next ``reset``. A connection lost mid-episode cannot be resumed: the robot holds
(x_d ← x) and ``step`` raises :class:`~vcskill.bridge.protocol.RobotConnectionError` until the
next ``reset``.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import socket
import time

import gymnasium as gym
import numpy as np

from vcskill import __version__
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
    RobotConnectionError,
    RobotTimeoutError,
    encode,
    info_from_wire,
    parse_robot_url,
    remote_error,
)
from vcskill.env import ON_OVERLOAD_MODES, PegInHoleEnv
from vcskill.task import OBS_DIM, TaskConfig

_NOT_RETRIED = ("busy", "unauthorized", "version_mismatch")


class RemotePegInHoleEnv(gym.Env):
    """The peg-in-hole env of a robot at ``robot = "tcp://host:port"`` (see the module docstring).

    Arguments: ``token`` (default ``$VCSKILL_ROBOT_TOKEN``), ``timeout`` the reply deadline per
    request [s], ``connect_timeout`` the total time spent (re)connecting with back-off [s],
    ``normalized`` as for the local env. ``task`` and ``on_overload`` are optional expectations:
    when given they must match what the robot announces (the robot decides them), else
    ``ValueError``. Everything else about the task comes from the robot's hello.
    """

    metadata = {"render_modes": [], "render_fps": 2}

    def __init__(
        self,
        robot: str,
        *,
        token: str | None = None,
        timeout: float = 10.0,
        connect_timeout: float = 10.0,
        normalized: bool = True,
        task: TaskConfig | None = None,
        on_overload: str | None = None,
        render_mode: str | None = None,
    ):
        self._init_args = dict(robot=robot, timeout=timeout, connect_timeout=connect_timeout,
                               normalized=normalized, task=task, on_overload=on_overload)
        self.host, self.port = parse_robot_url(robot)
        self.url = robot
        for name, value in (("timeout", timeout), ("connect_timeout", connect_timeout)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
        if render_mode is not None:
            raise ValueError("rendering is not available through the robot bridge (render_mode must be None)")
        if on_overload is not None and on_overload not in ON_OVERLOAD_MODES:
            raise ValueError(f"on_overload must be one of {ON_OVERLOAD_MODES}, got {on_overload!r}")
        self.token = token if token is not None else os.environ.get(TOKEN_ENV_VAR) or None
        self.timeout = float(timeout)
        self.connect_timeout = float(connect_timeout)
        self.normalized = bool(normalized)
        self.render_mode = None

        self._sock: socket.socket | None = None
        self._reader: LineReader | None = None
        self._session: str | None = None
        self._ids = itertools.count(1)
        self._in_episode = False
        self._lost_mid_episode = False
        self.hello: dict = {}
        """The robot's hello reply (limits, watchdog timeout, on_overload, task ...)."""
        self.last_round_trip_s = math.nan
        """Wall time of the last request, send to reply [s] (kept out of ``info`` so that it equals the local
        env's)."""
        self.last_server_s = math.nan
        """Time the robot spent on the last request, as it reports it (``elapsed_s``), else NaN [s]."""

        self._connect()
        try:
            self.task = self._task_from_hello(self.hello)
            self.on_overload = self.hello.get("on_overload", "recover")
            if task is not None:
                _check_same_task(task, self.task, self.url)
            if self.task.observe_tilt or (task is not None and task.observe_tilt):
                raise ValueError("TaskConfig.observe_tilt: the bridge carries observation (8) only (protocol "
                                 "version 1); train on the robot without the tilt input")
            if on_overload is not None and on_overload != self.on_overload:
                raise ValueError(f"the robot at {self.url} runs on_overload={self.on_overload!r}, you asked for "
                                 f"{on_overload!r}; start the robot side with that mode")
        except Exception:
            self.close()  # free the robot's learner slot at once
            raise

        # the same spaces as the local PegInHoleEnv (float32, as SB3 expects)
        self.dtype = np.dtype(np.float32)
        self._make_spaces()

    # --- pickling (training checkpoints): a real robot's state cannot be saved, only how to reach it.
    # The token is not written to disk; an unpickled env reads it from $VCSKILL_ROBOT_TOKEN again.
    def __getstate__(self) -> dict:
        return {"init_args": self._init_args}

    def __setstate__(self, state: dict) -> None:
        self.__init__(**state["init_args"])

    # the local env's action conversion, so that both clip and convert identically
    encode_action = PegInHoleEnv.encode_action
    decode_action = PegInHoleEnv.decode_action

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
        obs_physical = _vector(reply, "obs", OBS_DIM)
        self._in_episode = True
        info = info_from_wire(reply.get("info", {}))
        return self._emit(obs_physical), info

    def step(self, action):
        physical, clipped = self.decode_action(action)
        if self._lost_mid_episode or (self._sock is None and self._in_episode):
            raise RobotConnectionError(
                f"the connection to the robot at {self.url} was lost during the episode; the robot holds "
                f"(x_d <- x). Call reset() to reconnect and start a new episode."
            )
        reply = self._request({"type": "step", "action": physical.tolist()}, retry=False)
        obs_physical = _vector(reply, "obs", OBS_DIM)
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
        return self._emit(obs_physical), float(reward), terminated, truncated, info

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

    # --- conversion: the local env's, so both sides build spaces and observations identically ---
    _make_spaces = PegInHoleEnv._make_spaces
    _emit = PegInHoleEnv._emit

    @staticmethod
    def _task_from_hello(hello: dict) -> TaskConfig:
        """The robot's TaskConfig: its ``task`` object if it sent one, else built from ``limits``."""
        try:
            if isinstance(hello.get("task"), dict):
                known = {f for f in TaskConfig.__dataclass_fields__ if f != "extra"}
                return TaskConfig.from_dict({k: v for k, v in hello["task"].items() if k in known})
            limits = hello["limits"]
            step, stiffness, force = (np.asarray(limits[k], dtype=float) for k in ("step", "stiffness", "force"))
            if not (step.shape == stiffness.shape == force.shape == (3,)):
                raise ValueError("limits must be three 3-vectors")
            if step[0] != step[1] or stiffness[0] != stiffness[1] or force[0] != force[1]:
                raise ValueError("vcskill needs equal x and y limits")
            hole_depth_mm = float(hello.get("hole_depth", 0.036)) * 1e3
            return TaskConfig(
                max_step_xy_mm=step[0] * 1e3, max_step_w_deg=math.degrees(step[2]),
                max_stiffness_xy_N_per_m=stiffness[0], max_stiffness_w_Nm_per_rad=stiffness[2],
                force_limit_xy_N=force[0], torque_limit_Nm=force[2],
                max_steps=int(hello.get("max_steps", 100)), hole_depth_mm=hole_depth_mm,
                peg_length_mm=max(60.0, hole_depth_mm + 10.0),
                success_depth_fraction=float(hello.get("success_depth_fraction", 0.98)),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise ProtocolError("bad_request", f"the robot's hello has unusable limits/task: {exc}") from None

    # --- connection ------------------------------------------------------------------------------
    def _connect(self) -> None:
        """Connect and say hello, retrying with exponential back-off until ``connect_timeout``."""
        deadline = time.monotonic() + self.connect_timeout
        delay, attempts, last_error = 0.05, 0, None
        while True:
            attempts += 1
            try:
                self._open_and_greet(deadline)
                return
            except RemoteError as exc:
                self._drop()
                if exc.code in _NOT_RETRIED:
                    raise
                last_error = exc
            except (OSError, BridgeError) as exc:
                self._drop()
                last_error = exc
            if time.monotonic() + delay > deadline:
                break
            time.sleep(delay)
            delay = min(2 * delay, 1.0)
        raise RobotConnectionError(
            f"could not connect to the robot at {self.url} ({attempts} attempts over {self.connect_timeout:g} s): "
            f"{last_error}. Is `vcskill serve-sim` (or the robot's server) running there?"
        ) from last_error

    def _open_and_greet(self, deadline: float) -> None:
        remaining = max(0.01, deadline - time.monotonic())
        sock = socket.create_connection((self.host, self.port), timeout=min(remaining, self.timeout))
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock, self._reader = sock, LineReader(sock, MAX_REPLY_BYTES)
        hello = {"type": "hello", "version": PROTOCOL_VERSION, "client": f"vcskill {__version__}"}
        if self.token is not None:
            hello["token"] = self.token
        if self._session is not None:
            hello["session"] = self._session
        reply = self._exchange(hello)
        if reply.get("type") != "hello" or reply.get("version") != PROTOCOL_VERSION:
            raise self._bad_reply(f"expected a hello reply of version {PROTOCOL_VERSION}")
        if reply.get("units", "SI") != "SI":
            raise self._bad_reply(f"units {reply.get('units')!r} are not supported (only SI)")
        self.hello = reply
        self._session = reply.get("session") if isinstance(reply.get("session"), str) else None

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
                self._lost_mid_episode = self._in_episode
                raise
            except RobotConnectionError:
                self._drop()
                if retry and attempt == 0:
                    continue
                self._lost_mid_episode = self._in_episode
                raise
        raise AssertionError("unreachable")

    def _exchange(self, message: dict) -> dict:
        """One request/reply on the open socket; raises typed errors."""
        message_id = next(self._ids)
        message["id"] = message_id
        data = encode(message)
        t0 = time.perf_counter()
        deadline = time.monotonic() + self.timeout
        try:
            self._sock.settimeout(self.timeout)
            self._sock.sendall(data)
            line = self._reader.read_line(deadline)
        except TimeoutError:
            raise RobotTimeoutError(
                f"the robot at {self.url} did not answer {message['type']!r} within {self.timeout:g} s"
            ) from None
        except (OSError, ConnectionClosed) as exc:
            raise RobotConnectionError(f"connection to the robot at {self.url} lost during "
                                       f"{message['type']!r}: {exc}") from None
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
            code, text = str(reply.get("code")), str(reply.get("message", ""))
            if reply.get("id") is None and reply.get("fatal", True):
                # unsolicited (e.g. the server's idle timeout) before it closed: the connection is gone
                self._drop()
                raise RobotConnectionError(f"the robot at {self.url} closed the connection ({code}: {text})")
            if reply.get("fatal", True):
                self._drop()
                if self._in_episode:
                    self._lost_mid_episode = True
            raise remote_error(code, text, self.url)
        if reply.get("id") != message_id:
            self._drop()
            raise self._bad_reply(f"reply id {reply.get('id')!r} does not answer request {message_id}")
        elapsed = reply.get("elapsed_s")
        if isinstance(elapsed, (int, float)) and not isinstance(elapsed, bool):
            self.last_server_s = float(elapsed)
        return reply

    def _bad_reply(self, why: str) -> ProtocolError:
        self._drop()
        return ProtocolError("bad_request", f"malformed reply from the robot at {self.url}: {why}")

    def __repr__(self) -> str:
        return f"RemotePegInHoleEnv({self.url!r}, normalized={self.normalized})"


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


def _check_same_task(expected: TaskConfig, actual: TaskConfig, url: str) -> None:
    checks = {"force_limit": (expected.force_limit, actual.force_limit),
              "step_limit": (expected.step_limit, actual.step_limit),
              "stiffness_limit": (expected.stiffness_limit, actual.stiffness_limit)}
    for name, (mine, theirs) in checks.items():
        if not np.allclose(mine, theirs, rtol=1e-9, atol=0):
            raise ValueError(
                f"the robot at {url} has {name} {theirs.tolist()}, the task you passed has {mine.tolist()}"
            )
    if expected.max_steps != actual.max_steps:
        raise ValueError(f"the robot at {url} has max_steps {actual.max_steps}, the task you passed has "
                         f"{expected.max_steps}")
