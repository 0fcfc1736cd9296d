"""Deterministic evaluation of a policy: fixed starts, noise-free actions, success and wrench.

Used by the training loop (every ``eval_every`` episodes on ``eval_starts`` fixed starts of the
training range, ``vcskill.rollout.evaluation_starts``) and by ``vcskill evaluate`` (success per
signed initial angle on the Table II starts, ``vcskill.rollout.table2_starts``, and in a spatial task
per tilt direction, ``vcskill.rollout.direction_starts``). Every episode
starts fresh, and an evaluation uses its own env, so it does not disturb training.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.rollout import Ending, EpisodeOutcome, PolicyController, Start, direction_starts, rollout, table2_starts
from vcskill.task import TaskConfig

Policy = Callable[[np.ndarray], np.ndarray]
"""A deterministic policy: normalized observation (13,) -> normalized action (6,)."""


@dataclass(frozen=True)
class AngleSummary:
    """The trials at one signed initial tilt."""

    angle_deg: float
    trials: int
    success_rate: float
    mean_steps_to_insert: float | None
    """Mean steps of the successful trials (None if none succeeded)."""
    overload_rate: float
    out_of_workspace_rate: float
    timeout_rate: float
    """Share of trials that ran out of steps (T) without any other ending."""
    sim_error_rate: float
    peak_wrench: tuple[float, float, float]
    """Largest |f_x|, |f_y| [N], |m_w| [N·m] over all trials."""


def evaluate_starts(policy: Policy, env: PegInHoleEnv, starts: Sequence[Start], on_step=None
                    ) -> list[EpisodeOutcome]:
    """One deterministic episode per start (the env reseeded with the start's index); ``on_step``
    as in :func:`~vcskill.rollout.rollout`."""
    controller = PolicyController(policy)
    return [rollout(env, controller, start, seed=i, on_step=on_step) for i, start in enumerate(starts)]


def summarize(angle_deg: float, outcomes: Sequence[EpisodeOutcome]) -> AngleSummary:
    successes = [o for o in outcomes if o.success]
    peak = np.max([o.peak_wrench for o in outcomes], axis=0)

    def rate(ending: Ending) -> float:
        return sum(o.ending is ending for o in outcomes) / len(outcomes)

    return AngleSummary(
        angle_deg=float(angle_deg),
        trials=len(outcomes),
        success_rate=len(successes) / len(outcomes),
        mean_steps_to_insert=float(np.mean([o.steps for o in successes])) if successes else None,
        overload_rate=rate(Ending.OVERLOAD),
        out_of_workspace_rate=rate(Ending.OUT_OF_WORKSPACE),
        timeout_rate=rate(Ending.TIME_OUT),
        sim_error_rate=rate(Ending.SIM_ERROR),
        peak_wrench=tuple(float(p) for p in peak),
    )


def evaluate_angles(policy: Policy, task: TaskConfig, angles: Sequence[float], trials: int, seed: int = 0,
                    env: PegInHoleEnv | None = None) -> list[AngleSummary]:
    """Success rate, steps to insert and peak wrench per *signed* initial tilt (Table II protocol).

    ``angles`` are tilt magnitudes; each is tested at +θ and −θ on ``trials`` mirror pairs of
    seeded hidden offsets. Returns one summary per signed angle, +θ before −θ (0° once, with
    both halves of its pairs).
    """
    env = env or PegInHoleEnv(task)
    outcomes = evaluate_starts(policy, env, table2_starts(task, angles, trials, seed))
    results = []
    for angle in angles:
        for signed in ((angle, -angle) if angle else (0.0,)):
            mine = [o for o in outcomes if o.angle_deg == signed]
            results.append(summarize(signed, mine))
    return results


def evaluate_directions(policy: Policy, task: TaskConfig, angles: Sequence[float], directions: int, trials: int,
                        seed: int = 0, env: PegInHoleEnv | None = None) -> dict[tuple[float, float], AngleSummary]:
    """Spatial tasks: the trials per (tilt magnitude θ, tilt direction φ) on the held-out starts of
    :func:`~vcskill.rollout.direction_starts` (``directions`` evenly spaced φ, ``trials`` seeded offsets each)."""
    env = env or PegInHoleEnv(task)
    starts = direction_starts(task, angles, directions, trials, seed)
    groups: dict[tuple[float, float], list[EpisodeOutcome]] = {}
    for start, outcome in zip(starts, evaluate_starts(policy, env, starts), strict=True):
        groups.setdefault((start.angle_deg, start.direction_deg), []).append(outcome)
    return {key: summarize(key[0], outcomes) for key, outcomes in groups.items()}
