"""Scripted, non-learned controllers: baselines for Table II and oracles for the physics tests.

Both return *physical* actions [Δx_d, Δy_d, Δw_d, k_x, k_y, k_w] (eq. 2); pass them through
``env.unwrapped.encode_action`` for a normalized env.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vcskill.env import start_height
from vcskill.task import TaskConfig


@dataclass
class PurePushController:
    """Constant stiffness, constant downward reference increment: the RCC-like strategy the paper
    contrasts with (§I). Uses nothing but time."""

    task: TaskConfig
    stiffness: tuple[float, float, float] = (1000.0, 2000.0, 5.0)
    """(k_x [N/m], k_y [N/m], k_w [N·m/rad]) held throughout."""
    step_mm: float = 1.0
    """Downward reference increment per step."""

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.array([0.0, -self.step_mm * 1e-3, 0.0, *self.stiffness])


@dataclass
class RecoveryHeuristic:
    """Lift-and-rotate: lift until the peg is clear of the mouth, rotate the reference upright
    with a stiff k_w, then push with a soft k_w; lift and rotate again when the peg is tilted.

    It reads the robot's own pose from ``info["pose"]`` (forward kinematics), which the learners'
    observation (8) does not contain — a privileged, hand-written baseline.
    """

    task: TaskConfig
    tilt_tolerance_deg: float = 0.25
    clearance_mm: float = 0.3
    push_stiffness: tuple[float, float, float] = (1000.0, 2000.0, 5.0)
    rotate_stiffness: tuple[float, float, float] = (1000.0, 2000.0, 100.0)

    def reset(self) -> None:
        self._phase = "push"

    def __post_init__(self):
        self.reset()

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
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


def run_episode(env, controller, options: dict | None = None, seed: int | None = None) -> dict:
    """Run one episode of a scripted controller; return a summary (success, steps, peak wrench...)."""
    obs, info = env.reset(seed=seed, options=options)
    controller.reset()
    peak = np.zeros(3)
    steps, total = 0, 0.0
    first_overload_depth = None
    while True:
        action = env.unwrapped.encode_action(controller.act(obs, info))
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += reward
        peak = np.maximum(peak, info["peak_wrench"])
        if info["overload"] and first_overload_depth is None:
            first_overload_depth = info["depth_mm"]
        if terminated or truncated:
            break
    return {
        "success": bool(info["success"]),
        "overload": bool(info["overload"]),
        "first_overload_depth_mm": first_overload_depth,
        "steps": steps,
        "return": total,
        "depth_mm": info["depth_mm"],
        "peak_wrench": peak,
        "final_info": info,
    }
