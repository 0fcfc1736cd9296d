"""Deterministic evaluation of a policy: fixed starts, noise-free actions, success and wrench.

Used by the training loop (every ``eval_every`` episodes on ``eval_starts`` fixed starts from the
training range, DESIGN.md "Fig. 4") and by ``vcskill evaluate`` (success per initial angle,
Table II). Every episode starts fresh at a given (tilt, lateral hole offset) with the env
reseeded, so an evaluation does not depend on what ran before it, and it uses its own env, so
it does not disturb training.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.task import TaskConfig

Policy = Callable[[np.ndarray], np.ndarray]
"""A deterministic policy: normalized observation (13,) -> normalized action (6,)."""


@dataclass(frozen=True)
class EpisodeOutcome:
    """One deterministic episode."""

    angle_deg: float
    offset_mm: float
    success: bool
    overload: bool
    out_of_workspace: bool
    steps: int
    episode_return: float
    peak_wrench: tuple[float, float, float]
    """Largest |f_x| [N], |f_y| [N], |m_w| [N·m] seen during the episode (settling included)."""


@dataclass(frozen=True)
class AngleSummary:
    """The trials at one initial tilt."""

    angle_deg: float
    trials: int
    success_rate: float
    mean_steps_to_insert: float | None
    """Mean steps of the successful trials (None if none succeeded)."""
    overload_rate: float
    out_of_workspace_rate: float
    timeout_rate: float
    """Share of trials that neither succeeded nor ended early (T steps)."""
    peak_wrench: tuple[float, float, float]
    """Largest |f_x|, |f_y| [N], |m_w| [N·m] over all trials."""


def run_episode(policy: Policy, env: PegInHoleEnv, angle_deg: float, offset_mm: float, seed: int = 0) -> EpisodeOutcome:
    """One noise-free episode from a fresh start at (angle_deg, offset_mm)."""
    obs, info = env.reset(seed=seed, options={"angle_deg": float(angle_deg), "offset_mm": float(offset_mm)})
    peak = np.abs(np.asarray(info["wrench"], dtype=float))
    total, steps = 0.0, 0
    while True:
        action = np.clip(np.asarray(policy(obs), dtype=np.float32), -1.0, 1.0)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        total += reward
        peak = np.maximum(peak, info["peak_wrench"])
        if terminated or truncated:
            break
    return EpisodeOutcome(
        angle_deg=float(angle_deg), offset_mm=float(offset_mm), success=bool(info["success"]),
        overload=bool(info["overload"]), out_of_workspace=bool(info["out_of_workspace"]), steps=steps,
        episode_return=float(total),
        peak_wrench=tuple(float(p) for p in peak),
    )


def fixed_starts(task: TaskConfig, count: int) -> list[tuple[float, float]]:
    """``count`` (angle_deg, offset_mm) spread over the training range, the same for every run.

    Tilts evenly spaced on [−a, a] (a = train_angle_range_deg), offsets evenly spaced on [−r, r]
    and paired with the tilts in a fixed shuffled order, so tilt and offset are not correlated.
    """
    a, r = task.train_angle_range_deg, task.hole_offset_range_mm
    if count == 1:
        return [(0.0, 0.0)]
    angles = np.linspace(-a, a, count)
    offsets = np.linspace(-r, r, count)[np.random.default_rng(20190101).permutation(count)]
    return [(float(x), float(y)) for x, y in zip(angles, offsets, strict=True)]


def trial_offsets(task: TaskConfig, trials: int) -> list[float]:
    """Lateral hole offsets of the trials at one angle: evenly spaced on [−r, r] (0 for one trial)."""
    r = task.hole_offset_range_mm
    return [0.0] if trials == 1 else [float(x) for x in np.linspace(-r, r, trials)]


def evaluate_starts(policy: Policy, env: PegInHoleEnv, starts: Sequence[tuple[float, float]]) -> list[EpisodeOutcome]:
    """One deterministic episode per (angle_deg, offset_mm) start."""
    return [run_episode(policy, env, angle, offset, seed=i) for i, (angle, offset) in enumerate(starts)]


def summarize(angle_deg: float, outcomes: Sequence[EpisodeOutcome]) -> AngleSummary:
    successes = [o for o in outcomes if o.success]
    peak = np.max([o.peak_wrench for o in outcomes], axis=0)
    return AngleSummary(
        angle_deg=float(angle_deg),
        trials=len(outcomes),
        success_rate=len(successes) / len(outcomes),
        mean_steps_to_insert=float(np.mean([o.steps for o in successes])) if successes else None,
        overload_rate=sum(o.overload for o in outcomes) / len(outcomes),
        out_of_workspace_rate=sum(o.out_of_workspace for o in outcomes) / len(outcomes),
        timeout_rate=sum(not (o.success or o.overload or o.out_of_workspace) for o in outcomes) / len(outcomes),
        peak_wrench=tuple(float(p) for p in peak),
    )


def evaluate_angles(policy: Policy, task: TaskConfig, angles: Sequence[float], trials: int,
                    env: PegInHoleEnv | None = None) -> list[AngleSummary]:
    """Success rate, steps to insert and peak wrench per initial tilt (Table II protocol)."""
    if trials < 1:
        raise ValueError(f"trials: must be ≥ 1, got {trials}")
    env = env or PegInHoleEnv(task)
    offsets = trial_offsets(task, trials)
    results = []
    for angle in angles:
        outcomes = evaluate_starts(policy, env, [(angle, offset) for offset in offsets])
        results.append(summarize(angle, outcomes))
    return results
