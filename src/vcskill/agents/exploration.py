"""What an exploration mechanism is to the training loop (Algorithm 1), and the plain one.

A mechanism decides who acts in a training episode and what it learns from each stored real
transition. The loop calls, per episode, ``on_episode_start(episode)``; per step,
``act(obs, learner)``; after each transition stored in R_DDPG, ``on_stored(s, a, s_next,
learner)``. Three implement it: :class:`ActorExploration` (plain DDPG/TD3/SAC: the learner's
noisy actor acts), :class:`~vcskill.agents.mge.ModelGuidedExploration` (MGE: the MPC on KLMF
acts for the first I episodes) and :class:`~vcskill.agents.imr.ImaginationExploration` (ImR:
the actor acts, imagined rollouts are added to the replay).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Learner(Protocol):
    """The part of the SB3 learner a mechanism may use."""

    def explore(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The learner's exploration action μ(s) + noise (DDPG, TD3) or a SAC sample, in [−1, 1]."""

    def noisy(self, action: np.ndarray) -> np.ndarray:
        """``action`` plus the learner's Gaussian exploration noise, clipped to [−1, 1]."""

    def store_synthetic(self, obs, next_obs, action, reward: float, done: bool) -> None:
        """Add an imagined transition to the synthetic part of the replay."""


class ExplorationMechanism(Protocol):
    name: str

    def on_episode_start(self, episode: int) -> None:
        """Episode ``episode`` (0-based) begins."""

    def act(self, obs: np.ndarray, learner: Learner) -> tuple[np.ndarray, str]:
        """The executed action (6,) and who chose it ('mpc' or 'actor')."""

    def on_stored(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray, learner: Learner) -> int:
        """A real transition entered R_DDPG; returns how many synthetic transitions were added."""

    def expert_label(self, obs: np.ndarray) -> np.ndarray | None:
        """The action a guide would take in a state the actor visited (a DAgger label), or None."""


class ActorExploration:
    """Plain DDPG, TD3, SAC: the learner's own exploration policy acts in every episode."""

    name = "actor"

    def on_episode_start(self, episode: int) -> None:
        pass

    def act(self, obs: np.ndarray, learner: Learner) -> tuple[np.ndarray, str]:
        return learner.explore(obs), "actor"

    def on_stored(self, s, a, s_next, learner: Learner) -> int:
        return 0

    def expert_label(self, obs: np.ndarray) -> None:
        return None
