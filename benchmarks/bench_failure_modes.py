"""Why learned episodes collapse: constant (saturated) actions with σ = 0.2 noise, 6 episodes each.

A downward push with k_w ≈ 0 inserts; the same push that also drags the reference sideways tips
the peg past the 15° workspace limit at the mouth within a few steps (docs/results.md, Fig. 4).
"""

from __future__ import annotations

import math

import numpy as np

from vcskill.env import PegInHoleEnv

#: name -> normalized action [Δx_d, Δy_d, Δw_d, k_x, k_y, k_w]
POLICIES = {
    "push down, k_w = 0": [0, -1, 0, 1, 1, -1],
    "push down, drag −x, k_w = 0": [-1, -1, 0, 1, 1, -1],
    "push down, drag +x, k_w = 0": [1, -1, 0, 0, 0, -1],
    "push down, k = half, k_w = 0": [0, -1, 0, 0, 0, -1],
}


def main(episodes: int = 6) -> None:
    env = PegInHoleEnv()
    rng = np.random.default_rng(0)
    for name, action in POLICIES.items():
        outcomes = []
        for episode in range(episodes):
            env.reset(seed=episode)
            steps = 0
            while True:
                noisy = np.clip(np.array(action, float) + rng.normal(0, 0.2, 6), -1, 1)
                _, _, terminated, truncated, info = env.step(noisy)
                steps += 1
                if terminated or truncated:  # the env truncates at T = 100
                    break
            if info["success"]:
                tag = "inserted"
            elif info["out_of_workspace"]:
                tag = f"out (w {math.degrees(info['pose'][2]):+.0f}°)"
            else:
                tag = "overload" if info["overload"] else "time out"
            outcomes.append(f"{tag} @{steps}")
        print(f"{name:<30} " + ", ".join(outcomes))


if __name__ == "__main__":
    main()
