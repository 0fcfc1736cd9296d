"""The robot socket protocol, version 1: framing, strict decoding, request validation, typed errors.

The normative description is ``docs/protocol.md``; this module is its executable form and is
shared by the server (:mod:`vcskill.bridge.server`) and the client (:mod:`vcskill.bridge.client`).

Framing: one JSON object per line (UTF-8, terminated by ``\\n``), at most
:data:`MAX_MESSAGE_BYTES` bytes including the newline. Every line the server receives is
answered by exactly one reply line, in order. Numbers on the wire are **physical SI units**
(m, rad, N, N·m, N/m, N·m/rad); normalization is the learner's business.
"""

from __future__ import annotations

import ipaddress
import json
import math
import socket
import time
from urllib.parse import urlsplit

import numpy as np

from vcskill.task import ACTION_NAMES

PROTOCOL_VERSION = 1
"""Bumped on any incompatible change of the messages below."""
MAX_MESSAGE_BYTES = 65536
"""Longest line (including the newline) the server accepts."""
MAX_REPLY_BYTES = 1 << 20
"""Longest reply line the client accepts."""
DEFAULT_PORT = 5555
DEFAULT_WATCHDOG_S = 2.0
"""No command for this long after the last reply while the robot is armed → hold (x_d ← x)."""
TOKEN_ENV_VAR = "VCSKILL_ROBOT_TOKEN"
"""Environment variable read for the token when none is passed explicitly."""
RESET_OPTION_KEYS = ("angle_deg", "offset_mm", "fresh", "direction_deg", "offset_z_mm", "yaw_deg")
"""Reset options a request may carry; the last three are the spatial task's (a planar robot refuses them as
``bad_options``)."""
MAX_ID_CHARS = 64
MAX_SEED = 2**64
MAX_NESTING = 32
"""Deepest nesting of arrays/objects a request may have (the request object itself is level 1)."""

#: code -> (fatal: the server closes the connection after replying, meaning)
ERRORS: dict[str, tuple[bool, str]] = {
    "bad_json": (False, "the line is not UTF-8 JSON, has a duplicate key, or a non-finite number"),
    "bad_request": (False, "valid JSON but not a valid request (not an object, unknown type, bad field, "
                           "or hello twice)"),
    "too_large": (True, "the line exceeds max_message_bytes (before hello: more than max_hello_bytes sent)"),
    "handshake_required": (False, "a request other than hello or bye before a successful hello"),
    "version_mismatch": (True, "the server does not speak the requested protocol version"),
    "unauthorized": (True, "missing or wrong token"),
    "busy": (True, "another learner is active (or the server has too many connections)"),
    "no_episode": (False, "step without an active episode (never reset, episode ended, or the robot was held)"),
    "bad_action": (False, "the action is not 6 finite numbers"),
    "bad_options": (False, "reset seed or options are invalid"),
    "timeout": (True, "handshake, message or idle time limit exceeded"),
    "robot_error": (False, "the robot failed to execute the command; it holds and the episode is over"),
    "shutting_down": (True, "the server is stopping"),
}


# --- errors -------------------------------------------------------------------------------
class BridgeError(Exception):
    """Base of every error raised by the bridge."""


class ProtocolError(BridgeError):
    """A message violates the protocol; ``code`` is one of :data:`ERRORS`."""

    def __init__(self, code: str, message: str):
        if code not in ERRORS:
            raise KeyError(f"unknown error code {code!r}")
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message

    @property
    def fatal(self) -> bool:
        return ERRORS[self.code][0]


class RemoteError(BridgeError, RuntimeError):
    """The robot answered a request with a typed error."""

    def __init__(self, code: str, message: str, url: str = ""):
        where = f" from {url}" if url else ""
        super().__init__(f"robot error {code!r}{where}: {message}")
        self.code = code
        self.message = message


class RemoteValueError(RemoteError, ValueError):
    """The robot refused the request's content (``bad_action``, ``bad_options``, ``bad_request``)."""


class RobotBusyError(RemoteError):
    """Another learner is driving the robot."""


class RobotAuthError(RemoteError, PermissionError):
    """The robot refused the token."""


class RobotConnectionError(BridgeError, ConnectionError):
    """The connection to the robot could not be made or was lost."""


class RobotTimeoutError(BridgeError, TimeoutError):
    """The robot did not answer in time."""


class RobotChangedError(BridgeError, ValueError):
    """The robot announced other task, limits or ``on_overload`` than the env was built with;
    ``differences`` lists them as ``"name: before -> now"``."""

    def __init__(self, url: str, differences: list[str]):
        super().__init__(
            f"the robot at {url} changed since this env was built ({len(differences)} differences: "
            + "; ".join(differences) + "). Its normalization and limits would no longer match the learner's: "
            "build a new env, or pass accept_changed_robot=True to adopt the new robot"
        )
        self.differences = list(differences)


def remote_error(code: str, message: str, url: str = "") -> RemoteError:
    """The client-side exception for an error reply."""
    if code in ("bad_action", "bad_options", "bad_request", "bad_json"):
        return RemoteValueError(code, message, url)
    if code == "busy":
        return RobotBusyError(code, message, url)
    if code == "unauthorized":
        return RobotAuthError(code, message, url)
    return RemoteError(code, message, url)


# --- encoding -------------------------------------------------------------------------------
def to_jsonable(value):
    """``value`` with numpy types made plain and non-finite floats replaced by ``None``.

    Anything that is not a number, string, bool, None, sequence or str-keyed mapping is dropped
    (mapped to ``None``) so that a reply can always be encoded.
    """
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        return [to_jsonable(v) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    return None


def encode(message: dict) -> bytes:
    """One message as a line of compact JSON (numbers round-trip exactly; NaN/inf are refused)."""
    return json.dumps(message, allow_nan=False, separators=(",", ":")).encode("utf-8") + b"\n"


def error_message(code: str, message: str, request_id=None) -> dict:
    """The error reply ``{"type": "error", "id", "code", "message", "fatal"}``."""
    return {"type": "error", "id": request_id, "code": code, "message": message, "fatal": ERRORS[code][0]}


# --- strict decoding ------------------------------------------------------------------------
def _reject_constant(name: str):
    raise ValueError(f"non-finite number {name} is not allowed")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise ValueError(f"number {text[:40]} overflows a double")
    return value


def _finite_int(text: str) -> int:
    value = int(text)  # beyond 4300 digits Python itself raises ValueError
    if len(text) > 308:  # a literal of at most 308 characters is below 1e308: it fits a double
        try:
            float(value)
        except OverflowError:
            raise ValueError(f"number {text[:40]}... overflows a double") from None
    return value


def _no_duplicates(pairs):
    result = {}
    for key, value in pairs:
        if key in result:
            raise ValueError(f"duplicate key {key[:40]!r}")
        result[key] = value
    return result


_DECODER = json.JSONDecoder(
    parse_constant=_reject_constant, parse_float=_finite_float, parse_int=_finite_int,
    object_pairs_hook=_no_duplicates,
)


def _deeper_than(value, limit: int) -> bool:
    """True when ``value`` nests arrays/objects more than ``limit`` levels (iterative: no recursion)."""
    stack = [(value, 1)]
    while stack:
        item, depth = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


def decode(line: bytes) -> dict:
    """Parse one line (without its newline) strictly; raises :class:`ProtocolError`.

    Refused: invalid UTF-8 (a BOM too), anything but one JSON object, ``NaN``/``Infinity``
    tokens, numbers (integer or not) that overflow a double, duplicate keys, nesting deeper than
    :data:`MAX_NESTING`.
    """
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError("bad_json", f"not UTF-8: {exc.reason} at byte {exc.start}") from None
    if text.startswith("\ufeff"):
        raise ProtocolError("bad_json", "a byte order mark (BOM) is not allowed before the JSON object")
    try:
        value = _DECODER.decode(text)  # JSON whitespace (incl. a trailing \r) is allowed around the value
    except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
        raise ProtocolError("bad_json", _short(str(exc) or type(exc).__name__)) from None
    # only a line with many brackets can nest deeply: the depth walk stays off the hot path
    if line.count(b"[") + line.count(b"{") > MAX_NESTING and _deeper_than(value, MAX_NESTING):
        raise ProtocolError("bad_json", f"nested deeper than {MAX_NESTING} levels")
    if not isinstance(value, dict):
        raise ProtocolError("bad_request", f"a message must be a JSON object, got {type(value).__name__}")
    return value


def _short(text: str, limit: int = 200) -> str:
    return text if len(text) <= limit else text[:limit] + "..."


# --- request validation -----------------------------------------------------------------------
def request_id(message: dict):
    """The request's ``id`` if it is valid (int or a string of ≤ 64 characters), else None."""
    value = message.get("id")
    if isinstance(value, bool):
        return None
    if isinstance(value, int) and abs(value) < 2**63:
        return value
    if isinstance(value, str) and len(value) <= MAX_ID_CHARS:
        return value
    return None


def check_id(message: dict) -> None:
    if "id" in message and message["id"] is not None and request_id(message) is None:
        raise ProtocolError("bad_request", f"id must be an integer or a string of at most {MAX_ID_CHARS} characters")


def request_type(message: dict) -> str:
    kind = message.get("type")
    if not isinstance(kind, str):
        raise ProtocolError("bad_request", "missing or non-string field 'type'")
    if kind not in ("hello", "reset", "step", "ping", "bye"):
        raise ProtocolError("bad_request", f"unknown request type {_short(kind, 40)!r}")
    return kind


def is_number(value) -> bool:
    """A JSON number (bool is not a number)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def parse_hello(message: dict) -> tuple[int, str | None, str | None]:
    """(version, token, session) of a hello request."""
    version = message.get("version")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ProtocolError("bad_request", "hello needs an integer 'version'")
    token = message.get("token")
    if token is not None and not isinstance(token, str):
        raise ProtocolError("bad_request", "'token' must be a string")
    session = message.get("session")
    if session is not None and not (isinstance(session, str) and len(session) <= MAX_ID_CHARS):
        raise ProtocolError("bad_request", f"'session' must be a string of at most {MAX_ID_CHARS} characters")
    return version, token, session


def parse_action(message: dict, names: tuple[str, ...] = ACTION_NAMES) -> np.ndarray:
    """The step's action as a finite float64 array in SI units, one entry per name of the robot's task
    (``TaskConfig.action_names``: 6 planar, 12 spatial); raises ``bad_action``."""
    action = message.get("action")
    if not isinstance(action, list) or len(action) != len(names):
        raise ProtocolError("bad_action", f"'action' must be a list of {len(names)} numbers {names}")
    values = []
    for name, value in zip(names, action, strict=True):
        if not is_number(value):
            raise ProtocolError("bad_action", f"action {name} is not a number")
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            raise ProtocolError("bad_action", f"action {name} is not finite")
        values.append(number)
    return np.array(values, dtype=float)


def parse_reset(message: dict) -> tuple[int | None, dict]:
    """(seed, options) of a reset request; raises ``bad_options``."""
    seed = message.get("seed")
    if seed is not None and not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < MAX_SEED):
        raise ProtocolError("bad_options", "'seed' must be null or an integer in [0, 2**64)")
    options = message.get("options")
    if options is None:
        options = {}
    if not isinstance(options, dict):
        raise ProtocolError("bad_options", "'options' must be an object")
    clean = {}
    for key, value in options.items():
        if key not in RESET_OPTION_KEYS:
            raise ProtocolError("bad_options", f"unknown reset option {_short(key, 40)!r} (known: {RESET_OPTION_KEYS})")
        if key == "fresh":
            if not isinstance(value, bool):
                raise ProtocolError("bad_options", "option 'fresh' must be true or false")
        elif not (is_number(value) and math.isfinite(_to_float(value))):
            raise ProtocolError("bad_options", f"option {key!r} must be a finite number")
        clean[key] = value if key == "fresh" else float(value)
    return seed, clean


def _to_float(value) -> float:
    try:
        return float(value)
    except OverflowError:
        return math.inf


# --- info on the wire ---------------------------------------------------------------------------
ARRAY_INFO_KEYS = ("pose", "tip_position", "reference", "stiffness", "wrench", "peak_wrench")
"""Info entries that are float arrays in SI units: per DOF in the task's DOF order ((x, y, w) planar), and
``tip_position`` the peg tip's (x, y) planar, (x, y, z) spatial."""
REQUIRED_INFO_KEYS = ("success", "overload", "lppr_active", "clipped")


def info_from_wire(info) -> dict:
    """A reply's ``info`` as the local env reports it (arrays as numpy)."""
    if not isinstance(info, dict):
        raise ProtocolError("bad_request", "reply 'info' must be an object")
    out = dict(info)
    for key in ARRAY_INFO_KEYS:
        if isinstance(out.get(key), list):
            out[key] = np.array([np.nan if v is None else v for v in out[key]], dtype=float)
    for key in REQUIRED_INFO_KEYS:
        out[key] = bool(out.get(key, False))
    out.setdefault("out_of_workspace", False)
    out.setdefault("sim_error", None)
    out.setdefault("reward_terms", {})
    return out


# --- addresses --------------------------------------------------------------------------------
def is_loopback(host: str) -> bool:
    """True when every address ``host`` resolves to is a loopback address."""
    if host in ("", "0.0.0.0", "::"):
        return False
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    addresses = {info[4][0] for info in infos}
    return bool(addresses) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)


def parse_robot_url(url: str) -> tuple[str, int]:
    """``tcp://host:port`` (IPv6 as ``tcp://[::1]:5555``) -> (host, port); ValueError otherwise."""
    if not isinstance(url, str):
        raise ValueError(f"robot must be a URL string like 'tcp://127.0.0.1:{DEFAULT_PORT}', got {url!r}")
    parts = urlsplit(url)
    if parts.scheme != "tcp":
        raise ValueError(f"robot URL must start with tcp://, got {url!r} (e.g. 'tcp://127.0.0.1:{DEFAULT_PORT}')")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username or parts.password:
        raise ValueError(
            f"robot URL {url!r} must be just tcp://host:port (pass the token as token=..., "
            f"or in ${TOKEN_ENV_VAR}, not in the URL)"
        )
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"robot URL {url!r}: {exc}") from None
    if not parts.hostname or port is None:
        raise ValueError(f"robot URL {url!r} needs a host and a port, e.g. 'tcp://127.0.0.1:{DEFAULT_PORT}'")
    return parts.hostname, port


# --- line reading ---------------------------------------------------------------------------------
class ConnectionClosed(BridgeError):
    """The peer closed the connection (``partial`` bytes of an unfinished line were pending)."""

    def __init__(self, partial: int = 0):
        super().__init__("connection closed" + (f" in the middle of a message ({partial} bytes)" if partial else ""))
        self.partial = partial


class LineTooLong(BridgeError):
    """A line exceeded the reader's limit."""


class LineReader:
    """Buffered reading of newline-terminated lines from a socket, with a size limit.

    ``read_line(deadline)`` returns one line without its newline, raises ``TimeoutError``
    (``TimeoutError``) when ``deadline`` (``time.monotonic()`` seconds) passes, :class:`LineTooLong`
    when more than ``limit`` bytes arrive without a newline, :class:`ConnectionClosed` at EOF.
    """

    def __init__(self, sock: socket.socket, limit: int):
        self.sock = sock
        self.limit = limit
        self.buffer = bytearray()
        self._scanned = 0

    def pending(self) -> int:
        return len(self.buffer)

    def pop_line(self) -> bytes | None:
        """A complete buffered line, or None; raises LineTooLong."""
        index = self.buffer.find(b"\n", self._scanned)
        if index < 0:
            self._scanned = len(self.buffer)
            if len(self.buffer) >= self.limit:
                raise LineTooLong(f"more than {self.limit} bytes without a newline")
            return None
        if index + 1 > self.limit:
            raise LineTooLong(f"a line of {index + 1} bytes exceeds the limit of {self.limit}")
        line = bytes(self.buffer[:index])
        del self.buffer[: index + 1]
        self._scanned = 0
        return line

    def fill(self, timeout: float | None) -> None:
        """Receive once (waiting at most ``timeout`` s); ConnectionClosed at EOF."""
        self.sock.settimeout(timeout)
        # the buffer holds only an unfinished line here: never take in more than the limit needs to refuse it
        chunk = self.sock.recv(max(1, min(65536, self.limit + 1 - len(self.buffer))))
        if not chunk:
            raise ConnectionClosed(len(self.buffer))
        self.buffer += chunk

    def read_line(self, deadline: float | None) -> bytes:
        while True:
            line = self.pop_line()
            if line is not None:
                return line
            if deadline is None:
                self.fill(None)
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError("timed out")
                self.fill(remaining)
