"""Success rate against the initial angle error e_w (the protocol of the paper's Table II).

One deterministic trial per controller per angle: the sign of e_w and the hidden lateral hole
offset are drawn from a seeded generator, so every method meets the same starts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.task import TaskConfig

#: The paper's Table II (None: not reported, "-").
PAPER_TABLE2 = {
    "DDPG-MGE": (1.0, 1.0, 1.0, 1.0, 0.9, 0.8, 0.5, 0.5, 0.2, 0.0),
    "DDPG-ImR": (1.0, 1.0, 0.9, 0.9, 0.8, 0.5, 0.2, 0.1, 0.0, None),
    "DDPG": (1.0, 1.0, 1.0, 0.9, 0.8, 0.6, 0.2, 0.0, None, None),
}
ANGLES_DEG = tuple(range(10))


@dataclass(frozen=True)
class Start:
    angle_deg: float
    offset_mm: float


def seeded_starts(task: TaskConfig, angles: Sequence[float], trials: int, seed: int) -> list[list[Start]]:
    """starts[i][j]: trial j at angle i — a random sign and a hidden offset within ±0.5 mm."""
    rng = np.random.default_rng(seed)
    starts = []
    for angle in angles:
        signs = rng.choice([-1.0, 1.0], size=trials)
        offsets = rng.uniform(-task.hole_offset_range_mm, task.hole_offset_range_mm, size=trials)
        starts.append([Start(float(s * angle), float(o)) for s, o in zip(signs, offsets, strict=True)])
    return starts


def run_trial(env: PegInHoleEnv, act: Callable[[np.ndarray, dict], np.ndarray], start: Start,
              reset: Callable[[], None] | None = None) -> dict:
    """One episode from a fixed start; ``act(obs, info)`` returns an action of the env's space."""
    obs, info = env.reset(options={"angle_deg": start.angle_deg, "offset_mm": start.offset_mm})
    if reset is not None:
        reset()
    peak = np.zeros(3)
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs, info))
        steps += 1
        peak = np.maximum(peak, info["peak_wrench"])  # during settling, as `vcskill evaluate` reports
        if terminated or truncated:
            break
    if info["success"]:
        outcome = "success"
    elif info["overload"]:
        outcome = "overload"
    elif info["out_of_workspace"]:
        outcome = "out of workspace"
    else:
        outcome = "sim error" if info["sim_error"] else "time out"
    return {"angle_deg": start.angle_deg, "offset_mm": start.offset_mm, "success": bool(info["success"]),
            "outcome": outcome, "steps": steps, "depth_mm": info["depth_mm"], "peak_wrench": peak.tolist()}


def success_by_angle(trials: list[dict]) -> dict[float, float]:
    """Share of successful trials per |e_w|."""
    by_angle: dict[float, list[bool]] = {}
    for t in trials:
        by_angle.setdefault(abs(t["angle_deg"]), []).append(t["success"])
    return {a: float(np.mean(v)) for a, v in sorted(by_angle.items())}
