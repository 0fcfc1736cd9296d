"""Imagination rollouts (ImR, Gu et al. 2016), the model-based baseline of the paper's Fig. 4.

After each stored real transition, ``rollouts_per_step`` synthetic on-policy rollouts of up to
``length`` steps start from one of the last ``start_window`` real states of the episode and
follow the current policy (plus the learner's exploration noise) under the KLMF model's mean
prediction. Each imagined step is scored by eqs. (10, 11) on the predicted state
(:func:`synthetic_reward`, the same ``vcskill.reward`` functions the env uses) and a rollout
ends where the prediction is terminal (ξ > 0.98 or an overload). The transitions go to the
synthetic part of the :class:`~vcskill.agents.replay.MixedReplayBuffer`, which mixes them into
every minibatch at ``imr_ratio``. The model is fed the stored real transitions and emptied at
each episode, as in MGE.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import numpy as np

from vcskill.models import KalmanLocalModel
from vcskill.models.base import LocalModel
from vcskill.reward import is_overload, reward_terms, terminal_reward
from vcskill.task import TaskConfig, denormalize_action, denormalize_obs


def synthetic_reward(next_obs: np.ndarray, action: np.ndarray, task: TaskConfig) -> tuple[float, bool]:
    """(r, terminal) of eqs. (10, 11) for a normalized predicted state s' (4n+1,) and action a (2n,).

    Δy_{t+1} and f_{t+1} come from s', k_t from a. Success: ξ' > 0.98 without overload; overload:
    any |f'_i| > f^Lmt_i. Leaving the workspace is not predictable from s (no position in it).
    """
    s_next = denormalize_obs(next_obs, task)
    physical = denormalize_action(action, task)
    force = s_next[task.obs_slices["f"]]
    overload = bool(is_overload(force, task).any())
    success = bool(s_next[task.xi_index] > task.success_depth_fraction) and not overload
    terms = reward_terms(float(s_next[task.dy_index]), force, physical[task.n_dof:], task)  # eq. (10)
    reward = sum(terms.values()) + terminal_reward(success, overload, False)  # eq. (11)
    return float(reward), success or overload


class ImaginationRollouts:
    """Generate synthetic transitions under a LocalModel with the current policy.

    task: TaskConfig (reward, limits). policy: ``policy(obs (13,)) -> action (6,)`` in [−1, 1],
    exploration included (the training loop passes its noisy actor). sink:
    ``sink(obs, next_obs, action, reward, done)`` receives each transition. rng: picks start
    states. model: the LocalModel (default KLMF with n = ``model_n``).
    """

    def __init__(self, task: TaskConfig, *, length: int = 5, rollouts_per_step: int = 1, start_window: int = 5,
                 model_n: int = 5, rng: np.random.Generator, model: LocalModel | None = None):
        if length < 1 or rollouts_per_step < 0 or start_window < 1:
            raise ValueError("length and start_window must be ≥ 1, rollouts_per_step ≥ 0")
        self.task = task
        self.length = int(length)
        self.rollouts_per_step = int(rollouts_per_step)
        self.model = model if model is not None else KalmanLocalModel(task, n=model_n)
        self.rng = rng
        self.recent: deque[np.ndarray] = deque(maxlen=int(start_window))
        self.generated = 0
        """Synthetic transitions generated so far."""

    def reset(self, first_obs: np.ndarray) -> None:
        """New episode: empty R_fitting and the start-state window, which begins with s_1."""
        self.model.reset()
        self.recent.clear()
        self.recent.append(np.asarray(first_obs, dtype=float).copy())

    def observe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """A stored real transition: feed the model, remember s_next as a start state."""
        self.model.update(s, a, s_next)
        self.recent.append(np.asarray(s_next, dtype=float).copy())

    def rollout(self, start: np.ndarray, policy: Callable[[np.ndarray], np.ndarray], sink) -> int:
        """One imagined rollout from ``start``; returns its length."""
        s = np.asarray(start, dtype=float)
        for step in range(self.length):
            a = np.clip(np.asarray(policy(s), dtype=float), -1.0, 1.0)
            s_next, _ = self.model.predict(s, a)
            if not np.all(np.isfinite(s_next)):
                return step
            reward, done = synthetic_reward(s_next, a, self.task)
            sink(s, s_next, a, reward, done)
            self.generated += 1
            if done:
                return step + 1
            s = s_next
        return self.length

    def generate(self, policy: Callable[[np.ndarray], np.ndarray], sink) -> int:
        """``rollouts_per_step`` rollouts from random recent real states; returns transitions made."""
        made = 0
        for _ in range(self.rollouts_per_step):
            start = self.recent[int(self.rng.integers(len(self.recent)))]
            made += self.rollout(start, policy, sink)
        return made


class ImaginationExploration:
    """ImR as the training loop's exploration mechanism: the learner's actor acts in every
    episode; after each stored real transition the rollouts of ``imagination`` are generated
    with the learner's noisy actor (drawing its noise from the imagination's own RNG) and stored
    as synthetic transitions."""

    name = "imr"

    def __init__(self, imagination: ImaginationRollouts):
        self.imagination = imagination
        self._episode_begins = False

    def on_episode_start(self, episode: int) -> None:
        self._episode_begins = True

    def act(self, obs: np.ndarray, learner) -> tuple[np.ndarray, str]:
        if self._episode_begins:
            # R_fitting ← ∅; the start-state window begins with s_1, the episode's first state
            self.imagination.reset(obs)
            self._episode_begins = False
        return learner.explore(obs), "actor"

    def on_stored(self, s, a, s_next, learner) -> int:
        imagination = self.imagination
        imagination.observe(s, a, s_next)
        return imagination.generate(lambda state: learner.explore(state, imagination.rng), learner.store_synthetic)

    def expert_label(self, obs: np.ndarray) -> None:
        return None
