"""The search guide: find a hole that is not where the robot thinks it is (issue 20, "Find the hole").

With the hole up to ±2 mm off, a peg that comes down beside the opening rests on the hole's edge
with one side over the table; at a dry friction of 0.4–0.6 even ±0.5 mm is a search problem,
because an upright peg whose fillet lands on the edge sticks there (DESIGN.md, "Other cells and
3D"). The :class:`SearchGuide` handles those states in MGE's guided episodes: it presses lightly and
lets its reference lead the peg sideways towards the side the spring moment m_w points to (the
edge the peg rests on lies on the other side of its tip) until the peg drops into the opening; then
it stops handling and the guide after it in a :class:`~vcskill.agents.mge.GuideSequence` (the MPC)
inserts. "In the opening" is a depth of the tip above ``inside_depth_mm`` (1 mm), not ξ > 0: ξ
counts the tip's depth whenever it is laterally between the walls, and the tip of a peg tilted 3°
that rests beside the hole on its edge is 0.6 mm below the mouth (measured: ξ ≈ 0.016).

It is **memoryless**: whether it handles a state and what it does there are functions of the
current observation (8) alone, so its demonstrations and its DAgger labels of the actor's states
are a policy the actor can represent. A sweep that remembered its leg and the side read at the
first contact inserted as often but taught nothing (docs/search.md, "Learning the search"). Like
the upright guide its steps are kept out of R_fitting (``observe`` does nothing): a slide on the
table would mislead the local fit.

:class:`SpiralSweep` is the classical 1-D spiral the ``spiral`` baseline sweeps with.
"""

from __future__ import annotations

import math

import numpy as np

from vcskill.task import OBS_DIM, OBS_SLICES, TaskConfig, denormalize_obs, normalize_action

SEARCH_STIFFNESS = (1000.0, 2000.0, 5.0)
"""(k_x, k_y, k_w) [N/m, N/m, N·m/rad] while searching: the constant push's stiffness; k_y makes a
2 N press a 1 mm deviation, the soft k_w lets the peg settle on the edge it slides on."""


class SpiralSweep:
    """The 1-D spiral: legs back and forth around 0 with turning points sign · (−1)^(n+1) · n · leg
    (+s, −2s, +3s, … for sign +1), the reference leading the pose along each leg.

    ``step(position, e_x)`` gives the lateral reference increment Δx_d [m] for the pose's lateral
    position relative to the spiral's centre and the deviation e_x = x_d − x [m]: the lead grows by
    ``speed`` a step in the leg's direction, capped at ±``lead``; a lead left over from the last leg
    is brought over at once (at most ``max_step``); a leg ends when the pose passes its turning point.
    """

    def __init__(self, leg: float, speed: float, lead: float, max_step: float):
        self.leg, self.speed, self.lead, self.max_step = float(leg), min(speed, max_step), float(lead), float(max_step)
        self.reset()

    def reset(self, sign: float = 1.0) -> None:
        self.sign = math.copysign(1.0, sign)
        self.leg_index = 1
        """n of the current leg."""

    def turning_point(self, position: float) -> float:
        """The current leg's turning point [m]; legs the pose has passed are skipped."""
        turn = self._turn(self.leg_index)
        while (turn - position) * math.copysign(1.0, turn) <= 0:
            self.leg_index += 1
            turn = self._turn(self.leg_index)
        return turn

    def step(self, position: float, e_x: float) -> float:
        direction = math.copysign(1.0, self.turning_point(position) - position)
        if direction * e_x < 0:  # the reference trails from the last leg: bring it over at once
            lead = e_x + direction * min(self.max_step, abs(e_x) + self.speed)
        else:
            lead = e_x + direction * self.speed
        return float(np.clip(lead, -self.lead, self.lead)) - e_x

    def _turn(self, n: int) -> float:
        return self.sign * (-1) ** (n + 1) * n * self.leg


class SearchGuide:
    """Press lightly on the edge and slide towards the side the spring moment points to, until the
    peg drops into the hole; a function of the current observation alone.

    **Handles** a state when the tip is not inside the hole (depth ≤ ``inside_depth_mm``: a peg
    tilted 3° resting beside the hole has its tip up to 0.6 mm below the mouth, so ξ > 0 alone
    does not mean inside) and the peg is on the surface (f_y < −``pressed_N``, or the reference
    below a pose that does not sink).

    **Acts** (normalized action (6,)) with ``stiffness``: the vertical deviation becomes
    −press_N/k_y (a press of ``press_N``); the lateral reference leads the pose by
    ``lead_factor`` · press_N / k_x towards sign(m_w) (+x at m_w = 0), so the spring slides the peg at
    any μ < lead_factor and the lateral force stays bounded when it is caught; the rotation reference
    stays (Δw_d = 0) and the soft k_w lets the peg settle on the edge.
    """

    def __init__(self, task: TaskConfig, *, press_N: float = 2.0,
                 stiffness: tuple[float, float, float] = SEARCH_STIFFNESS, lead_factor: float = 1.2,
                 inside_depth_mm: float = 1.0, pressed_N: float = 1.0):
        positive = {"press_N": press_N, "lead_factor": lead_factor, "inside_depth_mm": inside_depth_mm,
                    "pressed_N": pressed_N}
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        if pressed_N >= press_N:
            raise ValueError(f"pressed_N ({pressed_N}) must lie below press_N ({press_N}): the guide's own "
                             "press must count as pressed")
        if task.dofs != "planar":
            raise ValueError("the search guide is planar (it slides along x): TaskConfig.dofs must be 'planar'")
        stiffness = np.asarray(stiffness, dtype=float)
        limit = task.stiffness_limit
        if stiffness.shape != (3,) or not (np.all(stiffness[:2] > 0) and stiffness[2] >= 0
                                          and np.all(stiffness <= limit)):
            raise ValueError(f"stiffness: (k_x, k_y) > 0, k_w ≥ 0, within {limit.tolist()}; got {stiffness.tolist()}")
        self.task = task
        self.press = float(press_N)
        self.stiffness = stiffness
        self.lead = lead_factor * press_N / stiffness[0]
        """How far the lateral reference leads the pose [m]."""
        self.inside_fraction = inside_depth_mm / task.hole_depth_mm
        self.pressed_N = float(pressed_N)

    def _physical(self, obs: np.ndarray) -> np.ndarray:
        return denormalize_obs(np.asarray(obs, dtype=float)[:OBS_DIM], self.task)

    # --- the Guide protocol ----------------------------------------------------------------------
    def reset(self) -> None:
        """Nothing to forget: the guide is memoryless."""

    def inside(self, physical: np.ndarray) -> bool:
        """The tip is in the hole: deeper than a peg tilted a few degrees resting beside it can reach."""
        return bool(physical[OBS_SLICES["xi"]][0] > self.inside_fraction)

    def on_surface(self, physical: np.ndarray) -> bool:
        """Pressed on something: f_y < −pressed_N, or the reference below a pose that does not sink."""
        e_y, f_y, dy = physical[1], physical[4], physical[10]
        return bool(f_y < -self.pressed_N or (e_y < -0.1e-3 and abs(dy) < 0.01e-3))

    def handles(self, obs: np.ndarray) -> bool:
        physical = self._physical(obs)
        return not self.inside(physical) and self.on_surface(physical)

    def act(self, obs: np.ndarray) -> np.ndarray:
        physical = self._physical(obs)
        e = physical[OBS_SLICES["e"]]
        direction = 1.0 if physical[5] >= 0 else -1.0  # sign(m_w): the side of the hole
        delta = np.array([direction * self.lead - e[0], -self.press / self.stiffness[1] - e[1], 0.0])
        step = self.task.step_limit
        return normalize_action(np.concatenate([np.clip(delta, -step, step), self.stiffness]), self.task)

    def observe(self, s, a, s_next) -> None:
        pass

    def label(self, obs: np.ndarray) -> np.ndarray | None:
        return self.act(obs) if self.handles(obs) else None

    def explores(self, obs: np.ndarray) -> bool:
        """False: its demonstrations are noise-free. With the learner's σ = 0.2 on its actions (k_w 5 ±
        20 N·m/rad) a peg overhanging the edge tips over past the workspace's 15° (docs/search.md)."""
        return False
