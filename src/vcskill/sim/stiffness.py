"""The compliant robot's controller for any number of DOFs: stiffness law and quasi-static settling.

The controller realises the stiffness law of §II.B (eq. 1 without the inertia and damping terms,
which are negligible in a quasi-static process): the robot's spring exerts f = K (x_d − x) on the
peg, per DOF. MuJoCo position-type actuators with ``biastype="affine"`` apply K·(act − q), where
``act`` is x_d passed through a first-order reference filter; joint damping 2ζ√(K·m) + c_min keeps
every step critically damped. Each control step runs substeps until the peg is at rest (adaptive
quasi-static settling, DESIGN.md). One settle loop serves the planar robot (sim/robot.py, 3 DOFs)
and the 3D one (sim/robot3d.py, 6 DOFs).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from vcskill.sim.model import PhysicsConfig

_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""The state a control step starts from (qpos, qvel, act, ctrl, …): what a retry restores."""


@dataclass
class SettleResult:
    """What one control step did. Arrays are (n,) in the robot's DOF order, SI units."""

    pose: np.ndarray
    """x of the compliance frame (the peg tip when compliance_center_mm = 0)."""
    wrench: np.ndarray
    """The spring's wrench f = K' (x_d − x) at the end of the step (K' the realized stiffness)."""
    peak_wrench: np.ndarray
    """Largest |K' (x_d,filtered − x)| per DOF seen during the step."""
    settled: bool
    """Speeds fell below the settle thresholds before the cap."""
    diverged: bool
    """The simulation produced non-finite or absurd states."""
    substeps: int
    """Substeps simulated; a retried step counts both runs (of the base and of the retry timestep)."""
    residual: float
    """|K (x_d − x) + contact wrench|_∞ at the end: ≈ 0 when in quasi-static equilibrium."""
    penetration: float
    """Deepest contact penetration at the end [m] (0 without contact)."""
    contact_wrench: np.ndarray
    """Summed contact (constraint) wrench on the peg in joint coordinates."""
    retried: bool = False
    """The step was run again from its start at the retry timestep (PhysicsConfig.settle_retry_factor)."""

    def failed(self, residual_tol: float) -> bool:
        """The step cannot be trusted: it diverged, or ended out of equilibrium (not at rest, and its
        residual above ``residual_tol``)."""
        return self.diverged or (not self.settled and self.residual > residual_tol)


class StiffnessRobotN:
    """A MuJoCo model whose first ``n`` joints (1-DOF each, qpos = qvel) carry one filtered affine spring
    actuator each (actuator i on joint i), with the stiffness controller and quasi-static settling.
    ``n_linear``: how many of them (the first) are slides (the divergence check: |q| > 1 m).

    ``stiffness`` is the commanded K; with a stiffness-tracking error ε (``set_stiffness_error``,
    TaskConfig.stiffness_error) the robot realizes K' = K (1 + ε) (``realized_stiffness``)."""

    def __init__(self, model: mujoco.MjModel, physics: PhysicsConfig, mass, min_damping, speed_tol,
                 n_linear: int):
        self.physics = physics
        self.model = model
        self.data = mujoco.MjData(model)
        self.n = len(mass)
        if model.nu < self.n or model.nq < self.n:
            raise ValueError(f"model has {model.nq} qpos / {model.nu} actuators, need {self.n}")
        self._mass = np.asarray(mass, dtype=float)
        self._min_damping = np.asarray(min_damping, dtype=float)
        self._speed_tol = np.asarray(speed_tol, dtype=float)
        self._n_linear = n_linear
        self.reference = np.zeros(self.n)
        self.stiffness = np.zeros(self.n)
        """The commanded stiffness K (what the controller reports)."""
        self.stiffness_error = np.zeros(self.n)
        """ε of the stiffness-tracking error: the robot realizes K' = K (1 + ε) (TaskConfig.stiffness_error)."""
        self.realized_stiffness = np.zeros(self.n)
        """K' = K (1 + ε): the spring MuJoCo simulates."""
        self._step_start = np.empty(mujoco.mj_stateSize(model, _STATE))

    # --- state ----------------------------------------------------------------
    @property
    def pose(self) -> np.ndarray:
        return self.data.qpos[: self.n].copy()

    def place(self, pose: np.ndarray, stiffness: np.ndarray) -> None:
        """Put the peg at rest at ``pose`` with the reference on it (zero force)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[: self.n] = pose
        self._set_stiffness(np.asarray(stiffness, dtype=float))
        self.set_reference(pose)

    def set_reference(self, reference: np.ndarray) -> None:
        """Move x_d to ``reference`` without simulating (the peg stays; the spring now pulls)."""
        self.reference = np.array(reference, dtype=float)
        self.data.ctrl[: self.n] = self.reference
        self.data.act[: self.n] = self.reference
        mujoco.mj_forward(self.model, self.data)

    def hold(self) -> None:
        """x_d ← x: the reference jumps to the pose (what a watchdog does); the force drops to 0."""
        self.set_reference(self.pose)

    def set_friction(self, friction: float) -> None:
        """Sliding friction of every geom (MuJoCo combines a pair's by the maximum: the pair's μ) and of every
        explicit pair (both tangential directions)."""
        self.model.geom_friction[:, 0] = friction
        self.model.pair_friction[:, :2] = friction

    def set_stiffness_error(self, error: np.ndarray) -> None:
        """ε per DOF: from now on the robot realizes K (1 + ε) for a commanded K."""
        self.stiffness_error = np.array(error, dtype=float)
        self._set_stiffness(self.stiffness)

    def _set_stiffness(self, stiffness: np.ndarray) -> None:
        if stiffness.shape != (self.n,):
            raise ValueError(f"stiffness must have shape ({self.n},), got {stiffness.shape}")
        self.stiffness = stiffness.copy()
        # the spring the robot realizes (exactly K without a stiffness error: x · 1.0 == x)
        realized = stiffness * (1.0 + self.stiffness_error)
        self.realized_stiffness = realized
        self.model.actuator_gainprm[: self.n, 0] = realized
        self.model.actuator_biasprm[: self.n, 1] = -realized
        # critical damping of the spring on the small artificial mass, plus a floor
        zeta = self.physics.damping_ratio
        self.model.dof_damping[: self.n] = 2.0 * zeta * np.sqrt(realized * self._mass) + self._min_damping

    def _chunk(self, nstep: int) -> None:
        """Simulate ``nstep`` substeps (a chunk of the settle loop); subclasses may switch collision sets."""
        mujoco.mj_step(self.model, self.data, nstep=nstep)

    def sensed_wrench(self) -> np.ndarray:
        """f = K' (x_d − x) in joint coordinates: the wrench the robot's spring really exerts on the peg
        (DESIGN.md sign), K' the realized stiffness — what a force/torque sensor measures (before its
        bias and noise, which the env adds)."""
        return self.realized_stiffness * (self.reference - self.pose)

    def contact_wrench(self) -> np.ndarray:
        """Summed contact (constraint) wrench on the peg in joint coordinates."""
        return self.data.qfrc_constraint[: self.n].copy()

    def _residual(self) -> float:
        """|K (x_d − x) + contact wrench|_∞: ≈ 0 in quasi-static equilibrium."""
        return float(np.max(np.abs(self.data.qfrc_actuator[: self.n] + self.contact_wrench())))

    def penetration(self) -> float:
        """Deepest contact penetration [m]: a contact acts below dist = includemargin (the margin of an
        inflated geom; 0 for plain geoms, where this is −min dist)."""
        if self.data.ncon == 0:
            return 0.0
        con = self.data.contact
        return float(max(0.0, (con.includemargin[: self.data.ncon] - con.dist[: self.data.ncon]).max()))

    # --- one control step -------------------------------------------------------
    def step(self, reference: np.ndarray, stiffness: np.ndarray) -> SettleResult:
        """Move the reference to ``reference`` with ``stiffness`` and settle quasi-statically."""
        p = self.physics
        reference = np.asarray(reference, dtype=float)
        if reference.shape != (self.n,):
            raise ValueError(f"reference must have shape ({self.n},), got {reference.shape}")
        self._set_stiffness(np.asarray(stiffness, dtype=float))
        self.reference = reference.copy()
        self.data.ctrl[: self.n] = self.reference
        retry = p.settle_retry_factor > 1
        if retry:
            mujoco.mj_getState(self.model, self.data, self._step_start, _STATE)
        result = self._settle(p.timestep)
        if retry and result.failed(p.settle_residual_tol):
            # a step that would fail: once more from its start, at a finer step throughout (PhysicsConfig)
            mujoco.mj_setState(self.model, self.data, self._step_start, _STATE)
            first_substeps = result.substeps
            result = self._settle(p.timestep / p.settle_retry_factor, retry=True)
            result.substeps += first_substeps
            result.retried = True
        return result

    def _settle(self, timestep: float, retry: bool = False) -> SettleResult:
        """Substeps until the peg is at rest. The base schedule (retry=False): ``timestep``, a finer
        step after settle_refine_after, and the rescue extension if it would fail. A retry: ``timestep``
        throughout, for the base schedule's whole simulated time (rescue included), no extension."""
        p, n = self.physics, self.n
        peak = np.abs(self.sensed_wrench())
        substeps, settled, diverged = 0, False, False
        if retry:
            budget, cost = round((p.settle_max_substeps * p.timestep
                                  + p.settle_rescue_substeps * p.timestep / p.settle_refine_factor) / timestep), 1
        else:
            # the budget in refined substeps: a base substep costs settle_refine_factor, a refined one 1
            budget, cost = p.settle_max_substeps * p.settle_refine_factor, p.settle_refine_factor
        limit, spent = budget, 0
        # views into MjData's buffers (valid across mj_step), and the loop's constants, fetched once: the checks
        # below run after every chunk of a few substeps, where numpy's per-call overhead is a visible share
        qpos, qvel, act = self.data.qpos[:n], self.data.qvel[:n], self.data.act[:n]
        linear, stiffness, speed_tol = qpos[: self._n_linear], self.realized_stiffness, self._speed_tol
        filter_tol, reference = 1e-3 * speed_tol, self.reference
        chunk, min_substeps, chunk_fn = p.settle_chunk, p.settle_min_substeps, self._chunk
        self.model.opt.timestep = timestep
        try:
            while spent < limit:
                if not retry and cost > 1 and substeps >= p.settle_refine_after:
                    # not settled yet: a chattering contact settles at a finer step (PhysicsConfig)
                    self.model.opt.timestep, cost = p.timestep / p.settle_refine_factor, 1
                chunk_fn(chunk)
                substeps += chunk
                spent += cost * chunk
                if (not (np.isfinite(qpos).all() and np.isfinite(qvel).all())
                        or (np.abs(linear) > 1.0).any()):
                    diverged = True
                    break
                np.maximum(peak, np.abs(stiffness * (act - qpos)), out=peak)
                # (settle_min_substeps counts substeps: at the retry's finer step a shorter time, but the
                # reference filter's own check below still applies)
                if substeps >= min_substeps and (np.abs(qvel) < speed_tol).all():
                    # at rest and the reference filter has caught up with x_d
                    if (np.abs(act - reference) < filter_tol).all():
                        settled = True
                        break
                if not retry and spent >= limit == budget and self._residual() > p.settle_residual_tol:
                    # out of budget and out of equilibrium, which would fail the step: a last extension
                    limit = budget + p.settle_rescue_substeps
        finally:
            self.model.opt.timestep = p.timestep
        wrench = self.sensed_wrench()
        if diverged:
            return SettleResult(pose=np.nan_to_num(self.pose), wrench=np.zeros(n), peak_wrench=peak, settled=False,
                                diverged=True, substeps=substeps, residual=np.inf, penetration=0.0,
                                contact_wrench=np.zeros(n))
        return SettleResult(pose=self.pose, wrench=wrench, peak_wrench=np.maximum(peak, np.abs(wrench)),
                            settled=settled, diverged=False, substeps=substeps, residual=self._residual(),
                            penetration=self.penetration(), contact_wrench=self.contact_wrench())
