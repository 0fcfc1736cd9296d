"""The non-learned controllers: baselines for Table II and oracles for the physics tests.

All are :class:`~vcskill.rollout.Controller`s (``reset()``, ``act(obs, info)`` -> a normalized
action): the constant-stiffness push, the lift-and-rotate heuristic, the spiral search for a hole
that is off (all three scripted in physical units, ``physical_action``), the pure MPC — MGE's
exploration planner on KLMF with no learner — and MGE's search guide before that MPC, acting
without noise (:class:`GuideController`). ``make_baseline(name, task)`` builds one of
``BASELINES`` by its name.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vcskill.agents.mge import UPRIGHT_STIFFNESS, Guide, make_guide
from vcskill.agents.search import SEARCH_STIFFNESS, SpiralSweep
from vcskill.env import start_height
from vcskill.planning.settings import guide_planner
from vcskill.safety import overridden
from vcskill.task import TaskConfig, normalize_action

UPRIGHT_TOLERANCE = math.radians(0.05)
"""|w_d| [rad] below which the spiral search counts its reference as upright (actions pass float32)."""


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
    stiffness: tuple[float, ...] = (1000.0, 2000.0, 5.0)
    """(k_x [N/m], k_y [N/m], k_w [N·m/rad]) held throughout: per planar DOF kind (each spatial DOF takes
    its kind's), or one per DOF of the task."""
    step_mm: float = 1.0
    """Downward reference increment per step."""

    def reset(self) -> None:
        pass

    def physical_action(self, obs: np.ndarray, info: dict) -> np.ndarray:
        delta = np.zeros(self.task.n_dof)
        delta[1] = -self.step_mm * 1e-3  # y, the insertion axis, in both DOF sets
        return np.concatenate([delta, self.task.per_dof(self.stiffness)])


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


@dataclass
class SpiralSearch(_Scripted):
    """The classical search for a hole that is off (issue 20): upright, press lightly, sweep, insert.

    Turns the reference upright first (w_d → 0 before it descends: the robot knows its own pose,
    ``info["pose"]`` and ``info["reference"]``, not where the hole is); presses ``press_N`` on what
    is below; while the tip is not inside the hole, once pressed, sweeps the reference sideways in
    growing alternating legs around the start, turning points +s, −2s, +3s, … (s = ``leg_mm``, the
    1-D spiral; :class:`~vcskill.agents.search.SpiralSweep`), the reference leading the pose by
    ``speed_mm`` more a step up to ``lead_factor`` · press_N / k_x; once the tip is deeper than
    ``inside_depth_mm`` (the drop), inserts: lateral reference on the pose with a soft k_x so the
    walls centre the peg, pushing with ``insert_N``. Its lateral position is the robot's own pose.
    """

    task: TaskConfig
    press_N: float = 3.0
    leg_mm: float = 0.5
    speed_mm: float = 0.5
    lead_factor: float = 1.2
    inside_depth_mm: float = 1.0
    insert_N: float = 15.0
    stiffness: tuple[float, float, float] = SEARCH_STIFFNESS
    """(k_x, k_y, k_w) while turning and sweeping."""
    insert_stiffness: tuple[float, float, float] = (200.0, 2000.0, 5.0)
    """(k_x, k_y, k_w) once the tip is in the hole: laterally soft."""

    def __post_init__(self):
        self.sweep = SpiralSweep(self.leg_mm * 1e-3, self.speed_mm * 1e-3,
                                 self.lead_factor * self.press_N / self.stiffness[0], float(self.task.step_limit[0]))
        self.reset()

    def reset(self) -> None:
        self.sweep.reset()
        self._start_x: float | None = None

    def physical_action(self, obs: np.ndarray, info: dict) -> np.ndarray:
        t = self.task
        step = t.step_limit
        pose = np.asarray(info["pose"], dtype=float)
        reference = np.asarray(info["reference"], dtype=float)
        if self._start_x is None:
            self._start_x = float(pose[0])
        e = reference - pose
        f_y = float(np.asarray(info["wrench"], dtype=float)[1])
        upright = -reference[2]  # w_d → 0
        if info["depth_mm"] > self.inside_depth_mm:  # in the hole: insert
            stiffness = np.asarray(self.insert_stiffness, dtype=float)
            delta = np.array([-e[0], -self.insert_N / stiffness[1] - e[1], upright])
        elif abs(reference[2]) > UPRIGHT_TOLERANCE:  # turn upright before descending
            stiffness = np.asarray(self.stiffness, dtype=float)
            delta = np.array([0.0, 0.0, upright])
        else:
            stiffness = np.asarray(self.stiffness, dtype=float)
            pressed = f_y < -0.5 * self.press_N
            dx = self.sweep.step(float(pose[0]) - self._start_x, float(e[0])) if pressed else 0.0
            delta = np.array([dx, -self.press_N / stiffness[1] - e[1], 0.0])
        return np.concatenate([np.clip(delta, -step, step), stiffness])


class GuideController:
    """An MGE guide acting alone and without noise, as in a guided episode with no learner.

    The guide gets every transition that is not an LPPR step (``observe``), as Algorithm 1 feeds it
    the stored transitions of the episodes it guides.
    """

    def __init__(self, guide: Guide):
        self.guide = guide
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self) -> None:
        self._last = None
        self.guide.reset()

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        if self._last is not None and not overridden(info):
            self.guide.observe(*self._last, obs)
        action = np.asarray(self.guide.act(obs), dtype=np.float32)
        self._last = (np.asarray(obs, float), action)
        return action


def search_guide_mpc(task: TaskConfig) -> GuideController:
    """MGE's search guide before its MPC (``make_guide(search=True)``), with the constant η of the
    pure MPC baseline (the 'online' η of the training default inserts less often without noise)."""
    return GuideController(make_guide(task, eta="constant", search=True))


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
        if self._last is not None and not overridden(info):
            self.mpc.observe(*self._last, obs)
        action = self.mpc.act(obs)
        self._last = (np.asarray(obs, float), action)
        return action


BASELINES = {
    "constant-stiffness push": PurePushController,
    "recovery heuristic": RecoveryHeuristic,
    "pure MPC (KLMF)": MPCController,
    "spiral": SpiralSearch,
    "search guide + MPC": search_guide_mpc,
}
"""The non-learned controllers (rows of Table II), by name: each is called with the task."""


def make_baseline(name: str, task: TaskConfig):
    """A fresh controller of ``BASELINES`` for ``task``."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {tuple(BASELINES)}")
    return BASELINES[name](task)
