"""The compliant robot in 3D: a 6-DOF Cartesian stiffness controller on the MuJoCo peg (model3d).

Same law and settling as the planar ``StiffnessRobot`` (robot.py): both are the DOF-generic
``StiffnessRobotN`` (sim/stiffness.py) — the spring exerts f = K (x_d − x) per DOF through filtered
affine actuators, joint damping 2ζ√(K·m) + c_min, adaptive quasi-static settling with the refinement,
rescue and retry of PhysicsConfig; tests/test_model3d.py checks that ``StiffnessRobotN`` on the planar
model reproduces ``StiffnessRobot`` step for step.

Pose and wrench are in joint coordinates, DOF order ``model3d.DOFS`` = (x, y, z, r_x, r_y, r_z): the
compliance centre's position and the intrinsic X-Y-Z hinge angles; the wrench's rotational part is the
hinge torques, i.e. the moment about each (moved) hinge axis — to first order the Cartesian moment
about the compliance centre (``cartesian_moment`` converts exactly).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from vcskill.sim.model import PhysicsConfig
from vcskill.sim.model3d import _BAND_HALF, BAND_PEGS, PLANE_OFF_MARGIN, Cell3D, build_model3d, plane_pairs
from vcskill.sim.stiffness import StiffnessRobotN
from vcskill.task import TaskConfig

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION


# --- rotations (intrinsic X-Y-Z, the hinge order) ----------------------------------------------------
def rotation_matrix(angles) -> np.ndarray:
    """R = R_x(a) R_y(b) R_z(c) of hinge angles (a, b, c): the peg's orientation."""
    a, b, c = (float(v) for v in angles)
    ca, sa, cb, sb, cc, sc = math.cos(a), math.sin(a), math.cos(b), math.sin(b), math.cos(c), math.sin(c)
    Rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    Ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    Rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return Rx @ Ry @ Rz


def angles_from_matrix(R: np.ndarray) -> np.ndarray:
    """The hinge angles (a, b, c) with |b| < 90° of a rotation matrix (inverse of rotation_matrix)."""
    R = np.asarray(R, dtype=float)
    b = math.asin(max(-1.0, min(1.0, R[0, 2])))
    a = math.atan2(-R[1, 2], R[2, 2])
    c = math.atan2(-R[0, 1], R[0, 0])
    return np.array([a, b, c])


def tilt_vector(angles) -> np.ndarray:
    """The peg's measured tilt (2,) [rad] at hinge angles ``angles`` (3,): the horizontal rotation vector
    θ û = (θ_x, θ_z) of the shortest rotation that turns the vertical ŷ onto the peg's axis a = R ŷ (forward
    kinematics), θ = ∠(ŷ, a), û = ŷ × a / |ŷ × a| = (a_z, 0, −a_x) / sin θ.

    Why this and not the hinge angles (r_x, r_z) or the axis's horizontal part (a_x, a_z): it is a
    pseudovector in the lateral plane, so each D4 element G acts on it *exactly* as det(G) G — the signed
    permutation the symmetric actor applies to the (r_x, r_z) part of every rotational block — for all 8
    elements, where the hinge angles follow the quarter turns only to first order (docs/cells3d.md); its
    norm is the tilt θ exactly, and it does not depend on the yaw about the peg's own axis. To first order
    it is (r_x, r_z) (the difference is below 0.02° at 9°), and a tilt about z alone is the planar w:
    (0, w)."""
    a = rotation_matrix(angles)[:, 1]
    sine = math.hypot(a[0], a[2])
    if sine == 0.0:
        return np.zeros(2)
    theta = math.atan2(sine, a[1])
    return (theta / sine) * np.array([a[2], -a[0]])


def hinge_axes(angles) -> np.ndarray:
    """(3, 3): the world directions of the three hinge axes (columns) at ``angles``: x, R_x y, R_x R_y z."""
    a, b, _ = (float(v) for v in angles)
    Rx = rotation_matrix([a, 0.0, 0.0])
    Rxy = rotation_matrix([a, b, 0.0])
    return np.column_stack([[1.0, 0.0, 0.0], Rx[:, 1], Rxy[:, 2]])


class StiffnessRobot3D(StiffnessRobotN):
    """The 3D cell (model3d) plus the 6-DOF stiffness controller: the interface of StiffnessRobot with
    pose (6), reference (6), stiffness (6) and wrench (6) in DOF order (x, y, z, r_x, r_y, r_z)."""

    def __init__(self, task: TaskConfig, cell: Cell3D | None = None, physics: PhysicsConfig | None = None):
        physics = physics or PhysicsConfig()
        self.task = task
        self.cell = cell or Cell3D()
        m, inertia = physics.peg_mass, physics.peg_inertia
        lin, ang = physics.min_damping_linear, physics.min_damping_angular
        vl, va = physics.settle_speed_linear, physics.settle_speed_angular
        super().__init__(build_model3d(task, self.cell, physics), physics,
                         mass=np.array([m, m, m, inertia, inertia, inertia]),
                         min_damping=np.array([lin, lin, lin, ang, ang, ang]),
                         speed_tol=np.array([vl, vl, vl, va, va, va]), n_linear=3)
        self._hole_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "hole")
        self._peg_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "peg")
        self._cc = task.compliance_center_mm * 1e-3
        names = [self.model.geom(i).name for i in range(self.model.ngeom)]
        self._walls = np.array([i for i, n in enumerate(names) if n.startswith("wall_")], dtype=int)
        self._plane_pairs = plane_pairs(self.model)
        self._band = names.index("peg_bottom") if self.cell.round_peg in BAND_PEGS else -1
        self.use_planes = self.cell.shape == "round" and self._band >= 0 and len(self._plane_pairs) > 0
        """Round cell with a separate bottom band (capsule+mesh, capsule+disc): collide the band with the walls'
        planes instead of their boxes while it lies wholly below the walls' top — the same surfaces there, and
        a plane is a cheap analytic partner (docs/cells3d.md, "Planes at depth")."""
        self._wall_affinity = self.model.geom_conaffinity[self._walls].copy()
        self._plane_margin = float(self.model.geom_margin[self._band]) if self._band >= 0 else 0.0
        """A plane pair's margin while on: the band's (the planes' is 0), as MuJoCo mixes a dynamic contact's."""
        self._deep = False
        self._chunk_start = np.empty(mujoco.mj_stateSize(self.model, _STATE))
        self.plane_chunks = 0
        """Chunks simulated with the planes (a diagnostic)."""
        mm = 1e-3
        self._band_geometry = (task.peg_width_mm * mm / 2, task.fillet_mm * mm, task.edge_radius_mm * mm)

    def __setstate__(self, state: dict) -> None:
        # a round robot pickled before the explicit pairs (session 17) carries a model whose planes are dynamic
        # geoms, off: it keeps its boxes everywhere (the same surfaces; the planes only made depth cheaper)
        self.__dict__.update(state)
        if "_plane_pairs" not in state:
            if self.__dict__.get("_deep"):  # pickled with the planes on: back to the boxes
                self.model.geom_conaffinity[self._walls] = self._wall_affinity
                self.model.geom_conaffinity[state["_planes"]] = 0
            self._deep = False
            self._plane_pairs = np.zeros(0, dtype=int)
            self._plane_margin = 0.0
            self.use_planes = False

    # --- the round cell's collision modes ----------------------------------------------------------------
    DEEP_MARGIN = 0.5e-3
    """The band must be this far below the walls' top to switch to the planes [m]; a chunk after which it is
    less than half of it below is simulated again with the boxes."""

    def band_top(self) -> float:
        """Height of the highest point of the round peg's bottom band [m] (from the current kinematics; for the
        mesh band an upper bound)."""
        R, rf, _ = self._band_geometry
        uy = self.data.xmat[self._peg_body, 4]  # the vertical component of the peg's axis (xmat[1, 1])
        centre = self.data.xpos[self._peg_body, 1] + (rf + _BAND_HALF) * uy
        return float(centre + _BAND_HALF * abs(uy) + (R - rf) * math.sqrt(max(0.0, 1 - uy ** 2)) + rf)

    def _set_deep(self, deep: bool) -> None:
        if deep != self._deep:
            self.model.geom_conaffinity[self._walls] = 0 if deep else self._wall_affinity
            self.model.pair_margin[self._plane_pairs] = self._plane_margin if deep else PLANE_OFF_MARGIN
            self._deep = deep

    def _chunk(self, nstep: int) -> None:
        if not self.use_planes:
            return super()._chunk(nstep)
        wall_top = -self._band_geometry[2]
        if self.band_top() < wall_top - self.DEEP_MARGIN:
            mujoco.mj_getState(self.model, self.data, self._chunk_start, _STATE)
            self._set_deep(True)
            mujoco.mj_step(self.model, self.data, nstep=nstep)
            if self.band_top() < wall_top - 0.5 * self.DEEP_MARGIN:
                self.plane_chunks += 1
                return
            mujoco.mj_setState(self.model, self.data, self._chunk_start, _STATE)  # it rose: again, with the boxes
        self._set_deep(False)
        mujoco.mj_step(self.model, self.data, nstep=nstep)

    def set_reference(self, reference: np.ndarray) -> None:
        if self.use_planes:
            self._set_deep(False)  # the boxes are right everywhere
        super().set_reference(reference)

    @property
    def tip_position(self) -> np.ndarray:
        """World position (3,) of the centre of the peg's bottom face [m]."""
        return self.data.xpos[self._peg_body].copy()

    @property
    def axis(self) -> np.ndarray:
        """The peg's axis (3,) in the world (tip toward top)."""
        return self.data.xmat[self._peg_body].reshape(3, 3)[:, 1].copy()

    @property
    def hole_offset(self) -> np.ndarray:
        """The hole's lateral offset (x, z) [m]."""
        return self.model.body_pos[self._hole_body, [0, 2]].copy()

    def set_hole_offset(self, offset) -> None:
        """Shift the hole laterally by (x, z): the robot's unobserved position error."""
        self.model.body_pos[self._hole_body, [0, 2]] = np.asarray(offset, dtype=float)
        mujoco.mj_forward(self.model, self.data)

    def to_hole_frame(self, point) -> tuple[np.ndarray, float]:
        """A world point (3,) in the hole's frame: (lateral (x, z) from the hole's axis (2,), height above the
        mouth) [m] (the 3D hole is not rotated: TaskConfig.hole_axis_deg is planar only)."""
        offset = self.hole_offset
        return np.array([float(point[0]) - offset[0], float(point[2]) - offset[1]]), float(point[1])

    def pose_for_tip(self, tip, angles) -> np.ndarray:
        """The joint pose (6,) that puts the tip at ``tip`` (3,) with hinge angles ``angles`` (3,): the
        hinges sit c = compliance_center_mm above the tip, so q = tip + c (R ŷ − ŷ)."""
        R = rotation_matrix(angles)
        up = np.array([0.0, 1.0, 0.0])
        return np.concatenate([np.asarray(tip, dtype=float) + self._cc * (R @ up - up), np.asarray(angles, float)])

    def joint_wrench(self, wrench) -> np.ndarray:
        """Generalized forces (6,) of a Cartesian wrench (force (3), moment (3) about the compliance centre)
        at the current pose: the force, and the moment's components along the hinge axes."""
        wrench = np.asarray(wrench, dtype=float)
        return np.concatenate([wrench[:3], hinge_axes(self.pose[3:]).T @ wrench[3:]])

    def cartesian_moment(self, joint_torques) -> np.ndarray:
        """The moment (3,) about the compliance centre whose hinge components are ``joint_torques``."""
        return np.linalg.solve(hinge_axes(self.pose[3:]).T, np.asarray(joint_torques, dtype=float))
