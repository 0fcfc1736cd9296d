"""RobotGuard: the safety state around a :class:`~vcskill.bridge.backend.RobotBackend`.

It is the only code that calls the backend. It keeps the episode state (armed, episode active,
why it ended), clips actions to the task's limits, holds the robot on the watchdog and on every
exit path, and contains the backend's exceptions: whatever a backend raises becomes a
:class:`~vcskill.bridge.protocol.ProtocolError` ``robot_error`` after a hold, and a hold that
fails is retried and then leaves the guard *faulted* — commands are refused until a reset
succeeds, and the watchdog keeps retrying the hold. The caller serializes access with ``lock``.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from vcskill.bridge.backend import RobotBackend
from vcskill.bridge.protocol import ProtocolError, to_jsonable

log = logging.getLogger("vcskill.bridge")

HOLD_ATTEMPTS = 3
"""A failing hold is tried this many times in a row before the guard is faulted."""
HOLD_RETRY_S = (0.1, 2.0)
"""While faulted, the watchdog retries the hold with this back-off (first, longest) [s]."""
_ENDS = {
    "watchdog": "the watchdog held the robot after {timeout:g} s without a command",
    "disconnect": "the learner disconnected",
    "bye": "the learner said bye",
}


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"[:400]


class RobotGuard:
    """Episode state and safety rules over one backend; every method is called under the lock."""

    def __init__(self, backend: RobotBackend, watchdog_s: float):
        self.backend = backend
        self.watchdog_s = float(watchdog_s)
        self.armed = False  # the robot executes a learner's commands (from reset until held)
        self.episode_active = False
        self.episode_end = "no reset yet"
        self.fault: str | None = None
        """Set when the robot could not be held: commands get ``robot_error`` until a reset succeeds."""
        self._force_fresh = False
        self._retry_at = math.inf
        self._retry_wait = HOLD_RETRY_S[0]
        self.last_command = time.monotonic()
        self.holds: list[dict] = []
        """Every hold: reason ("watchdog", "disconnect", "bye", "takeover", "robot_error", "shutdown",
        "retry"), monotonic time, pose and reference before it (None if unreadable), ``ok``, ``error``."""

    # --- commands -----------------------------------------------------------------------------
    def reset(self, seed: int | None, options: dict) -> tuple[np.ndarray, dict, float]:
        """(obs, info, seconds spent) of a new episode; the robot is armed."""
        if self._force_fresh:
            options = {**options, "fresh": True}  # after a hold the held state is no start to recover from
        t0 = time.perf_counter()
        try:
            obs, info = self.backend.reset(seed, options)
        except ValueError as exc:
            raise ProtocolError("bad_options", str(exc)) from None
        except Exception as exc:
            self._backend_failed("reset", exc)
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (self.backend.task.state_dim,) or not np.all(np.isfinite(obs)):  # the state (8)
            self._backend_failed("reset", ValueError("the robot produced a non-finite or mis-shaped observation"))
        self.fault = None  # a successful reset puts the robot in a known state again
        self._retry_at = math.inf
        self._force_fresh = False
        self.armed = self.episode_active = True
        self.episode_end = ""
        self.last_command = time.monotonic()
        return obs, info, time.perf_counter() - t0

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict, float]:
        """(obs, reward, terminated, truncated, info, seconds spent) of one clipped action."""
        if self.fault is not None:
            raise ProtocolError("robot_error", f"{self.fault}; send reset")
        if not self.episode_active:
            raise ProtocolError("no_episode", f"no active episode ({self.episode_end}); send reset")
        task = self.backend.task
        physical = np.clip(action, task.action_low, task.action_high)  # eq. (3), exact SI bounds
        t0 = time.perf_counter()
        try:
            obs, reward, terminated, truncated, info = self.backend.step(physical)
            obs, reward = np.asarray(obs, dtype=float), float(reward)
        except Exception as exc:
            self._backend_failed("step", exc)
        if obs.shape != (task.state_dim,) or not (np.all(np.isfinite(obs)) and math.isfinite(reward)):
            self._backend_failed("step", ValueError("the robot produced a non-finite observation or reward"))
        info = dict(info)
        info["clipped"] = bool(not np.array_equal(physical, action) or info.get("clipped", False))
        if terminated or truncated:
            self.episode_active = False
            self.episode_end = "the episode ended"
        self.last_command = time.monotonic()
        return obs, reward, bool(terminated), bool(truncated), info, time.perf_counter() - t0

    def _backend_failed(self, what: str, exc: Exception):
        log.error("robot backend %s failed: %s", what, _describe(exc))
        held = self.hold("robot_error")
        after = "the robot holds" if held else f"and the hold failed too ({self.fault})"
        raise ProtocolError("robot_error", f"{what} failed: {_describe(exc)}; {after}") from None

    # --- holding --------------------------------------------------------------------------------
    def hold(self, reason: str) -> bool:
        """x_d ← x, tried up to :data:`HOLD_ATTEMPTS` times; True when the robot holds. Never raises:
        it runs on every exit path (watchdog, disconnect, shutdown) and must not break them."""
        before = self._read_state()
        error = None
        for attempt in range(1, HOLD_ATTEMPTS + 1):
            try:
                self.backend.hold()
                error = None
                break
            except Exception as exc:
                error = exc
                log.error("robot hold failed (%s, attempt %d of %d): %s", reason, attempt, HOLD_ATTEMPTS,
                          _describe(exc))
        self.holds.append({"reason": reason, "time": time.monotonic(),
                           "pose": None if before is None else before.pose,
                           "reference_before": None if before is None else before.reference,
                           "ok": error is None, "error": None if error is None else _describe(error)})
        if self.episode_active:
            self.episode_end = _ENDS.get(reason, "the robot was held ({reason})").format(
                timeout=self.watchdog_s, reason=reason)
        self.armed = self.episode_active = False
        self._force_fresh = True
        if error is None:
            self.fault = None
            self._retry_at = math.inf
            log.log(logging.INFO if reason in ("bye", "shutdown") else logging.WARNING,
                    "robot held (x_d <- x): %s", reason)
            return True
        self.fault = f"the robot could not be held: {_describe(error)}"
        self._retry_wait = HOLD_RETRY_S[0] if reason != "retry" else min(2 * self._retry_wait, HOLD_RETRY_S[1])
        self._retry_at = time.monotonic() + self._retry_wait
        log.critical("ROBOT NOT HELD (%s): %s; retrying every <= %g s, commands refused until a reset succeeds",
                     reason, self.fault, HOLD_RETRY_S[1])
        return False

    def _read_state(self):
        try:
            return self.backend.state()
        except Exception as exc:
            log.error("robot backend state() failed: %s", _describe(exc))
            return None

    def watchdog(self, now: float) -> float:
        """One watchdog tick: hold when the deadline passed, retry a failed hold; seconds until the
        next deadline (inf: none)."""
        if self.armed:
            remaining = self.last_command + self.watchdog_s - now
            if remaining > 0:
                return remaining
            self.hold("watchdog")
        if self.fault is not None and now >= self._retry_at:
            self.hold("retry")
        return self._retry_at - now if self.fault is not None else math.inf

    def status(self) -> dict:
        """The ``pong`` fields."""
        out = {"armed": self.armed, "episode_active": self.episode_active}
        if self.fault is not None:
            out["robot_error"] = self.fault
        return to_jsonable(out)
