"""One way to run an episode: the ``Controller`` protocol, ``rollout`` and the start generators.

Every episode in vcskill — a deterministic evaluation, a Table II trial, a scripted baseline, a
Table I collection, a training episode of Algorithm 1, a rendered film — goes through
:func:`rollout`, which returns one :class:`EpisodeOutcome` with one :class:`Ending`.

Starts. :func:`evaluation_starts` gives the fixed starts of the periodic evaluation (tilts evenly
spaced over the training range ±a, so both signs); :func:`table2_starts` gives the Table II
starts: at every tilt magnitude θ, each trial is a **mirror pair** (+θ, o) and (−θ, −o) with a
seeded hidden offset o. The task is mirror-symmetric (x → −x, w → −w), so the pair is the same
problem seen in a mirror: a policy that has learned the skill inserts from both; results are
reported per sign and together (docs/task.md, "Table II starts").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Protocol

import numpy as np

from vcskill.task import D4_MATRICES, TaskConfig, denormalize_action


class Ending(StrEnum):
    """How an episode ended (the first that applies, in this order)."""

    SUCCESS = "success"
    OVERLOAD = "overload"
    OUT_OF_WORKSPACE = "out of workspace"
    SIM_ERROR = "sim error"
    TIME_OUT = "time out"
    """T steps (or the caller's ``max_steps``) without any of the above."""


def ending_of(info: dict) -> Ending:
    """The ending an env's last ``info`` reports."""
    if info["success"]:
        return Ending.SUCCESS
    if info["overload"]:
        return Ending.OVERLOAD
    if info["out_of_workspace"]:
        return Ending.OUT_OF_WORKSPACE
    if info["sim_error"]:
        return Ending.SIM_ERROR
    return Ending.TIME_OUT


class Controller(Protocol):
    """Anything that acts in the env: scripted baselines, the MPC, a trained policy, a learner.

    ``act`` returns a *normalized* action (6,) in [−1, 1] (the registered env's space);
    :func:`rollout` converts it for an env with ``normalized=False``.
    """

    def reset(self) -> None:
        """A new episode begins (called after ``env.reset``)."""

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        """The action for observation ``obs`` (13,) and the env's latest ``info``."""


class PolicyController:
    """A stateless policy ``obs -> normalized action`` (a trained actor) as a Controller."""

    def __init__(self, policy: Callable[[np.ndarray], np.ndarray]):
        self.policy = policy

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        return np.clip(np.asarray(self.policy(obs), dtype=np.float32), -1.0, 1.0)


@dataclass(frozen=True)
class Start:
    """A fresh start: initial tilt e_w and hidden lateral hole offset; for a spatial task also the tilt's
    direction, the hole's z offset and the square peg's yaw (PegInHoleEnv reset options; None: planar)."""

    angle_deg: float
    offset_mm: float
    direction_deg: float | None = None
    offset_z_mm: float | None = None
    yaw_deg: float | None = None

    def options(self) -> dict:
        options = {"angle_deg": float(self.angle_deg), "offset_mm": float(self.offset_mm)}
        for name in ("direction_deg", "offset_z_mm", "yaw_deg"):
            if getattr(self, name) is not None:
                options[name] = float(getattr(self, name))
        return options

    def mirrored(self) -> Start:
        """The same start seen in the mirror x → −x (w → −w; spatial: tilt θ at φ becomes −θ at −φ, the yaw
        flips, the z offset stays)."""
        if self.direction_deg is None:
            return Start(-self.angle_deg, -self.offset_mm)
        return Start(-self.angle_deg, -self.offset_mm, -self.direction_deg, self.offset_z_mm,
                     None if self.yaw_deg is None else -self.yaw_deg)


def transform_start(options: dict, element: str) -> dict:
    """The spatial reset ``options`` (angle_deg, direction_deg, offset_mm, offset_z_mm, yaw_deg; all given)
    seen through the D4 element named ``element`` (vcskill.agents.symmetry.D4_MATRICES): with Q the element's
    map of (x, z), the offset becomes Q o, the tilt direction Q e (θ kept: conjugating R_a(θ) by an
    improper G gives R_{Ga}(−θ) with Ga = −(Ge × ŷ), the same tilt about Ge × ŷ), the yaw det(Q) ψ."""
    Q = np.array(D4_MATRICES[element], dtype=float)
    phi = math.radians(options["direction_deg"])
    e = Q @ np.array([math.cos(phi), math.sin(phi)])
    offset = Q @ np.array([options["offset_mm"], options["offset_z_mm"]])
    out = dict(options, direction_deg=math.degrees(math.atan2(e[1], e[0])), offset_mm=float(offset[0]),
               offset_z_mm=float(offset[1]))
    if "yaw_deg" in options:
        out["yaw_deg"] = float(round(np.linalg.det(Q))) * options["yaw_deg"]
    return out


@dataclass(frozen=True)
class Step:
    """One transition as ``on_step`` sees it; ``t`` counts from 0."""

    t: int
    obs: np.ndarray
    action: np.ndarray
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    info: dict


@dataclass(frozen=True)
class EpisodeOutcome:
    """One episode, however it was run."""

    angle_deg: float
    """Initial tilt (as the reset reported it; a recovered start keeps the pose it had)."""
    offset_mm: float
    """Hidden lateral hole offset."""
    ending: Ending
    steps: int
    episode_return: float
    peak_wrench: tuple[float, float, float]
    """Largest |f_x| [N], |f_y| [N], |m_w| [N·m] seen during the episode (settling included)."""
    depth_mm: float
    """Insertion depth at the end."""
    first_overload_depth_mm: float | None
    """Depth at the first overload (None: none)."""
    start_kind: str
    """'fresh' or 'recovered' (LPPR recovery at the reset, ``on_overload="recover"``)."""
    reset_info: dict
    final_info: dict

    @property
    def success(self) -> bool:
        return self.ending is Ending.SUCCESS

    @property
    def overload(self) -> bool:
        return self.ending is Ending.OVERLOAD

    @property
    def out_of_workspace(self) -> bool:
        return self.ending is Ending.OUT_OF_WORKSPACE

    def as_dict(self) -> dict:
        """JSON-friendly summary (the sweep caches Table II trials in this form)."""
        return {"angle_deg": self.angle_deg, "offset_mm": self.offset_mm, "success": self.success,
                "outcome": self.ending.value, "steps": self.steps, "depth_mm": self.depth_mm,
                "peak_wrench": list(self.peak_wrench)}


def rollout(env, controller: Controller, start: Start | None = None, *, seed: int | None = None,
            on_step: Callable[[Step], None] | None = None, max_steps: int | None = None) -> EpisodeOutcome:
    """Run one episode of ``controller`` in ``env`` and classify how it ended.

    start: a fresh start (None: the env's own draw, or its LPPR-recovered state after an
    overload). seed: passed to ``env.reset``. on_step: called after every step with its
    :class:`Step`. max_steps: stop earlier than the env's T (the ending is then a time-out).
    """
    obs, info = env.reset(seed=seed, options=None if start is None else start.options())
    reset_info = info
    controller.reset()
    normalized = getattr(env.unwrapped, "normalized", True)
    task = env.unwrapped.task
    peak = np.abs(np.asarray(info["wrench"], dtype=float))
    total, t = 0.0, 0
    first_overload_depth = None
    while True:
        action = np.asarray(controller.act(obs, info))
        env_action = action if normalized else denormalize_action(action, task)
        next_obs, reward, terminated, truncated, info = env.step(env_action)
        total += reward
        peak = np.maximum(peak, info["peak_wrench"])
        if info["overload"] and first_overload_depth is None:
            first_overload_depth = float(info["depth_mm"])
        if on_step is not None:
            on_step(Step(t, obs, action, float(reward), next_obs, bool(terminated), bool(truncated), info))
        t += 1
        obs = next_obs
        if terminated or truncated or (max_steps is not None and t >= max_steps):
            break
    return EpisodeOutcome(
        angle_deg=float(reset_info.get("angle_deg", start.angle_deg if start else 0.0)),
        offset_mm=float(reset_info.get("offset_mm", start.offset_mm if start else 0.0)),
        ending=ending_of(info), steps=t, episode_return=float(total),
        peak_wrench=tuple(float(p) for p in peak), depth_mm=float(info["depth_mm"]),
        first_overload_depth_mm=first_overload_depth, start_kind=reset_info.get("start", "fresh"),
        reset_info=reset_info, final_info=info,
    )


# --- starts ----------------------------------------------------------------------------------
def evaluation_starts(task: TaskConfig, count: int) -> list[Start]:
    """``count`` fixed starts over the training range, the same for every run (periodic evaluation).

    Tilts evenly spaced on [−a, a] (a = train_angle_range_deg: both signs), offsets evenly spaced
    on [−r, r] and paired with the tilts in a fixed shuffled order, so tilt and offset are not
    correlated.
    """
    a, r = task.train_angle_range_deg, task.hole_offset_range_mm
    if task.dofs == "spatial":
        return _spatial_evaluation_starts(task, count)
    if count == 1:
        return [Start(0.0, 0.0)]
    angles = np.linspace(-a, a, count)
    offsets = np.linspace(-r, r, count)[np.random.default_rng(20190101).permutation(count)]
    return [Start(float(x), float(y)) for x, y in zip(angles, offsets, strict=True)]


def _spatial_evaluation_starts(task: TaskConfig, count: int) -> list[Start]:
    """The spatial evaluation starts: signed tilts evenly spaced on [−a, a], tilt directions evenly spaced on
    [0°, 180°) (with the sign: every direction), both offsets and the square peg's yaw evenly spaced on their
    ranges, each paired in its own fixed shuffled order."""
    a, r, y = task.train_angle_range_deg, task.hole_offset_range_mm, task.yaw_range_deg
    square = task.shape == "square"
    if count == 1:
        return [Start(0.0, 0.0, 0.0, 0.0, 0.0 if square else None)]
    rng = np.random.default_rng(20190101)
    angles = np.linspace(-a, a, count)
    offsets = np.linspace(-r, r, count)[rng.permutation(count)]
    directions = np.linspace(0.0, 180.0, count, endpoint=False)[rng.permutation(count)]
    offsets_z = np.linspace(-r, r, count)[rng.permutation(count)]
    yaws = np.linspace(-y, y, count)[rng.permutation(count)]
    return [Start(float(angles[i]), float(offsets[i]), float(directions[i]), float(offsets_z[i]),
                  float(yaws[i]) if square else None) for i in range(count)]


def direction_starts(task: TaskConfig, angles: Sequence[float], directions: int, trials: int,
                     seed: int) -> list[Start]:
    """Held-out spatial starts per tilt direction: for each tilt magnitude θ > 0 in ``angles`` and each of
    ``directions`` evenly spaced directions φ_k = k · 360°/``directions``, ``trials`` seeded lateral hole
    offsets (both horizontal directions, U(−r, r)) and, for the square peg, yaws. A tilt −θ at φ is +θ at
    φ + 180°, so the directions carry the sign; 0° has no direction and is not drawn."""
    if task.dofs != "spatial":
        raise ValueError("direction_starts: a planar task has one tilt axis; use table2_starts")
    if directions < 1 or trials < 1:
        raise ValueError(f"directions and trials: must be ≥ 1, got {directions} and {trials}")
    if any(not a > 0 for a in angles):
        raise ValueError(f"angles: give tilt magnitudes > 0 (0° has no direction), got {list(angles)}")
    rng = np.random.default_rng(seed)
    r, y = task.hole_offset_range_mm, task.yaw_range_deg
    starts = []
    for angle in angles:
        for k in range(directions):
            for _ in range(trials):
                offset, offset_z = rng.uniform(-r, r, size=2)
                yaw = float(rng.uniform(-y, y)) if task.shape == "square" else None
                starts.append(Start(float(angle), float(offset), 360.0 * k / directions, float(offset_z), yaw))
    return starts


def table2_starts(task: TaskConfig, angles: Sequence[float], trials: int, seed: int) -> list[Start]:
    """Table II starts: for each tilt magnitude θ in ``angles`` and each of ``trials`` seeded hidden
    offsets o ~ U(−r, r), the mirror pair (+θ, o), (−θ, −o). 2 · trials starts per angle."""
    if trials < 1:
        raise ValueError(f"trials: must be ≥ 1, got {trials}")
    if any(a < 0 for a in angles):
        raise ValueError(f"angles: give tilt magnitudes ≥ 0 (both signs are tested), got {list(angles)}")
    rng = np.random.default_rng(seed)
    starts = []
    r = task.hole_offset_range_mm
    for angle in angles:
        if task.dofs == "spatial":  # a random tilt direction, both offsets and (square) the yaw per trial
            for offset, direction, offset_z, yaw in zip(
                    rng.uniform(-r, r, size=trials), rng.uniform(0.0, 180.0, size=trials),
                    rng.uniform(-r, r, size=trials), rng.uniform(-task.yaw_range_deg, task.yaw_range_deg, trials),
                    strict=True):
                start = Start(float(angle), float(offset), float(direction), float(offset_z),
                              float(yaw) if task.shape == "square" else None)
                starts += [start, start.mirrored()]
            continue
        for offset in rng.uniform(-r, r, size=trials):
            start = Start(float(angle), float(offset))
            starts += [start, start.mirrored()]
    return starts
