"""Reward (eq. 10) and terminal reward (eq. 11), as pure functions of physical quantities.

Shared by the env, the planner's cost and the imagination rollouts, so that every
part of vcskill scores a transition the same way.
"""

from __future__ import annotations

import numpy as np

from vcskill.task import TaskConfig


def reward_terms(dy: float, force: np.ndarray, stiffness: np.ndarray, task: TaskConfig) -> dict:
    """The three per-step terms of eq. (10), signed as they enter r.

    dy: Δy_{t+1} [m] (negative = deeper); force: f_{t+1}, shape (3,); stiffness: k_t, shape (3,).
    """
    w_dis, w_f, w_stf = task.reward_weights
    force_ratio = np.max(np.abs(np.asarray(force) / task.force_limit))
    stiff_ratio = np.max(np.abs(np.asarray(stiffness) / task.stiffness_limit))
    return {
        "displacement": float(-w_dis * dy / task.step_limit[1]),
        "force": float(-w_f * force_ratio**2),
        "stiffness": float(-w_stf * stiff_ratio**2),
    }


def terminal_reward(success: bool, overload: bool, out_of_workspace: bool) -> float:
    """r_end of eq. (11); leaving the workspace is the pseudo absorbing state of §III.A (−1)."""
    if overload or out_of_workspace:
        return -1.0
    if success:
        return 1.0
    return 0.0


def is_overload(force: np.ndarray, task: TaskConfig) -> np.ndarray:
    """Per-DOF overload flags: f outside [f^lowerLmt, f^upperLmt] of eq. (4)."""
    return np.abs(np.asarray(force)) > task.force_limit
