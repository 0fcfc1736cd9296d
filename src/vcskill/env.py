"""PegInHoleEnv: the paper's variable-compliance insertion as a Gymnasium env.

## Description
A 23.00 mm peg held by a Cartesian stiffness controller is inserted into a 23.04 mm, 36 mm
deep slot (paper §IV.A), simulated quasi-statically in MuJoCo. Each step the agent moves the
reference pose and chooses the stiffness (eq. 2); the robot settles; the spring wrench is
sensed. Registered as ``vcskill/PegInHole2D-v0``.

The same class runs the spatial task (``TaskConfig(dofs="spatial")``, issue 21): a square peg 23.00 in a
23.04 mm square hole (``vcskill/PegInHole3D-v0``) or a round one, ⌀ 23.00 in ⌀ 23.04 mm
(``vcskill/RoundPegInHole3D-v0``), on six DOFs (x, y, z, r_x, r_y, r_z; y vertical, sim/model3d.py).
Every space below has one entry per DOF of the task (docs/task.md, "3D").

## Action Space
``[Δx_d, Δy_d, Δw_d, k_x, k_y, k_w]`` (eq. 2), limited by eq. (3): |Δx_d|, |Δy_d| ≤ 1 mm,
|Δw_d| ≤ 2°, k ∈ [0, (4000 N/m, 4000 N/m, 200 N·m/rad)]. Normalized (default): [-1, 1]^6 with
Δ/Δ^Lmt and 2k/k^Lmt − 1. Out-of-range actions are clipped and ``info["clipped"]`` is set;
NaN/inf or a wrong shape raise ``ValueError``. Spatial: [Δx_d (6), k (6)] with the translations'
limits on x, y, z and the rotation's on r_x, r_y, r_z, [-1, 1]^12.

## Observation Space
13 numbers (eq. 8): e = x_d − x (3), f = K e (3), Δf (3), Δx (3), ξ = depth/H (1).
Normalized (default): e by f^Lmt/k^Lmt, f and Δf by f^Lmt, Δx by Δx^Lmt, ξ as is. Optionally, for
the learner only: the measured tilt w (``observe_tilt``) and the measured lateral tip position
against the nominal hole axis (``observe_position``), in that order (``task.extra_obs_index``).
Spatial: the same blocks over six DOFs, 25 numbers, and with ``observe_tilt`` the measured tilt about x
and about z (two more; ``observe_position`` is planar only). The appended entries are computed from the
step's ``info["pose"]`` and ``info["tip_position"]`` by :func:`learner_observation`, which the robot
bridge's client runs on the reply's ``info`` (the wire carries the state only).

## Rewards
Eq. (10) with (w_dis, w_f, w_stf) = (1, 1, 0.1) plus r_end of eq. (11); the terms are in
``info["reward_terms"]``.

## Starting State
Tilt e_w ~ U(−3°, 3°) (``options={"angle_deg": a}`` fixes it), an unobserved lateral hole offset
~ U(−0.5, 0.5) mm (``"offset_mm"``), the peg's lowest point ``start_gap_mm`` above the mouth,
the reference on the pose (zero force). A fresh start also draws the cell's per-episode quantities
(sensor bias, stiffness error, hole-axis angle, the fields of ``TaskConfig.randomize``); the reset's
``info["cell"]`` reports them with the offset (docs/task.md, "The cell"). After an overload in
``on_overload="recover"`` mode, the next reset starts from the LPPR-recovered state instead (§II.C);
in "restart" mode it starts fresh. Spatial: a tilt θ ~ U(−3°, 3°) about a horizontal axis in a uniformly
random direction (``"direction_deg"``), offsets in x and z (``"offset_mm"``, ``"offset_z_mm"``), and for
the square peg a yaw ~ U(−0.5°, 0.5°) (``"yaw_deg"``, TaskConfig.yaw_range_deg).

## Episode End
Terminated: ξ > 0.98 (success, +1); any |f_i| > f^Lmt_i (overload, −1; in "continue" mode an
overload is not terminal and gets no r_end, as eq. (11) adds r_end in terminal states only); the
tip leaves the allowable workspace (−1, ``info["out_of_workspace"]``). Truncated: T = 100 steps,
or a simulation error (``info["sim_error"]``).

## LPPR events
Every LPPR event (wrench before, ε, wrench after) is reported in ``info["lppr_event"]`` of the
reset (recovering start) or step ("continue" mode) where LPPR acted; :class:`LPPREventLog`
collects them with the wrench of the step after (Fig. 5).
"""

from __future__ import annotations

import math
from collections import deque

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from vcskill.reward import is_overload, reward_terms, terminal_reward
from vcskill.safety import StallEscape, lppr
from vcskill.sim import PhysicsConfig, StiffnessRobot, physics_for
from vcskill.task import (
    GEOMETRY_FIELDS,
    TARE_SAMPLES,
    TaskConfig,
    denormalize_action,
    normalize_action,
    normalize_obs,
)

ON_OVERLOAD_MODES = ("recover", "continue", "restart")
"""What an overload does: 'recover' ends the episode and the next reset starts from the LPPR-recovered
state (§II.C); 'continue' lets LPPR act in the next step of the same episode (eq. 19, 20); 'restart'
ends the episode and the next reset starts fresh — no LPPR (the ablation of the paper's claim that
LPPR does not interfere with learning)."""
OVERLOAD_ENDS_EPISODE = ("recover", "restart")
MAX_CACHED_CELLS = 8
"""Compiled cells (MuJoCo models of randomized geometries) an env keeps for reuse."""
MAX_LPPR_ROUNDS = 5
"""LPPR rounds at a recovering reset before giving up for a fresh start (one is the paper's; the
settled peg can redistribute the wrench among DOFs, docs/task.md)."""


class PegInHoleEnv(gym.Env):
    __doc__ = __doc__
    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        task: TaskConfig | None = None,
        *,
        normalized: bool = True,
        on_overload: str = "recover",
        render_mode: str | None = None,
        physics: PhysicsConfig | None = None,
        dtype=np.float32,
    ):
        """``dtype``: of observations and the action box; float32 suits SB3, float64 keeps a robot
        server's wire exact (no rounding of the limits or of the state)."""
        if on_overload not in ON_OVERLOAD_MODES:
            raise ValueError(f"on_overload must be one of {ON_OVERLOAD_MODES}, got {on_overload!r}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task = task or TaskConfig()
        self.normalized = normalized
        self.on_overload = on_overload
        self.render_mode = render_mode
        self.robot = make_robot(self.task, physics)
        self.cell = self.task
        """The cell of the current episode: the task with its randomized fields drawn (TaskConfig.randomize)."""
        self._robots = {_geometry_key(self.task): self.robot}  # compiled cells, the latest used last
        n = self.task.n_dof
        self._bias = np.zeros(n)
        self._tare = np.zeros(n)
        """What the sensor tare took off at the last fresh start (TaskConfig.tare_sensor)."""
        self._cell_info = _cell_info(0.0 if n == 3 else [0.0, 0.0], 0.0, np.zeros(n), np.zeros(n), {})
        self.dtype = np.dtype(dtype)
        self._make_spaces()
        self._steps = 0
        self._prev_pose = np.zeros(n)
        self._prev_wrench = np.zeros(n)
        self._last_wrench = np.zeros(n)
        self._pending_overload = False  # the last step overloaded: LPPR acts next
        self._recoveries_in_a_row = 0
        self._escape = StallEscape.for_task(self.task)
        self._last_info: dict = {}

    def _make_spaces(self) -> None:
        self.action_space, self.observation_space = make_spaces(self.task, self.normalized, self.dtype)

    # --- action conversion ------------------------------------------------------
    def encode_action(self, physical_action: np.ndarray) -> np.ndarray:
        """A physical action (2n,) in this env's action space (normalized or not)."""
        physical_action = np.asarray(physical_action, dtype=float)
        return (normalize_action(physical_action, self.task) if self.normalized else physical_action).astype(
            self.dtype
        )

    def decode_action(self, action) -> tuple[np.ndarray, bool]:
        """Validate and clip an action of this env's space; return (physical action (2n,), clipped?)."""
        return decode_action(action, self.task, self.normalized, self.action_space)

    # --- geometry of the state ------------------------------------------------------
    def _tip_in_hole(self):
        """(lateral offset of the tip from the hole axis [m], height of the tip above the mouth [m]), in
        the hole's frame: along its true axis when the hole is misaligned (TaskConfig.hole_axis_deg).
        Planar: the lateral offset is a float; spatial: an array (x, z)."""
        return self.robot.to_hole_frame(self.robot.tip_position)

    def _depth_fraction(self) -> float:
        """ξ: insertion depth / H, counted only while the tip is inside the hole (eq. 8): laterally between
        the walls (square: both lateral coordinates; round: the distance from the axis), below the mouth."""
        lateral, height = self._tip_in_hole()
        return depth_fraction(self.task, lateral, height, self.cell.hole_width_mm)

    def _out_of_workspace(self) -> bool:
        """The tip farther than workspace_lateral_mm from the hole's axis (spatial: in distance) or
        workspace_above_mm above the mouth, or any rotational DOF beyond workspace_angle_deg."""
        lateral, height = self._tip_in_hole()
        return out_of_workspace(self.task, lateral, height, self.robot.pose)

    def _sense(self, wrench: np.ndarray) -> np.ndarray:
        """What the force/torque sensor reads: the spring's true wrench, plus the episode's bias and noise."""
        if self.task.sensor_bias_N > 0:
            wrench = wrench + self._bias
        if self.task.tare_sensor:
            wrench = wrench - self._tare
        if self.cell.force_noise_N <= 0:
            return wrench
        sigma = self.cell.force_noise_N * self.task.wrench_scale
        return wrench + self.np_random.normal(0.0, sigma)

    @property
    def sensor_bias(self) -> np.ndarray:
        """The episode's force/torque sensor bias per DOF [N or N·m] (TaskConfig.sensor_bias_N; zeros without)."""
        return self._bias.copy()

    def _observation(self, wrench: np.ndarray) -> np.ndarray:
        """The state of eq. (8) in physical units: e, f, Δf, Δx per DOF and ξ (13 planar, 25 spatial)."""
        pose = self.robot.pose
        e = self.robot.reference - pose
        return np.concatenate([e, wrench, wrench - self._prev_wrench, pose - self._prev_pose, [self._depth_fraction()]])

    def _emit(self, obs_physical: np.ndarray, info: dict) -> np.ndarray:
        """What the learner sees: the state (8), normalized or not, with the inputs it appends
        (:func:`learner_observation`, which the robot bridge's client runs on the reply's ``info``)."""
        return learner_observation(obs_physical, info, self.task, self.normalized).astype(self.dtype)

    # --- reset ------------------------------------------------------------------
    def _fresh_start(self, options: dict) -> dict:
        if self.task.dofs == "spatial":
            return self._fresh_start_spatial(options)
        t = self.task
        spatial = [name for name in self.SPATIAL_OPTIONS if name in options]
        if spatial:
            raise ValueError(f"reset options {spatial} need a spatial task (TaskConfig.dofs = 'spatial')")
        if "angle_deg" in options:
            angle_deg = float(options["angle_deg"])
        else:
            angle_deg = self.np_random.uniform(-t.train_angle_range_deg, t.train_angle_range_deg)
        if "offset_mm" in options:
            offset_mm = float(options["offset_mm"])
        else:
            offset_mm = self.np_random.uniform(-t.hole_offset_range_mm, t.hole_offset_range_mm)
        if not (math.isfinite(angle_deg) and abs(angle_deg) < t.workspace_angle_deg):
            raise ValueError(f"angle_deg must be finite and inside ±{t.workspace_angle_deg}°, got {angle_deg}")
        if not (math.isfinite(offset_mm) and abs(offset_mm) < t.workspace_lateral_mm):
            raise ValueError(f"offset_mm must be finite and inside ±{t.workspace_lateral_mm} mm, got {offset_mm}")
        hole_angle = self._draw_cell(offset_mm)
        t = self.cell
        w = math.radians(angle_deg)
        self.robot.set_hole_offset(offset_mm * 1e-3)
        tip_y = start_height(t, w) + t.start_gap_mm * 1e-3
        if hole_angle != 0.0:
            # the misaligned table's top rises by up to this under the peg: keep the start gap above it
            tip_y += (0.5 * max(t.peg_width_mm, t.hole_width_mm) + abs(offset_mm)) * 1e-3 * math.tan(abs(hole_angle))
        # qpos is the tip only without a compliance-centre offset c: the hinge sits c above the tip,
        # so the tip is at q + (c sin w, c (1 − cos w))
        c = t.compliance_center_mm * 1e-3
        self.robot.place(np.array([-c * math.sin(w), tip_y - c * (1 - math.cos(w)), w]), 0.5 * t.stiffness_limit)
        if t.start_reference == "axis":
            self.robot.set_reference(np.array([self.robot.reference[0], self.robot.reference[1], 0.0]))
        self._recoveries_in_a_row = 0
        return {"start": "fresh", "angle_deg": angle_deg, "offset_mm": offset_mm}

    SPATIAL_OPTIONS = ("direction_deg", "offset_z_mm", "yaw_deg")
    """Reset options of a spatial task besides angle_deg and offset_mm (the x offset)."""

    def _fresh_start_spatial(self, options: dict) -> dict:
        """A fresh 3D start (docs/task.md, "3D"): a tilt of signed magnitude θ ~ U(−a, a) about the horizontal
        axis e × ŷ, e at ``direction_deg`` φ ~ U(0°, 180°) from +x toward +z (with the sign of θ: a uniformly
        random direction); the hole offset (x, z), each ~ U(−r, r); for the square peg a yaw ψ ~ U(−y, y)
        about the peg's axis (R = R_tilt R_y(ψ)); the peg's lowest point ``start_gap_mm`` above the mouth, the
        tip above the nominal axis, the reference on the pose. Options fix each: angle_deg, direction_deg,
        offset_mm (x), offset_z_mm, yaw_deg."""
        t = self.task
        start = draw_spatial_start(t, options, self.np_random)
        offset = [start["offset_mm"], start["offset_z_mm"]]
        self._draw_cell(offset)
        t = self.cell
        angles = spatial_start_angles(start)
        self.robot.set_hole_offset(np.array(offset) * 1e-3)
        tip = np.array([0.0, spatial_start_height(t, angles), 0.0])
        self.robot.place(self.robot.pose_for_tip(tip, angles), 0.5 * t.stiffness_limit)
        if t.start_reference == "axis":
            reference = self.robot.reference.copy()
            reference[t.rotational] = 0.0
            self.robot.set_reference(reference)
        self._recoveries_in_a_row = 0
        return {"start": "fresh", **start}

    def _draw_cell(self, offset_mm) -> float:
        """Draw this episode's cell (TaskConfig.randomize, hole axis, stiffness error, sensor bias) from
        np_random, in that order, each only when configured (a task without them draws nothing), apply
        it to the robot and return the hole's angle [rad]."""
        t = self.task
        drawn = {name: float(self.np_random.uniform(*t.randomize[name])) for name in sorted(t.randomize)}
        angle_deg = float(self.np_random.uniform(-t.hole_axis_deg, t.hole_axis_deg)) if t.hole_axis_deg > 0 else 0.0
        n = t.n_dof
        error = np.zeros(n)
        if t.stiffness_error > 0:
            error = self.np_random.uniform(-t.stiffness_error, t.stiffness_error, n)
        if t.sensor_bias_N > 0:
            self._bias = self.np_random.uniform(-t.sensor_bias_N, t.sensor_bias_N, n) * t.wrench_scale
        if drawn:
            self.cell = t.replace(randomize={}, **drawn)
            self._use_cell(self.cell)
            if "friction" in drawn:
                self.robot.set_friction(self.cell.friction)
        angle = math.radians(angle_deg)
        if t.hole_axis_deg > 0:
            self.robot.set_hole_angle(angle)
        if t.stiffness_error > 0:
            self.robot.set_stiffness_error(error)
        if t.tare_sensor:  # in free space, the reference on the pose: the readings are bias + noise
            noise = self.cell.force_noise_N * t.wrench_scale / math.sqrt(TARE_SAMPLES)
            self._tare = self._bias + (self.np_random.normal(0.0, noise) if self.cell.force_noise_N > 0 else 0.0)
        self._cell_info = _cell_info(offset_mm, angle_deg, self._bias, error, drawn)
        return angle

    def _use_cell(self, cell: TaskConfig) -> None:
        """Make ``self.robot`` a compiled model of ``cell``'s geometry (from the cache, else built)."""
        key = _geometry_key(cell)
        robot = self._robots.pop(key, None)
        if robot is None:
            robot = make_robot(cell, self.robot.physics)
            while len(self._robots) >= MAX_CACHED_CELLS:
                self._robots.pop(next(iter(self._robots)))
        self._robots[key] = robot
        self.robot = robot

    def __setstate__(self, state: dict) -> None:
        # an env pickled (a training checkpoint) before the cell was configurable: the nominal cell
        self.__dict__.update(state)
        if "_escape" not in state:  # pickled before the stall escape (its task has it off)
            self._escape = StallEscape.for_task(self.task)
        if "_tare" not in state:  # pickled before the sensor tare
            self._tare = np.zeros(len(self._bias)) if "_bias" in state else np.zeros(3)
        if "cell" not in state:
            self.cell = self.task
            self._robots = {_geometry_key(self.task): self.robot}
            self._bias = np.zeros(3)
            self._cell_info = _cell_info(self.robot.hole_offset * 1e3, 0.0, np.zeros(3), np.zeros(3), {})

    def _recover(self) -> dict:
        """LPPR from the overloaded state (eq. 5, 7) with unchanged stiffness; settle; start there."""
        before = self._last_wrench.copy()
        wrench = before
        rounds = 0
        epsilon = np.ones(self.task.n_dof)
        sim_error = None
        while rounds < MAX_LPPR_ROUNDS and is_overload(wrench, self.task).any():
            reference, epsilon, _ = lppr(self.robot.reference, self.robot.pose, wrench, self.task.force_limit)
            result = self.robot.step(reference, self.robot.stiffness)
            wrench = result.wrench
            rounds += 1
            sim_error = self._sim_error(result)
            if sim_error:
                break
        event = {
            "before": before.tolist(),
            "epsilon": epsilon.tolist(),
            "after": wrench.tolist(),
            "rounds": rounds,
            "inside_after_one": rounds == 1 and not bool(is_overload(wrench, self.task).any()),
            "next": None,
        }
        self._recoveries_in_a_row += 1
        self._last_wrench = wrench
        return {"start": "recovered", "lppr_event": event,
                "sim_error": None if sim_error is None else f"during LPPR recovery: {sim_error}"}

    @property
    def recovery_pending(self) -> bool:
        """The last episode ended in an overload and a plain ``reset()`` will perform the LPPR recovery."""
        return (self._pending_overload and self.on_overload == "recover"
                and self._recoveries_in_a_row < self.task.max_recoveries_in_a_row)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        fixed_start = (any(name in options for name in ("angle_deg", "offset_mm", *self.SPATIAL_OPTIONS))
                       or options.get("fresh", False))
        start_info: dict = {}
        if self.recovery_pending and not fixed_start and seed is None:
            start_info = self._recover()
            if start_info.get("sim_error") or is_overload(self._last_wrench, self.task).any():
                # the recovery failed: a fresh start, which still reports the LPPR event
                start_info = self._fresh_start(options) | {"lppr_event": start_info["lppr_event"],
                                                           "recovery_failed": True}
        else:
            start_info = self._fresh_start(options)
        self._pending_overload = False
        self._steps = 0
        self._escape.reset()
        wrench = self._sense(self.robot.sensed_wrench())
        self._prev_pose = self.robot.pose
        self._prev_wrench = wrench
        self._last_wrench = wrench
        obs = self._observation(wrench)
        info = self._info(obs, wrench, peak=np.abs(wrench), clipped=False) | start_info
        info["cell"] = {k: list(v) if isinstance(v, list) else v for k, v in self._cell_info.items()}
        self._last_info = info
        return self._emit(obs, info), info

    # --- step -------------------------------------------------------------------
    def step(self, action):
        physical, clipped = self.decode_action(action)
        t = self.task
        escape_active = self._escape.acting()
        if escape_active:  # the stall escape acts in place of the learner (TaskConfig.stall_escape_after)
            physical = self._escape.physical_action(self.robot.reference, self.robot.pose)
        lppr_active = False
        event = None
        reference = self.robot.reference
        if self._pending_overload:
            # "continue" mode: LPPR acts in this step, u = [a, ε] (eq. 19, 20)
            reference, epsilon, lppr_active = lppr(reference, self.robot.pose, self._last_wrench, t.force_limit)
            event = {"before": self._last_wrench.tolist(), "epsilon": epsilon.tolist(), "after": None,
                     "rounds": 1, "inside_after_one": None, "next": None}
        self._pending_overload = False
        self._prev_pose = self.robot.pose
        self._prev_wrench = self._last_wrench
        n = t.n_dof
        result = self.robot.step(reference + physical[:n], physical[n:])
        self._steps += 1

        sim_error = self._sim_error(result)
        if sim_error:
            self.robot.place(self._prev_pose, self.robot.stiffness)
        wrench = self._sense(self.robot.sensed_wrench())
        self._last_wrench = wrench
        obs = self._observation(wrench)

        if event is not None:
            event["after"] = wrench.tolist()
            event["inside_after_one"] = not bool(is_overload(wrench, t).any())

        overload = bool(is_overload(wrench, t).any()) and sim_error is None
        self._escape.observe_observation(obs, t, lppr_active, overload)
        success = obs[t.xi_index] > t.success_depth_fraction and not overload
        out = self._out_of_workspace() and sim_error is None
        terms = reward_terms(obs[t.dy_index], wrench, physical[n:], t)  # eq. (10)
        overload_ends = overload and self.on_overload in OVERLOAD_ENDS_EPISODE
        terms["end"] = terminal_reward(success, overload_ends, out)  # eq. (11): r_end in terminal states

        reward = float(sum(terms.values()))

        terminated = bool(success or out or overload_ends)
        truncated = bool(not terminated and (self._steps >= t.max_steps or sim_error is not None))
        if overload:
            self._pending_overload = True
        if success or truncated or out or sim_error:
            self._recoveries_in_a_row = 0
            self._pending_overload = self._pending_overload and not (success or out or sim_error)
        info = self._info(obs, wrench, peak=result.peak_wrench, clipped=clipped)
        if event is not None:
            info["lppr_event"] = event
        info.update(
            success=bool(success), overload=overload, out_of_workspace=bool(out), lppr_active=lppr_active,
            stall_escape=escape_active,
            reward_terms=terms, sim_error=sim_error, settled=result.settled, substeps=result.substeps,
            residual=result.residual, penetration_um=result.penetration * 1e6, retried=result.retried,
        )
        self._last_info = info
        return self._emit(obs, info), reward, terminated, truncated, info

    def _sim_error(self, result) -> str | None:
        """Why a settled step cannot be trusted, or None."""
        if result.diverged:
            return "the simulation diverged"
        if result.failed(self.robot.physics.settle_residual_tol):
            return f"the step did not settle (residual {result.residual:.3g} after {result.substeps} substeps)"
        return None

    def _info(self, obs: np.ndarray, wrench: np.ndarray, peak: np.ndarray, clipped: bool) -> dict:
        return {
            "success": False,
            "overload": False,
            "out_of_workspace": False,
            "lppr_active": False,
            "stall_escape": False,
            "sim_error": None,
            "clipped": clipped,
            "depth_mm": float(obs[self.task.xi_index] * self.task.hole_depth_mm),
            "pose": self.robot.pose,
            "tip_position": self.robot.tip_position,
            "reference": self.robot.reference.copy(),
            "stiffness": self.robot.stiffness.copy(),
            "wrench": np.asarray(wrench, dtype=float).copy(),
            "peak_wrench": np.asarray(peak, dtype=float).copy(),
            "hole_offset_mm": _offset_mm(self.robot.hole_offset),
            "reward_terms": {},
        }

    # --- render -----------------------------------------------------------------
    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self.task.dofs == "spatial":
            from vcskill.rendering import draw_frame3d

            return draw_frame3d(self.cell, self.robot, self._last_info)
        from vcskill.rendering import draw_frame

        return draw_frame(self.cell, self.robot, self._last_info)


def make_robot(task: TaskConfig, physics: PhysicsConfig | None = None):
    """The compliant robot on the task's cell: the planar StiffnessRobot, or StiffnessRobot3D on the square
    or round 3D cell (TaskConfig.dofs, shape); both the DOF-generic controller of sim/stiffness.py."""
    if task.dofs == "planar":
        return StiffnessRobot(task, physics)
    from vcskill.sim.model3d import Cell3D
    from vcskill.sim.robot3d import StiffnessRobot3D

    return StiffnessRobot3D(task, Cell3D(shape=task.shape), physics or physics_for(task))


def _offset_mm(offset):
    """The hole offset [m] in mm for ``info``: a float (planar) or a list (x, z) (spatial)."""
    if np.ndim(offset) == 0:
        return offset * 1e3
    return [float(v) * 1e3 for v in offset]


def _geometry_key(task: TaskConfig) -> tuple:
    return tuple(getattr(task, name) for name in GEOMETRY_FIELDS)


def _cell_info(offset_mm, hole_axis_deg: float, bias: np.ndarray, error: np.ndarray, drawn: dict) -> dict:
    """The per-episode quantities of a fresh start (reset ``info["cell"]``): the hidden hole offset [mm]
    (spatial: [x, z]) and angle [deg], the sensor bias per DOF [N or N·m], the stiffness error ε and each
    randomized field."""
    offset = float(offset_mm) if np.ndim(offset_mm) == 0 else [float(v) for v in offset_mm]
    return {"offset_mm": offset, "hole_axis_deg": float(hole_axis_deg),
            "sensor_bias": [float(b) for b in bias], "stiffness_error": [float(e) for e in error], **drawn}


# --- the env's spaces and action conversion, public for envs that get the task elsewhere (the robot bridge)
def make_spaces(task: TaskConfig, normalized: bool, dtype) -> tuple[spaces.Box, spaces.Box]:
    """(action space, observation space): the box of eq. (3) (normalized: [-1, 1]^2n) and the
    unbounded state of eq. (8), 4n + 1 entries (with the measured tilt and lateral position appended
    under TaskConfig.observe_tilt and observe_position: ``task.obs_dim`` entries)."""
    if normalized:
        action_space = spaces.Box(-1.0, 1.0, shape=(task.act_dim,), dtype=dtype)
    else:
        action_space = spaces.Box(task.action_low.astype(dtype), task.action_high.astype(dtype), dtype=dtype)
    return action_space, spaces.Box(-np.inf, np.inf, shape=(task.obs_dim,), dtype=dtype)


def measured_tilt(task: TaskConfig, pose):
    """The peg's tilt from forward kinematics of ``pose`` [rad], one number per ``TaskConfig.tilt_dofs``:
    planar the hinge angle w; spatial the tilt about x and about z, the horizontal rotation vector that
    turns the vertical onto the peg's axis (``sim.robot3d.tilt_vector``: D4 maps it exactly)."""
    if task.dofs == "planar":
        return pose[2]
    from vcskill.sim.robot3d import tilt_vector

    return tilt_vector(pose[3:])


LEARNER_INPUT_SOURCES = {"observe_tilt": "pose", "observe_position": "tip_position"}
"""The ``info`` entry each of the learner's inputs beyond (8) is computed from (:func:`learner_observation`):
the pose (per DOF) and the tip's position (its translational DOFs)."""


def learner_observation(obs_physical: np.ndarray, info: dict, task: TaskConfig, normalized: bool) -> np.ndarray:
    """The learner's observation (float64): the state (8) ``obs_physical``, normalized when ``normalized``,
    then the inputs ``task.extra_obs`` appends, read off the step's ``info`` — the measured tilt
    (``observe_tilt``) from ``info["pose"]`` (:func:`measured_tilt`) and the measured lateral tip position
    against the nominal hole axis x = 0 (``observe_position``) from ``info["tip_position"]``, normalized by
    ``task.tilt_scale`` and ``task.position_scale``. The one computation of both the local env and the robot
    bridge's client, which gets ``info`` over the wire (docs/protocol.md, "Learner inputs beyond (8)");
    a key the task does not need is not read."""
    obs = normalize_obs(obs_physical, task) if normalized else obs_physical
    if task.observe_tilt:
        tilt = measured_tilt(task, info[LEARNER_INPUT_SOURCES["observe_tilt"]])
        obs = np.append(obs, tilt / task.tilt_scale if normalized else tilt)
    if task.observe_position:
        x = info[LEARNER_INPUT_SOURCES["observe_position"]][0]
        obs = np.append(obs, x / task.position_scale if normalized else x)
    return obs


def decode_action(action, task: TaskConfig, normalized: bool, action_space: spaces.Box) -> tuple[np.ndarray, bool]:
    """Validate and clip an action of ``action_space`` (from :func:`make_spaces`); return
    (physical action (2n,), clipped?)."""
    dim = task.act_dim
    try:
        action = np.asarray(action, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"action must be a numeric array of shape ({dim},): {exc}") from None
    if action.shape != (dim,):
        raise ValueError(f"action must have shape ({dim},), got {action.shape}")
    bad = ~np.isfinite(action)
    if bad.any():
        raise ValueError(f"action has non-finite entries: {[task.action_names[i] for i in np.flatnonzero(bad)]}")
    low, high = action_space.low.astype(float), action_space.high.astype(float)
    clipped_action = np.clip(action, low, high)
    # float32 round-off of the bounds is not clipping
    clipped = bool(np.any(np.abs(clipped_action - action) > 1e-6 * np.maximum(1.0, np.abs(high))))
    physical = denormalize_action(clipped_action, task) if normalized else clipped_action
    # exact physical bounds of eq. (3), whatever float32 did to the box
    physical = np.clip(physical, task.action_low, task.action_high)
    return physical, clipped


# --- the geometry of a state and of a start, public for the robot backends (bridge/impedance.py) --------
def depth_fraction(task: TaskConfig, lateral, height: float, hole_width_mm: float) -> float:
    """ξ of eq. (8): depth / H while the tip is below the mouth and laterally inside the hole — planar
    |lateral| < D/2; spatial square both |x|, |z| < D/2, round √(x² + z²) < D/2 — else 0. ``lateral``: the tip
    from the hole's axis (a float planar, (x, z) spatial) [m]; ``height`` above the mouth [m]."""
    half = 0.5 * hole_width_mm * 1e-3
    if task.dofs == "planar":
        inside = abs(lateral) < half and height < 0
    elif task.shape == "square":
        inside = bool(np.all(np.abs(lateral) < half)) and height < 0
    else:
        inside = math.hypot(lateral[0], lateral[1]) < half and height < 0
    return float(min(1.0, -height / task.hole_depth)) if inside else 0.0


def out_of_workspace(task: TaskConfig, lateral, height: float, pose: np.ndarray) -> bool:
    """The allowable workspace's exit (§III.A): the tip farther than workspace_lateral_mm from the hole's axis
    (spatial: the distance in the lateral plane), higher than workspace_above_mm above the mouth, or any
    rotational DOF of ``pose`` beyond workspace_angle_deg."""
    distance = abs(lateral) if task.dofs == "planar" else math.hypot(lateral[0], lateral[1])
    return bool(
        distance > task.workspace_lateral_mm * 1e-3
        or height > task.workspace_above_mm * 1e-3
        or np.max(np.abs(pose[task.rotational])) > math.radians(task.workspace_angle_deg)
    )


def draw_spatial_start(task: TaskConfig, options: dict, rng: np.random.Generator) -> dict:
    """A spatial start's parameters (docs/task.md, "3D"), each from ``options`` or drawn from ``rng`` in this
    order: angle_deg θ ~ U(−a, a), direction_deg φ ~ U(0°, 180°), offset_mm and offset_z_mm ~ U(−r, r), and
    for the square peg yaw_deg ~ U(−y, y) (round: 0). ValueError for a start outside the workspace."""

    def option(name, low, high):
        value = float(options[name]) if name in options else float(rng.uniform(low, high))
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
        return value

    a, r = task.train_angle_range_deg, task.hole_offset_range_mm
    angle_deg = option("angle_deg", -a, a)
    direction_deg = option("direction_deg", 0.0, 180.0)
    offset = [option("offset_mm", -r, r), option("offset_z_mm", -r, r)]
    yaw_deg = option("yaw_deg", -task.yaw_range_deg, task.yaw_range_deg) if task.shape == "square" else 0.0
    if abs(angle_deg) >= task.workspace_angle_deg or abs(yaw_deg) >= task.workspace_angle_deg:
        raise ValueError(f"angle_deg and yaw_deg must be inside ±{task.workspace_angle_deg}°, "
                         f"got {angle_deg}, {yaw_deg}")
    if math.hypot(*offset) >= task.workspace_lateral_mm:
        raise ValueError(f"the offset (offset_mm, offset_z_mm) must be inside {task.workspace_lateral_mm} mm, "
                         f"got {offset}")
    if task.shape == "round" and options.get("yaw_deg", 0.0) != 0.0:
        raise ValueError("yaw_deg: the round peg has no yaw error (its cell is symmetric about the axis)")
    return {"angle_deg": angle_deg, "offset_mm": offset[0], "direction_deg": direction_deg,
            "offset_z_mm": offset[1], "yaw_deg": yaw_deg}


def spatial_start_angles(start: dict) -> np.ndarray:
    """The hinge angles (3,) of a spatial start: the tilt θ about e × ŷ (e at φ), after the yaw ψ about the peg's
    axis, R = R_tilt R_y(ψ)."""
    from vcskill.sim.probes3d import tilt_angles
    from vcskill.sim.robot3d import angles_from_matrix, rotation_matrix

    R = rotation_matrix(tilt_angles(math.radians(start["angle_deg"]), math.radians(start["direction_deg"])))
    return angles_from_matrix(R @ rotation_matrix([0.0, math.radians(start["yaw_deg"]), 0.0]))


def spatial_start_height(task: TaskConfig, angles: np.ndarray) -> float:
    """Tip height [m] at which the lowest point of the filleted 3D peg (its analytic support,
    probes3d.peg_support) is ``start_gap_mm`` above the mouth, at hinge angles ``angles``."""
    from vcskill.sim.probes3d import peg_support

    return peg_support(task, task.shape, np.zeros(3), angles, np.array([0.0, -1.0, 0.0])) + task.start_gap_mm * 1e-3


def start_height(task: TaskConfig, w: float) -> float:
    """Tip height at which the peg's lowest point (a fillet) touches y = 0 at tilt ``w`` [m]."""
    r, half = task.fillet_mm * 1e-3, 0.5 * task.peg_width_mm * 1e-3
    c, s = math.cos(w), math.sin(w)
    # fillet centres at (±(d/2 − r), r) in the peg frame; lowest point is r below the lower one
    centre_heights = [sign * (half - r) * s + r * c for sign in (-1.0, 1.0)]
    return r - min(centre_heights)


class LPPREventLog(gym.Wrapper):
    """Records every LPPR event the env reports, with the wrench after the step that follows (Fig. 5).

    ``events``: dicts with ``before``, ``epsilon``, ``after`` (wrench lists), ``rounds``,
    ``inside_after_one`` and ``next`` (the wrench after the next learner step; None when the
    recovery failed and a fresh start followed, or the episode ended first).
    """

    def __init__(self, env: gym.Env, maxlen: int = 100_000):
        super().__init__(env)
        self.events: deque[dict] = deque(maxlen=maxlen)
        self._waiting: dict | None = None  # the latest event, until the next step's wrench is known

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._waiting = None
        event = info.get("lppr_event")
        if event is not None:
            self.events.append(event)
            if not info.get("recovery_failed"):
                self._waiting = event
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        event = info.get("lppr_event")
        if event is not None:
            self.events.append(event)
            self._waiting = event
        elif self._waiting is not None:
            self._waiting["next"] = np.asarray(info["wrench"], dtype=float).tolist()
            self._waiting = None
        return obs, reward, terminated, truncated, info
