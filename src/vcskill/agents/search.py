"""The search guide: find a hole that is not where the robot thinks it is (issue 20, "Find the hole").

With the hole up to ±2 mm off, a peg that comes down beside the opening rests on the table; at a
dry friction of 0.4–0.6 even ±0.5 mm is a search problem, because an upright peg whose fillet
lands on the hole's edge sticks there (DESIGN.md, "Other cells and 3D"). The :class:`SearchGuide`
handles those states in MGE's guided episodes: it levels the peg on the edge it rests on, presses
lightly and sweeps its reference sideways in growing alternating legs (a 1-D spiral: turning points
+s, −2s, +3s, … around where the episode began, the first towards the side the spring moment points
to) until the peg drops into the opening; then it stops handling and the guide after it in a
:class:`~vcskill.agents.mge.GuideSequence` (the MPC) inserts. "In the opening" is a depth of the tip
above ``inside_depth_mm`` (1 mm), not ξ > 0: ξ counts the tip's depth whenever it is laterally
between the walls, and the tip of a peg tilted 3° that rests beside the hole on its edge is
0.6 mm below the mouth (measured: ξ ≈ 0.016).

It reads the observation (8) only (not the measured tilt of ``TaskConfig.observe_tilt``): its
lateral position is dead-reckoned from the Δx entries of the observations it is shown since
``reset()``. Like the upright guide its steps are kept out of R_fitting (``observe`` does nothing): a
slide on the table would mislead the local fit. Measurements behind the defaults: docs/search.md.
"""

from __future__ import annotations

import math

import numpy as np

from vcskill.task import OBS_DIM, OBS_SLICES, TaskConfig, denormalize_obs, normalize_action

SEARCH_STIFFNESS = (1000.0, 2000.0, 5.0)
"""(k_x, k_y, k_w) [N/m, N/m, N·m/rad] while sweeping: the constant push's stiffness; k_y makes a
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
    """Level, press lightly on the surface and sweep sideways until the peg drops into the hole.

    **Handles** a state when the tip is not inside the hole (depth ≤ ``inside_depth_mm``: a peg
    tilted 3° resting beside the hole has its tip up to 0.6 mm below the mouth, so ξ > 0 alone
    does not mean inside) and the peg is on the surface (f_y < −``pressed_N``, or the reference
    below a pose that does not sink), and from then on until the tip is inside.

    **Acts**, in normalized actions (6,):

    * at the first contact it reads the side of the hole from the sign of the spring moment m_w
      (the edge the peg rests on is on the other side of its tip; DESIGN.md);
    * it **levels** the peg (``level``), stiff in w (``level_k_w``), before sweeping: a peg resting
      on the edge by its bottom face, the side over the hole low, has its tip below the mouth
      (ξ > 0) by its tilt times the lever to the edge: turn that side up by that tilt; a peg
      resting on its low corner beside the hole has its tip above the mouth (ξ = 0): turn the side
      over the hole down ``level_rate_deg`` a step; until the tip is at the mouth
      (0 < depth ≤ ``level_band_mm``), for ``level_steps`` at most;
    * it **sweeps**: the vertical deviation is −press_N/k_y (a press of ``press_N``); the reference
      leads the pose by ``speed_mm`` more each step in the current leg's direction, the lead capped
      at ``lead_factor`` · press_N / k_x (it slides at μ < lead_factor and stays bounded when
      caught); a leg ends when the dead-reckoned pose passes its turning point
      ±(−1)^(n+1) · n · ``leg_mm`` (sign: towards the hole with ``orient``, else +).
    """

    RECENT = 2
    """Observations remembered to count each once (dead reckoning) and answer ``handles`` alike."""

    def __init__(self, task: TaskConfig, *, press_N: float = 2.0, leg_mm: float = 0.5, speed_mm: float = 0.5,
                 stiffness: tuple[float, float, float] = SEARCH_STIFFNESS, lead_factor: float = 1.2,
                 inside_depth_mm: float = 1.0, pressed_N: float = 1.0, orient: bool = True, level: bool = True,
                 level_k_w: float = 20.0, level_rate_deg: float = 0.5, level_band_mm: float = 0.05,
                 level_steps: int = 12):
        positive = {"press_N": press_N, "leg_mm": leg_mm, "speed_mm": speed_mm, "lead_factor": lead_factor,
                    "inside_depth_mm": inside_depth_mm, "pressed_N": pressed_N, "level_k_w": level_k_w,
                    "level_rate_deg": level_rate_deg, "level_band_mm": level_band_mm}
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        if pressed_N >= press_N:
            raise ValueError(f"pressed_N ({pressed_N}) must lie below press_N ({press_N}): the sweep's own "
                             "press must count as pressed")
        if not (isinstance(level_steps, int) and level_steps >= 0):
            raise ValueError(f"level_steps: must be an integer ≥ 0, got {level_steps!r}")
        if task.dofs != "planar":
            raise ValueError("the search guide is planar (it sweeps along x): TaskConfig.dofs must be 'planar'")
        stiffness = np.asarray(stiffness, dtype=float)
        limit = task.stiffness_limit
        if stiffness.shape != (3,) or not (np.all(stiffness[:2] > 0) and stiffness[2] >= 0
                                          and np.all(stiffness <= limit)):
            raise ValueError(f"stiffness: (k_x, k_y) > 0, k_w ≥ 0, within {limit.tolist()}; got {stiffness.tolist()}")
        if level_k_w > limit[2]:
            raise ValueError(f"level_k_w: must be ≤ {limit[2]}, got {level_k_w}")
        self.task = task
        self.press = float(press_N)
        self.stiffness = stiffness
        self.sweep = SpiralSweep(leg_mm * 1e-3, speed_mm * 1e-3, lead_factor * press_N / stiffness[0],
                                 float(task.step_limit[0]))
        self.inside_fraction = inside_depth_mm / task.hole_depth_mm
        self.pressed_N = float(pressed_N)
        self.orient, self.level = bool(orient), bool(level)
        self.level_k_w = float(level_k_w)
        self.level_rate = math.radians(level_rate_deg)
        self.level_band = level_band_mm * 1e-3
        self.level_steps = level_steps
        self.lever = (0.5 * task.peg_width_mm - task.fillet_mm) * 1e-3
        """Tip to the edge a levelled peg rests on, roughly [m]: converts the tip's depth into a tilt."""
        self.reset()

    # --- dead reckoning --------------------------------------------------------------------------
    def reset(self) -> None:
        """A new episode: the dead-reckoned position is 0 (where the robot believes the hole is)."""
        self.position = 0.0
        """Lateral displacement of the tip since reset [m]: the sum of the Δx entries seen."""
        self.steps = 0
        """New observations seen since reset."""
        self.searching = False
        """The peg has been on the surface outside the hole since it last was inside."""
        self.hole_side = 0.0
        """Sign of m_w at the first contact: the side of the hole (0: no contact yet)."""
        self.sweep.reset()
        self.levelled = not self.level
        self._level_start = 0
        self._recent: list[dict] = []

    def track(self, obs: np.ndarray) -> np.ndarray:
        """Count the Δx of a new observation into ``position``; return the physical observation (13,).

        Every method that takes an observation calls this. An observation seen among the last
        ``RECENT`` counts once however often it is shown (``handles`` then ``act``; a sequence's
        ``observe`` routing the previous state), and ``handles`` answers it as the first time.
        """
        return self._entry(obs)["physical"]

    def _entry(self, obs: np.ndarray) -> dict:
        obs = np.asarray(obs, dtype=float)
        for entry in self._recent:
            if np.array_equal(entry["obs"], obs):
                return entry
        physical = denormalize_obs(obs[:OBS_DIM], self.task)
        self.position += float(physical[OBS_SLICES["dx"]][0])
        self.steps += 1
        entry = {"obs": obs.copy(), "physical": physical, "handles": None}
        self._recent = [*self._recent[1 - self.RECENT:], entry]
        return entry

    # --- the Guide protocol ----------------------------------------------------------------------
    def inside(self, physical: np.ndarray) -> bool:
        """The tip is in the hole: deeper than a peg tilted a few degrees resting beside it can reach."""
        return bool(physical[OBS_SLICES["xi"]][0] > self.inside_fraction)

    def on_surface(self, physical: np.ndarray) -> bool:
        """Pressed on something: f_y < −pressed_N, or the reference below a pose that does not sink."""
        e_y, f_y, dy = physical[1], physical[4], physical[10]
        return bool(f_y < -self.pressed_N or (e_y < -0.1e-3 and abs(dy) < 0.01e-3))

    def handles(self, obs: np.ndarray) -> bool:
        entry = self._entry(obs)
        if entry["handles"] is None:
            entry["handles"] = self._update(entry["physical"])
        return entry["handles"]

    def _update(self, physical: np.ndarray) -> bool:
        """Whether to handle a new observation; notes the first contact."""
        if self.inside(physical):
            self.searching = False
        elif not self.searching and self.on_surface(physical):
            self.searching = True
            if self.hole_side == 0.0:  # the first contact
                self.hole_side = float(np.sign(physical[5]))
                self.sweep.reset(self.hole_side if self.orient and self.hole_side != 0 else 1.0)
                self._level_start = self.steps
                self.levelled = self.levelled or self.hole_side == 0.0
        return self.searching

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.handles(obs)  # the first contact, if this is it
        physical = self.track(obs)
        e = physical[OBS_SLICES["e"]]
        step = self.task.step_limit
        stiffness = self.stiffness.copy()
        dy = -self.press / stiffness[1] - e[1]
        if self.hole_side != 0 and not self._level_done(physical):
            delta = np.array([-e[0], dy, self._level_turn(physical)])
            stiffness[2] = self.level_k_w
        else:
            delta = np.array([self.sweep.step(self.position, e[0]), dy, 0.0])
        return normalize_action(np.concatenate([np.clip(delta, -step, step), stiffness]), self.task)

    def observe(self, s, a, s_next) -> None:
        pass

    def label(self, obs: np.ndarray) -> np.ndarray | None:
        return self.act(obs) if self.handles(obs) else None

    def explores(self, obs: np.ndarray) -> bool:
        """False: its demonstrations are noise-free. With the learner's σ = 0.2 on its actions (k_w 20 ±
        20 N·m/rad, Δw ± 0.4°) a peg overhanging the edge by 1.4 mm tips over past the workspace's 15° in
        9 steps, where the noise-free guide inserts (docs/search.md)."""
        return False

    # --- levelling ---------------------------------------------------------------------------------
    def _level_done(self, physical: np.ndarray) -> bool:
        depth = physical[OBS_SLICES["xi"]][0] * self.task.hole_depth
        if 0 < depth <= self.level_band or self.steps - self._level_start >= self.level_steps:
            self.levelled = True
        return self.levelled

    def _level_turn(self, physical: np.ndarray) -> float:
        """Δw_d [rad] that levels a peg resting beside the hole on the side away from ``hole_side``."""
        depth = physical[OBS_SLICES["xi"]][0] * self.task.hole_depth
        if depth == 0:  # on its low corner, the tip above the mouth: turn the (high) side over the hole down
            return -self.hole_side * self.level_rate
        # on the edge by its bottom face, the side over the hole low: turn that side up by the tilt
        return self.hole_side * min(self.level_rate, (depth - 0.5 * self.level_band) / self.lever)
