"""The robot behind the bridge: the :class:`RobotBackend` interface a controller implements.

The transport (:class:`vcskill.bridge.server.BridgeServer`) owns the socket, framing, access
control, the watchdog and the safety rules; a backend only runs the robot's episodes. The MuJoCo
simulator is one backend (:class:`vcskill.bridge.sim.SimBackend`); a real controller is another,
most simply an :class:`~vcskill.bridge.impedance.ImpedanceRobot` wrapped in
:class:`~vcskill.bridge.impedance.ImpedanceBackend`.
``docs/protocol.md`` ("Connecting your controller") is the contract in prose.

All numbers are SI (m, rad, N, N·m, N/m, N·m/rad), in the task's DOF order: (x, y, w), or for a 6-DOF
robot (``TaskConfig.dofs = "spatial"``) (x, y, z, r_x, r_y, r_z). The transport calls a
backend from one thread at a time (under its lock), so a backend needs no locking of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from vcskill.task import TaskConfig


@dataclass(frozen=True)
class RobotState:
    """What the robot senses now: pose x, reference x_d, stiffness K and wrench f, each (n,) SI (n DOFs)."""

    pose: np.ndarray
    reference: np.ndarray
    stiffness: np.ndarray
    wrench: np.ndarray

    def as_dict(self) -> dict:
        return {"pose": self.pose.tolist(), "reference": self.reference.tolist(),
                "stiffness": self.stiffness.tolist(), "wrench": self.wrench.tolist()}


@runtime_checkable
class RobotBackend(Protocol):
    """A robot the bridge can drive.

    ``task`` and ``on_overload`` are announced in every hello (the learner normalizes with the
    task's limits). ``reset`` and ``step`` return what the wire carries (§4.2, §4.3): the
    observation of eq. (8) (4n + 1 numbers: 13 planar, 25 spatial), the reward of eq. (10)–(11)
    and an ``info`` dict with at least ``success``, ``overload``, ``lppr_active`` and ``clipped``.

    Any method may raise: the transport catches every exception, logs it, holds the robot by
    the path that remains and answers ``robot_error`` (docs/protocol.md "What a backend may
    raise"). ``hold`` is the one that matters most: it must be safe to call at any time and
    more than once.
    """

    task: TaskConfig
    on_overload: str
    name: str
    """Informative, sent as the hello's ``server``."""

    def reset(self, seed: int | None, options: dict) -> tuple[np.ndarray, dict]:
        """Move to a start pose with zero force and arm; (obs (4n + 1,), info). ``options`` has only
        the validated keys ``angle_deg``, ``offset_mm`` and ``fresh`` (spatial: also ``direction_deg``,
        ``offset_z_mm``, ``yaw_deg``); raise ``ValueError`` for a
        start the robot refuses (the learner gets ``bad_options``)."""
        ...

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Command x_d ← x_d + action[:n] and K ← action[n:] (already clipped to the task's
        limits), wait until the motion settles, sense; (obs, reward, terminated, truncated, info)."""
        ...

    def hold(self) -> None:
        """x_d ← x: the reference onto the measured pose, so the spring force drops to zero."""
        ...

    def state(self) -> RobotState:
        """The robot's state now (read by the transport to record holds)."""
        ...

    def close(self) -> None:
        """Release the robot (the server stops)."""
        ...


def check_backend(backend) -> None:
    """TypeError unless ``backend`` has the members of :class:`RobotBackend`."""
    missing = [name for name in ("task", "on_overload", "name", "reset", "step", "hold", "state", "close")
               if not hasattr(backend, name)]
    if missing:
        raise TypeError(f"{type(backend).__name__} is not a RobotBackend: it lacks {', '.join(missing)}")
    if not isinstance(backend.task, TaskConfig):
        raise TypeError(f"{type(backend).__name__}.task must be a vcskill.task.TaskConfig")
