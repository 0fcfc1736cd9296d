"""Model-guided exploration (MGE, paper §III.B and Algorithm 1).

For the first I episodes the executed action is π^MPC(s_t) — a one-step box-constrained iLQG on
the KLMF local model — plus the learner's Gaussian noise; afterwards the learner's own policy
acts. The KLMF fitting buffer R_fitting is fed with every transition that is stored for the
learner (never one taken while LPPR acted) and emptied at the start of each episode.
"""

from __future__ import annotations

import numpy as np

from vcskill.models import KalmanLocalModel
from vcskill.planning import MPCPolicy, exploration_mpc
from vcskill.planning.mpc import exploration_model
from vcskill.task import TaskConfig


class ModelGuidedExploration:
    """π^MPC on KLMF for the first ``episodes`` episodes (I of Algorithm 1).

    task: the TaskConfig (cost weights, limits, normalization). episodes: I. model_n: n, the
    length of R_fitting. horizon: H of the MPC (paper: 1). min_stiffness: the planner's lower
    bound on k with settings='paper' (physical, (3,); 0 is the full box of eq. 3). settings:
    'exploration' (``exploration_mpc``: stiffness floor, trust region, eq. 6 energy term) or 'paper'
    (the bare cost of eq. 10, 11). ``model`` is the KalmanLocalModel, ``mpc`` the MPCPolicy on it.
    """

    def _planner(self) -> MPCPolicy:
        if self.settings == "exploration":
            return exploration_mpc(self.task, self.model, horizon=self.horizon)
        return MPCPolicy(self.model, self.task, horizon=self.horizon, action_low=self.action_low)

    def __init__(self, task: TaskConfig, episodes: int = 10, model_n: int = 5, horizon: int = 1,
                 min_stiffness=(0.0, 0.0, 0.0), settings: str = "exploration"):
        self.task = task
        self.settings = settings
        self.episodes = int(episodes)
        if settings == "exploration":
            self.model = exploration_model(task, model_n)
        else:
            self.model = KalmanLocalModel(task, n=model_n)
        self.horizon = int(horizon)
        self.action_low = -np.ones(6)
        self.action_low[3:] = 2.0 * np.asarray(min_stiffness, dtype=float) / task.stiffness_limit - 1.0
        self.mpc = self._planner()
        self.calls = 0
        """Actions planned so far."""

    def active(self, episode: int) -> bool:
        """Whether the MPC chooses the actions of ``episode`` (0-based): episode < I."""
        return episode < self.episodes

    def act(self, obs: np.ndarray) -> np.ndarray:
        """π^MPC(s): normalized action (6,) in [−1, 1], before exploration noise."""
        self.calls += 1
        return self.mpc.act(np.asarray(obs, dtype=float))

    def observe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """Add a stored transition to R_fitting (the model refits lazily at the next plan)."""
        self.mpc.observe(s, a, s_next)

    def reset(self) -> None:
        """R_fitting ← ∅ and forget the MPC's warm start (a new episode)."""
        self.mpc.reset()

    # --- checkpointing: the MPC holds closures, the model is plain data ---
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["mpc"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.mpc = self._planner()
