"""Milliseconds per control step (settle included), one process: random policy and recovery heuristic.

Target (issue): median ≤ 2 ms. Prints figures; not a test.
"""

from __future__ import annotations

import time

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import RecoveryHeuristic


def time_policy(env, policy, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, int]:
    """Step times [ms], substeps per step, and how many steps ended in a simulation error."""
    obs, info = env.reset(seed=seed)
    times, substeps, errors = [], [], 0
    while len(times) < steps:
        action = policy(obs, info)
        t0 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        times.append(time.perf_counter() - t0)
        substeps.append(info["substeps"])
        errors += info["sim_error"] is not None
        if terminated or truncated:
            obs, info = env.reset()
            if hasattr(policy, "reset"):
                policy.reset()
    return np.array(times) * 1e3, np.array(substeps), errors


def main(steps: int = 2000) -> None:
    env = PegInHoleEnv()
    rng = np.random.default_rng(0)
    heuristic = RecoveryHeuristic(env.task)

    class Heuristic:
        def __call__(self, obs, info):
            return heuristic.act(obs, info)

        def reset(self):
            heuristic.reset()

    print(f"control step (ms), {steps} steps each, one process")
    print(f"{'policy':<22}{'median':>8}{'p95':>8}{'max':>8}{'substeps med':>14}{'p95':>6}{'sim errors':>12}")
    for name, policy in [("random", lambda o, i: rng.uniform(-1, 1, 6)), ("recovery heuristic", Heuristic())]:
        ms, sub, errors = time_policy(env, policy, steps)
        print(f"{name:<22}{np.median(ms):8.2f}{np.percentile(ms, 95):8.2f}{ms.max():8.1f}"
              f"{np.median(sub):14.0f}{np.percentile(sub, 95):6.0f}{errors:12d}")


if __name__ == "__main__":
    main()
