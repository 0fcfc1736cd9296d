"""Diagnostics of a stuck learner (issue 11): actor saturation and Q against the Monte-Carlo return."""

from __future__ import annotations

import numpy as np
import torch as th


def actor_saturation(model, obs: np.ndarray, threshold: float = 0.95) -> np.ndarray:
    """Share of the actor's outputs beyond |threshold|, per action dimension, on observations (N, 13)."""
    from vcskill.agents.algorithms import policy_actions

    actions = policy_actions(model, np.asarray(obs, dtype=np.float32), deterministic=True)
    return np.mean(np.abs(actions) > threshold, axis=0)


def q_at(model, obs: np.ndarray, actions: np.ndarray | None = None) -> np.ndarray:
    """Q1(s, a) of the learner's critic (a = μ(s) if not given), for (N, 13) observations."""
    with th.no_grad():
        s = th.as_tensor(np.asarray(obs, dtype=np.float32))
        a = model.actor(s) if actions is None else th.as_tensor(np.asarray(actions, dtype=np.float32))
        return model.critic.q1_forward(s, a).numpy()[:, 0]


def q_vs_return(model, policy, env, starts, gamma: float) -> tuple[float, float]:
    """(mean Q(s_0, μ(s_0)), mean discounted Monte-Carlo return) of deterministic episodes from ``starts``."""
    qs, returns = [], []
    for i, (angle, offset) in enumerate(starts):
        obs, _ = env.reset(seed=i, options={"angle_deg": angle, "offset_mm": offset})
        qs.append(float(q_at(model, obs[None])[0]))
        total, discount = 0.0, 1.0
        while True:
            obs, reward, terminated, truncated, _ = env.step(np.asarray(policy(obs), dtype=np.float32))
            total += discount * reward
            discount *= gamma
            if terminated or truncated:
                break
        returns.append(total)
    return float(np.mean(qs)), float(np.mean(returns))
