"""Success rate against the initial angle error e_w (the protocol of the paper's Table II).

Every controller meets the starts of :func:`vcskill.rollout.table2_starts`: at each tilt
magnitude θ, mirror pairs (+θ, o) and (−θ, −o) with seeded hidden offsets, so every method meets
the same starts and both signs of tilt are tested. Trials are stored as
``EpisodeOutcome.as_dict()``; :func:`success_by_angle` reports them per |θ| (the per-sign
table is ``vcskill.experiments.analysis``'s).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import make_baseline
from vcskill.rollout import Controller, rollout, table2_starts

#: The paper's Table II (None: not reported, "-").
PAPER_TABLE2 = {
    "DDPG-MGE": (1.0, 1.0, 1.0, 1.0, 0.9, 0.8, 0.5, 0.5, 0.2, 0.0),
    "DDPG-ImR": (1.0, 1.0, 0.9, 0.9, 0.8, 0.5, 0.2, 0.1, 0.0, None),
    "DDPG": (1.0, 1.0, 1.0, 0.9, 0.8, 0.6, 0.2, 0.0, None, None),
}
ANGLES_DEG = tuple(range(10))
TABLE2_SEED_OFFSET = 10_000
"""Run r meets the Table II starts of seed TABLE2_SEED_OFFSET + r, whatever its method."""


def table2_trials(env, controller: Controller, angles: Sequence[float], trials: int, seed: int) -> list[dict]:
    """Deterministic trials of ``controller`` on the Table II starts (2 · trials per angle)."""
    return [rollout(env, controller, start).as_dict() for start in table2_starts(env.unwrapped.task, angles,
                                                                                 trials, seed)]


def success_by_angle(trials: list[dict]) -> dict[float, float]:
    """Share of successful trials per |e_w| (both signs together)."""
    by_angle: dict[float, list[bool]] = {}
    for t in trials:
        by_angle.setdefault(abs(t["angle_deg"]), []).append(t["success"])
    return {a: float(np.mean(v)) for a, v in sorted(by_angle.items())}


def baseline_job(params: dict, out_dir) -> dict:
    """Sweep job: a non-learned controller on the starts the learned runs 0…runs−1 meet in Table II."""
    env = PegInHoleEnv()
    controller = make_baseline(params["name"], env.task)
    angles = params.get("angles", ANGLES_DEG)
    trials = []
    for run in range(int(params["runs"])):
        trials += table2_trials(env, controller, angles, 1, TABLE2_SEED_OFFSET + run)
    return {"name": params["name"], "trials": trials}


def baseline_trials(name: str, trials: int = 10, seed: int = 0, angles=ANGLES_DEG) -> list[dict]:
    """``trials`` mirror pairs per angle of one of ``BASELINES``."""
    env = PegInHoleEnv()
    return table2_trials(env, make_baseline(name, env.task), angles, trials, seed)
