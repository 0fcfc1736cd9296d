"""Latency of one MPC act() (model linearization + iLQG) in closed loop on the simulator, H = 1 and H = 5.

Target for H = 1: median ≤ 1 ms, p99 ≤ 5 ms (the robot's cycle is 500 ms).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.planning.settings import EXPLORATION, guide_planner


def main(steps: int = 600) -> None:
    print(f"MPC act() latency (ms), {steps} closed-loop steps, KLMF n = 5, one process")
    print(f"{'horizon':<10}{'median':>8}{'p99':>8}{'max':>8}{'iterations med':>16}")
    for horizon in (1, 5):
        env = PegInHoleEnv()
        mpc = guide_planner(env.task, dataclasses.replace(EXPLORATION, horizon=horizon))
        rng = np.random.default_rng(0)
        obs, _ = env.reset(seed=0)
        times, iterations = [], []
        while len(times) < steps:
            t0 = time.perf_counter()
            action = mpc.act(obs)
            times.append(time.perf_counter() - t0)
            iterations.append(mpc.last_result.iterations)
            action = np.clip(action + rng.normal(0, 0.2, 6), -1, 1)  # MGE's exploration noise
            next_obs, _, terminated, truncated, info = env.step(action)
            mpc.observe(obs, action, next_obs)
            obs = next_obs
            if terminated or truncated:
                obs, _ = env.reset()
                mpc.reset()
        ms = np.array(times) * 1e3
        print(f"H = {horizon:<6}{np.median(ms):8.2f}{np.percentile(ms, 99):8.2f}{ms.max():8.1f}"
              f"{np.median(iterations):16.0f}")


if __name__ == "__main__":
    main()
