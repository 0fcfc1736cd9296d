"""ImpedanceBackend: the task's episodes on top of a bare impedance-controlled robot.

A controller integrator implements only :class:`ImpedanceRobot` — read the state and wrench,
command a reference and a stiffness, hold, move to a start — and :class:`ImpedanceBackend` turns
it into a :class:`~vcskill.bridge.backend.RobotBackend`: the observation of eq. (8), the reward
of eq. (10)–(11), overload and LPPR (eq. 4–7, both ``on_overload`` modes), the allowable
workspace and the episode's end, as docs/protocol.md §2 and §5 specify them — the same pure
functions (:mod:`vcskill.reward`, :mod:`vcskill.safety`) the simulated env uses.

The robot's pose is the compliance centre, the peg tip (§2), in the task frame whose origin is
the nominal centre of the hole's mouth; the robot cannot move the hole, so the reset option
``offset_mm`` is validated and ignored. Likewise a real cell has its own sensor bias, stiffness
error and hole misalignment: the TaskConfig fields that simulate them (:data:`SIMULATED_CELL_FIELDS`)
must be off, and so must the simulator's sensor tare (a real robot zeroes its own sensor). The learner's
inputs beyond (8) (``observe_tilt``, ``observe_position``) are the learner's: the observation sent is (8),
and ``info`` carries the ``pose`` and the ``tip_position`` (the pose's position: the pose is the tip's)
the learner computes them from (docs/protocol.md, "Learner inputs beyond (8)").

Six DOFs (``TaskConfig.dofs = "spatial"``, issue 21): the same over (x, y, z, r_x, r_y, r_z) — y vertical,
the rotation the intrinsic X-Y-Z hinge angles of docs/task.md, "3D" — with the spatial starts (a tilt in a
direction, the square peg's yaw; the offsets validated and ignored), ξ laterally inside the square or round
hole and the workspace bound in the lateral plane: the pure functions of :mod:`vcskill.env`.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from vcskill.bridge.backend import RobotState
from vcskill.env import (
    MAX_LPPR_ROUNDS,
    ON_OVERLOAD_MODES,
    OVERLOAD_ENDS_EPISODE,
    depth_fraction,
    draw_spatial_start,
    out_of_workspace,
    spatial_start_angles,
    spatial_start_height,
    start_height,
)
from vcskill.reward import is_overload, reward_terms, terminal_reward
from vcskill.safety import StallEscape, lppr
from vcskill.task import ConfigError, TaskConfig

SIMULATED_CELL_FIELDS = ("sensor_bias_N", "stiffness_error", "hole_axis_deg", "randomize")
"""TaskConfig fields that make the simulator's cell imperfect; a real robot's imperfections are real."""


def check_real_robot_task(task: TaskConfig) -> None:
    """ConfigError naming the first field a real robot's task must leave off (see the module docstring)."""
    for name in SIMULATED_CELL_FIELDS:
        if getattr(task, name):
            raise ConfigError(name, "simulates an imperfect cell; a real robot has its own — set it to "
                              "0 (or empty) for an ImpedanceBackend")
    if task.compliance_center_mm:
        raise ConfigError("compliance_center_mm", "an ImpedanceBackend's pose is the peg tip's (its compliance "
                          "centre): set the robot's compliance centre at the tip and this field to 0")
    if task.tare_sensor:
        raise ConfigError("tare_sensor", "the simulator's tare; a real robot zeroes its force/torque sensor itself "
                          "(its driver's bias command, in free space before each episode): set it false")


@runtime_checkable
class ImpedanceRobot(Protocol):
    """A Cartesian impedance controller at the peg tip (f = K (x_d − x)), SI units, DOF (x, y, w) — or
    (x, y, z, r_x, r_y, r_z) for a spatial task."""

    def read_state(self) -> RobotState:
        """Pose x, reference x_d, stiffness K and the sensed wrench f now."""
        ...

    def command(self, reference: np.ndarray, stiffness: np.ndarray) -> None:
        """Set x_d and K, and return once the motion has settled."""
        ...

    def hold(self) -> None:
        """x_d ← x (the spring force drops to zero); must be safe to call at any time."""
        ...

    def move_to_start(self, pose: np.ndarray, stiffness: np.ndarray) -> None:
        """Move the peg to ``pose`` with the reference on it (zero force) and stiffness K."""
        ...

    def close(self) -> None:
        ...


class ImpedanceBackend:
    """A :class:`~vcskill.bridge.backend.RobotBackend` over an :class:`ImpedanceRobot`."""

    def __init__(self, robot: ImpedanceRobot, task: TaskConfig | None = None, *, on_overload: str = "recover",
                 name: str | None = None):
        if on_overload not in ON_OVERLOAD_MODES:
            raise ValueError(f"on_overload must be one of {ON_OVERLOAD_MODES}, got {on_overload!r}")
        self.robot = robot
        self.task = task if task is not None else TaskConfig()
        check_real_robot_task(self.task)
        self.on_overload = on_overload
        self.name = name or f"vcskill impedance backend ({type(robot).__name__})"
        self._rng = np.random.default_rng()
        self._steps = 0
        self._last: RobotState | None = None  # the state after the last reset or step
        self._pending_overload = False
        self._recoveries_in_a_row = 0
        self._escape = StallEscape.for_task(self.task)

    # --- reset -------------------------------------------------------------------------------
    def reset(self, seed, options):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        fixed = (any(key in options for key in ("angle_deg", "offset_mm", "direction_deg", "offset_z_mm", "yaw_deg"))
                 or options.get("fresh", False) or seed is not None)
        recover = (self.on_overload == "recover" and self._pending_overload and not fixed
                   and self._recoveries_in_a_row < self.task.max_recoveries_in_a_row)
        start = self._recover() if recover else self._fresh_start(options)
        self._pending_overload = False
        self._steps = 0
        self._escape.reset()
        self._last = self.robot.read_state()
        obs = self._observation(self._last, self._last)
        return obs, self._info(obs, self._last) | start

    def _fresh_start(self, options: dict) -> dict:
        t = self.task
        if t.dofs == "spatial":
            start = draw_spatial_start(t, options, self._rng)  # the offsets: validated, ignored (see above)
            angles = spatial_start_angles(start)
            self.robot.move_to_start(np.concatenate([[0.0, spatial_start_height(t, angles), 0.0], angles]),
                                     0.5 * t.stiffness_limit)
            self._recoveries_in_a_row = 0
            return {"start": "fresh", **start}
        spatial = [key for key in ("direction_deg", "offset_z_mm", "yaw_deg") if key in options]
        if spatial:
            raise ValueError(f"reset options {spatial} need a spatial task (TaskConfig.dofs = 'spatial')")
        angle = float(options.get("angle_deg", self._rng.uniform(-t.train_angle_range_deg, t.train_angle_range_deg)))
        offset = float(options.get("offset_mm", 0.0))
        if not abs(angle) < t.workspace_angle_deg:
            raise ValueError(f"angle_deg must be inside ±{t.workspace_angle_deg}°, got {angle}")
        if not abs(offset) < t.workspace_lateral_mm:
            raise ValueError(f"offset_mm must be inside ±{t.workspace_lateral_mm} mm, got {offset}")
        w = math.radians(angle)
        self.robot.move_to_start(np.array([0.0, start_height(t, w) + t.start_gap_mm * 1e-3, w]),
                                 0.5 * t.stiffness_limit)
        self._recoveries_in_a_row = 0
        return {"start": "fresh", "angle_deg": angle, "offset_mm": offset}

    def _recover(self) -> dict:
        """LPPR from the overloaded state, at most MAX_LPPR_ROUNDS rounds, stiffness unchanged (§5.3)."""
        state = self.robot.read_state()
        before, epsilon, rounds = state.wrench.copy(), np.ones(self.task.n_dof), 0
        while rounds < MAX_LPPR_ROUNDS and is_overload(state.wrench, self.task).any():
            reference, epsilon, _ = lppr(state.reference, state.pose, state.wrench, self.task.force_limit)
            self.robot.command(reference, state.stiffness)
            state = self.robot.read_state()
            rounds += 1
        self._recoveries_in_a_row += 1
        event = {"before": before.tolist(), "epsilon": epsilon.tolist(), "after": state.wrench.tolist(),
                 "rounds": rounds, "inside_after_one": rounds == 1 and not is_overload(state.wrench, self.task).any(),
                 "next": None}
        return {"start": "recovered", "lppr_event": event}

    # --- step --------------------------------------------------------------------------------
    def step(self, action):
        t, before = self.task, self.robot.read_state()
        escape_active = self._escape.acting()
        if escape_active:  # the stall escape pushes in place of the learner (TaskConfig.stall_escape_after)
            action = self._escape.physical_action(before.reference, before.pose)
        reference, lppr_active = before.reference, False
        if self._pending_overload:  # "continue" mode: LPPR acts first in this step (eq. 5, 7)
            reference, _, lppr_active = lppr(reference, before.pose, self._last.wrench, t.force_limit)
        n = t.n_dof
        self.robot.command(reference + action[:n], np.asarray(action[n:], dtype=float))
        state = self.robot.read_state()
        self._steps += 1
        obs = self._observation(state, before)
        overload = bool(is_overload(state.wrench, t).any())
        self._escape.observe_observation(obs, t, lppr_active, overload)
        success = bool(obs[t.xi_index] > t.success_depth_fraction and not overload)
        out = self._out_of_workspace(state.pose)
        terms = reward_terms(obs[t.dy_index], state.wrench, action[n:], t)  # eq. (10)
        overload_ends = overload and self.on_overload in OVERLOAD_ENDS_EPISODE
        terms["end"] = terminal_reward(success, overload_ends, out)  # eq. (11)
        terminated = success or out or overload_ends
        truncated = not terminated and self._steps >= t.max_steps
        self._pending_overload = overload and not (success or out)
        if success or out or truncated:
            self._recoveries_in_a_row = 0
        self._last = state
        info = self._info(obs, state) | {"success": success, "overload": overload, "out_of_workspace": out,
                                         "lppr_active": lppr_active, "stall_escape": escape_active,
                                         "reward_terms": terms}
        return obs, float(sum(terms.values())), terminated, truncated, info

    # --- sensing -----------------------------------------------------------------------------
    def _observation(self, state: RobotState, before: RobotState) -> np.ndarray:
        """Eq. (8): e, f, Δf, Δx, ξ (ξ counted only while the tip is between the walls, below the mouth)."""
        lateral, height = self._tip(state.pose)
        depth = depth_fraction(self.task, lateral, height, self.task.hole_width_mm)
        return np.concatenate([state.reference - state.pose, state.wrench, state.wrench - before.wrench,
                               state.pose - before.pose, [depth]])

    def _tip(self, pose: np.ndarray):
        """(lateral, height) of the tip (the pose's position) against the nominal axis and mouth: lateral a
        float planar, (x, z) spatial [m]."""
        return (pose[0] if self.task.dofs == "planar" else pose[[0, 2]]), pose[1]

    def _tip_position(self, pose: np.ndarray) -> np.ndarray:
        """The tip's position in the task frame [m] (info ``tip_position``): the pose's position, (x, y)
        planar, (x, y, z) spatial — the point :meth:`_tip` measures ξ and the workspace at."""
        return np.delete(np.asarray(pose, dtype=float), self.task.rotational)

    def _out_of_workspace(self, pose: np.ndarray) -> bool:
        lateral, height = self._tip(pose)
        return out_of_workspace(self.task, lateral, height, pose)

    def _info(self, obs: np.ndarray, state: RobotState) -> dict:
        depth_mm = float(obs[self.task.xi_index] * self.task.hole_depth_mm)
        return {"success": False, "overload": False, "out_of_workspace": False, "lppr_active": False,
                "stall_escape": False, "clipped": False, "sim_error": None, "depth_mm": depth_mm,
                "pose": state.pose, "tip_position": self._tip_position(state.pose),
                "reference": state.reference, "stiffness": state.stiffness,
                "wrench": state.wrench, "reward_terms": {}}

    # --- the rest of RobotBackend --------------------------------------------------------------
    def hold(self) -> None:
        self.robot.hold()

    def state(self) -> RobotState:
        return self.robot.read_state()

    def close(self) -> None:
        self.robot.close()
