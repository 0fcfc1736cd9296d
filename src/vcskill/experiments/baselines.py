"""The non-learned controllers: baselines for Table II and oracles for the physics tests.

All three are :class:`~vcskill.rollout.Controller`s (``reset()``, ``act(obs, info)`` -> a
normalized action): the constant-stiffness push, the lift-and-rotate heuristic (both scripted in
physical units, ``physical_action``), and the pure MPC — MGE's exploration planner on KLMF with no
learner. ``make_baseline(name, task)`` builds one of ``BASELINES`` by its Table II name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vcskill.agents.mge import UPRIGHT_STIFFNESS
from vcskill.env import start_height
from vcskill.planning.settings import guide_planner
from vcskill.task import TaskConfig, normalize_action


class _Scripted:
    """A controller scripted in physical units: ``act`` is its ``physical_action`` normalized."""

    task: TaskConfig

    def physical_action(self, obs: np.ndarray, info: dict) -> np.ndarray:
        raise NotImplementedError

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return normalize_action(self.physical_action(obs, info), self.task).astype(np.float32)


@dataclass
class PurePushController(_Scripted):
    """Constant stiffness, constant downward reference increment: the RCC-like strategy the paper
    contrasts with (§I). Uses nothing but time."""

    task: TaskConfig
    stiffness: tuple[float, float, float] = (1000.0, 2000.0, 5.0)
    """(k_x [N/m], k_y [N/m], k_w [N·m/rad]) held throughout."""
    step_mm: float = 1.0
    """Downward reference increment per step."""

    def reset(self) -> None:
        pass

    def physical_action(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.array([0.0, -self.step_mm * 1e-3, 0.0, *self.stiffness])


@dataclass
class RecoveryHeuristic(_Scripted):
    """Lift-and-rotate: lift until the peg is clear of the mouth, rotate the reference upright
    with a stiff k_w, then push with a soft k_w; lift and rotate again when the peg is tilted.

    It reads the robot's own pose from ``info["pose"]`` (forward kinematics), which the learners'
    observation (8) does not contain — a privileged, hand-written baseline.
    """

    task: TaskConfig
    tilt_tolerance_deg: float = 0.25
    clearance_mm: float = 0.3
    push_stiffness: tuple[float, float, float] = (1000.0, 2000.0, 5.0)
    rotate_stiffness: tuple[float, float, float] = UPRIGHT_STIFFNESS

    def reset(self) -> None:
        self._phase = "push"

    def __post_init__(self):
        self.reset()

    def physical_action(self, obs: np.ndarray, info: dict) -> np.ndarray:
        t = self.task
        pose = np.asarray(info["pose"], dtype=float)
        reference = np.asarray(info["reference"], dtype=float)
        step = t.step_limit
        w = pose[2]
        tilted = abs(w) > math.radians(self.tilt_tolerance_deg)
        if self._phase == "push" and tilted:
            self._phase = "lift"
        clear_height = start_height(t, w) + self.clearance_mm * 1e-3
        if self._phase == "lift" and pose[1] >= clear_height:
            self._phase = "rotate"
        if self._phase == "rotate" and not tilted:
            self._phase = "push"

        delta = np.zeros(3)
        if self._phase == "lift":
            # bring the reference back onto the pose, then above it (the opening is +y)
            target = np.array([pose[0], max(pose[1], clear_height) + step[1], pose[2]])
            delta = np.clip(target - reference, -step, step)
            stiffness = self.push_stiffness
        elif self._phase == "rotate":
            target = np.array([pose[0], max(pose[1], clear_height), 0.0])
            delta = np.clip(target - reference, -step, step)
            stiffness = self.rotate_stiffness
        else:
            delta = np.array([0.0, -step[1], 0.0])
            stiffness = self.push_stiffness
        return np.concatenate([delta, stiffness])


class MPCController:
    """Pure MPC: MGE's exploration planner (one-step iLQG on KLMF) acting alone, with no learner.

    It feeds KLMF every transition that is not an LPPR step, as Algorithm 1 feeds R_fitting.
    """

    def __init__(self, task: TaskConfig):
        self.task = task
        self.mpc = guide_planner(task)  # the exploration settings, constant η
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._last = None
        self.mpc.reset()

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        # feed the transition that led here (Algorithm 1: R_fitting gets every stored step)
        if self._last is not None and not info.get("lppr_active", False):
            self.mpc.observe(*self._last, obs)
        action = self.mpc.act(obs)
        self._last = (np.asarray(obs, float), action)
        return action


BASELINES = {
    "constant-stiffness push": PurePushController,
    "recovery heuristic": RecoveryHeuristic,
    "pure MPC (KLMF)": MPCController,
}
"""The non-learned rows of Table II, by name."""


def make_baseline(name: str, task: TaskConfig):
    """A fresh controller of ``BASELINES`` for ``task``."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {tuple(BASELINES)}")
    return BASELINES[name](task)
