"""The planar compliant robot: the DOF-generic stiffness controller (sim/stiffness.py) on the planar cell.

The controller realises the stiffness law of §II.B (f = K (x_d − x), quasi-static): see
:class:`~vcskill.sim.stiffness.StiffnessRobotN`, whose settle loop serves the 3D robot too. This class
adds the planar cell's geometry: the hole's lateral offset and angle and the tip's position in the plane.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from vcskill.sim.model import PhysicsConfig, build_model, physics_for
from vcskill.sim.stiffness import SettleResult, StiffnessRobotN
from vcskill.task import TaskConfig

__all__ = ["SettleResult", "StiffnessRobot"]


class StiffnessRobot(StiffnessRobotN):
    """The planar MuJoCo cell plus the stiffness controller (3 DOFs x, y, w). Holds x_d, K and the sim state."""

    def __init__(self, task: TaskConfig, physics: PhysicsConfig | None = None):
        self.task = task
        physics = physics or physics_for(task)
        p = physics
        # the inertial frame sits on the hinge (model.py), so peg_inertia is the inertia about the hinge axis
        super().__init__(build_model(task, physics), physics,
                         mass=np.array([p.peg_mass, p.peg_mass, float(p.peg_inertia)]),
                         min_damping=np.array([p.min_damping_linear, p.min_damping_linear, p.min_damping_angular]),
                         speed_tol=np.array([p.settle_speed_linear, p.settle_speed_linear, p.settle_speed_angular]),
                         n_linear=2)
        self._hole_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "hole")
        self._peg_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "peg")

    def __setstate__(self, state: dict) -> None:
        # a robot pickled before the stiffness error existed realizes the commanded K; one pickled before
        # the controller was DOF-generic has no n
        self.__dict__.update(state)
        if "stiffness_error" not in state:
            self.stiffness_error = np.zeros(3)
            self.realized_stiffness = self.stiffness.copy()
        self.__dict__.setdefault("n", 3)
        self.__dict__.setdefault("_n_linear", 2)

    # --- the planar cell ------------------------------------------------------
    @property
    def tip_position(self) -> np.ndarray:
        """World position (x, y) of the centre of the peg's bottom face [m]."""
        return self.data.xpos[self._peg_body, :2].copy()

    @property
    def hole_offset(self) -> float:
        return float(self.model.body_pos[self._hole_body, 0])

    def set_hole_offset(self, offset: float) -> None:
        """Shift the hole laterally: the robot's unobserved position error (§IV.A)."""
        self.model.body_pos[self._hole_body, 0] = offset
        mujoco.mj_forward(self.model, self.data)

    @property
    def hole_angle(self) -> float:
        """Rotation of the hole about the out-of-plane axis through its mouth's centre [rad] (CCW +)."""
        return self.__dict__.get("_hole_angle", 0.0)

    def set_hole_angle(self, angle: float) -> None:
        """Rotate the hole about its mouth's centre: the hole-axis misalignment (TaskConfig.hole_axis_deg)."""
        self._hole_angle = float(angle)
        self.model.body_quat[self._hole_body] = [np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)]
        mujoco.mj_forward(self.model, self.data)

    def to_hole_frame(self, point) -> tuple[float, float]:
        """A world point (x, y) in the hole's frame: (lateral from the hole's axis, height above its mouth
        along the axis) [m]."""
        dx, dy = float(point[0]) - float(self.model.body_pos[self._hole_body, 0]), float(point[1])
        angle = self.hole_angle
        if angle == 0.0:
            return dx, dy
        c, s = math.cos(angle), math.sin(angle)
        return c * dx + s * dy, -s * dx + c * dy
