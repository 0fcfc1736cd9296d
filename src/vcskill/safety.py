"""The cell's safety controllers: LPPR — largest possible potential energy restriction (paper §II.C),
as pure functions — and the stall escape (beyond the paper).

On overload the robot controller pulls the reference toward the actual pose, per DOF:
ε = min(1, (f^Lmt / |f|)²)  (eq. 7) and x_d' = ε∘x_d + (1 − ε)∘x  (eq. 5).
With unchanged stiffness the new spring force is f' = ε f = (f^Lmt)²/f, inside the limit,
and the largest possible potential energy ½ k^Lmt e² shrinks by ε²  (eq. 6).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def reduction_factor(wrench: np.ndarray, force_limit: np.ndarray) -> np.ndarray:
    """ε of eq. (7), shape like ``wrench``: 1 where |f| ≤ f^Lmt, (f^Lmt/f)² beyond."""
    wrench = np.abs(np.asarray(wrench, dtype=float))
    force_limit = np.asarray(force_limit, dtype=float)
    over = wrench > force_limit
    safe = np.where(over, wrench, 1.0)  # only overloaded DOFs are divided (no 0/0, no overflow)
    return np.where(over, (force_limit / safe) ** 2, 1.0)  # eq. (7)


def apply_reduction(reference: np.ndarray, pose: np.ndarray, epsilon: np.ndarray) -> np.ndarray:
    """x_d' = ε∘x_d + (1 − ε)∘x, eq. (5)."""
    reference, pose, epsilon = (np.asarray(v, dtype=float) for v in (reference, pose, epsilon))
    return epsilon * reference + (1.0 - epsilon) * pose  # eq. (5)


def lppr(reference: np.ndarray, pose: np.ndarray, wrench: np.ndarray, force_limit: np.ndarray):
    """One LPPR action: (new reference (3,), ε (3,), active?)."""
    epsilon = reduction_factor(wrench, force_limit)
    return apply_reduction(reference, pose, epsilon), epsilon, bool(np.any(epsilon < 1.0))


def max_potential_energy(deviation: np.ndarray, stiffness_limit: np.ndarray) -> np.ndarray:
    """max(p) = ½ k^Lmt e² per DOF, eq. (6)."""
    deviation = np.asarray(deviation, dtype=float)
    return 0.5 * np.asarray(stiffness_limit, dtype=float) * deviation**2  # eq. (6)


def overridden(info: dict) -> bool:
    """Whether a safety controller acted on a step (``info``): LPPR over the learner's action (u = [a, ε],
    eq. 20) or the stall escape in its place. Such a transition is not the learner's: no R_DDPG, no fit."""
    return bool(info.get("lppr_active", False) or info.get("stall_escape", False))


# --- the stall escape (beyond the paper; TaskConfig.stall_escape_after) ---------------------------
ESCAPE_STEPS = 5
"""Steps the stall escape pushes once it has detected a stall."""
ESCAPE_STIFFNESS = (1000.0, 2000.0, 5.0)
"""(k_x, k_y, k_w) [N/m, N/m, N·m/rad] of the escape's push: the constant push's (a spatial task takes each
DOF's kind's value): k_y makes the 1 mm steps a growing press, the soft k_w leaves the peg's axis to the walls."""
STALL_INSIDE_MM = 1.0
"""Only a tip deeper than this in the hole can stall (a peg resting beside the hole is the search's)."""
STALL_SINK_MM = 0.01
"""A step in which the pose sank less than this along the insertion axis is a stalled one."""


class StallEscape:
    """Counts stalled steps — the tip deeper than STALL_INSIDE_MM, the pose sinking less than STALL_SINK_MM,
    neither LPPR nor an overload — and, after ``after`` of them in a row, pushes for ESCAPE_STEPS steps
    (``physical_action``): −Δy^Lmt along the insertion axis, every other reference increment 0 but on the
    ``free`` DOFs, whose reference it moves onto the pose (the rotation, with
    TaskConfig.stall_escape_frees_rotation) — or, while the peg's tilt exceeds ``upright_above`` [rad], the
    tilt DOFs' towards upright (TaskConfig.stall_escape_upright_above_deg) — ``stiffness``. The push's own
    steps never count: after it the learner has ``after`` steps again before the next one. An overload or
    LPPR ends a push (LPPR's pull-back is not to be pushed against)."""

    def __init__(self, after: int, step_limit: np.ndarray, stiffness: np.ndarray, free: Sequence[int] = (),
                 upright_above: float = 0.0, tilt_dofs: Sequence[int] = ()):
        self.after = int(after)
        self.step_limit = np.asarray(step_limit, dtype=float)
        delta = np.zeros_like(self.step_limit)
        delta[1] = -step_limit[1]  # y, the insertion axis, in both DOF sets
        self.push = np.concatenate([delta, np.asarray(stiffness, dtype=float)])
        self.free = np.asarray(free, dtype=int)
        """DOFs whose reference the push moves onto the pose (TaskConfig.stall_escape_frees_rotation)."""
        if upright_above > 0 and not (len(tilt_dofs) and set(tilt_dofs) <= set(self.free.tolist())):
            raise ValueError("upright_above: turns the tilt DOFs, which must be given and free")
        self.upright_above = float(upright_above)
        """Tilt [rad] beyond which the tilt DOFs are turned towards upright, not onto the pose (0: never)."""
        self.tilt_dofs = np.asarray(tilt_dofs, dtype=int)
        """The DOFs the peg tilts about (TaskConfig.tilt_dofs); the norm of the pose's angles about them is
        the tilt to first order (spatial, against ``sim.robot3d.tilt_vector``: within 0.05° at 9° and a
        yaw of 0.5°), all a threshold of a degree or two needs."""
        self.reset()

    @classmethod
    def for_task(cls, task) -> StallEscape:
        """The escape of ``task`` (a TaskConfig): its ``stall_escape_after``, step limit, and ESCAPE_STIFFNESS per
        DOF kind, clipped to the task's stiffness limits."""
        stiffness = np.minimum(task.per_dof(ESCAPE_STIFFNESS), task.stiffness_limit)
        free = task.rotational if task.stall_escape_frees_rotation else ()
        upright = math.radians(task.stall_escape_upright_above_deg) if task.stall_escape_frees_rotation else 0.0
        return cls(task.stall_escape_after, task.step_limit, stiffness, free, upright, task.tilt_dofs)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if "free" not in state:  # pickled before the freed rotation (a checkpoint of session 17 or older)
            self.free = np.zeros(0, dtype=int)
            self.step_limit = np.abs(self.push[:len(self.push) // 2])
        if "upright_above" not in state:  # pickled before the upright turn (session 18 or older)
            self.upright_above, self.tilt_dofs = 0.0, np.zeros(0, dtype=int)

    def reset(self) -> None:
        self.stalled, self.left, self.pushed = 0, 0, False

    def acting(self) -> bool:
        """Whether the escape acts in the coming step."""
        return self.left > 0

    def physical_action(self, reference: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """The push [Δx_d (n), k (n)] from ``reference`` at ``pose``, one step of it spent: on the free DOFs
        the increment that brings the reference onto the pose — with the tilt beyond ``upright_above``, the
        tilt DOFs' onto upright — within the step limit."""
        self.left -= 1
        self.pushed = True
        push = self.push.copy()
        pose = np.asarray(pose, dtype=float)
        target = pose.copy()
        if self.upright_above > 0 and np.linalg.norm(pose[self.tilt_dofs]) > self.upright_above:
            target[self.tilt_dofs] = 0.0  # planar w; spatial r_x, r_z: upright, the yaw kept
        gap = target[self.free] - np.asarray(reference, dtype=float)[self.free]
        push[self.free] = np.clip(gap, -self.step_limit[self.free], self.step_limit[self.free])
        return push

    def observe_observation(self, obs: np.ndarray, task, lppr_active: bool, overload: bool) -> None:
        """``observe`` read from observation (8) of ``task`` (a TaskConfig): depth ξ × hole depth, sinking −Δy."""
        self.observe(obs[task.xi_index] * task.hole_depth_mm, -obs[task.dy_index] * 1e3, lppr_active, overload)

    def observe(self, depth_mm: float, sank_mm: float, lppr_active: bool, overload: bool) -> None:
        """After a step: the tip's depth in the hole, how far the pose sank along the insertion axis, and
        whether LPPR acted in it or it ended overloaded."""
        if lppr_active or overload:
            self.left = 0
        if self.pushed:  # the escape's own step: not the learner's stall
            self.pushed, self.stalled = False, 0
            return
        stalled = depth_mm > STALL_INSIDE_MM and sank_mm < STALL_SINK_MM and not (lppr_active or overload)
        self.stalled = self.stalled + 1 if stalled else 0
        if self.after and self.stalled >= self.after:
            self.left, self.stalled = ESCAPE_STEPS, 0
