"""Model-guided exploration (MGE, paper §III.B and Algorithm 1), with the planner it explores with.

For the first I episodes the executed action is π^MPC(s_t) — a one-step box-constrained iLQG on
the KLMF local model — plus the learner's Gaussian noise; afterwards the learner's own policy
acts. R_fitting, KLMF's fitting buffer, is fed with every transition that is stored for the
learner (never one taken while LPPR acted), KLMF is refitted once R_fitting is full, and
R_fitting is emptied at the start of each episode.

The exploration settings below are MGE's choices, not the paper's (docs/planning.md,
"Exploration settings"); ``settings="paper"`` plans with the bare cost of eq. (10, 11) instead.
"""

from __future__ import annotations

import numpy as np

from vcskill.agents.config import MPC_SETTINGS
from vcskill.agents.exploration import Learner
from vcskill.models import KalmanLocalModel, SpringPrior
from vcskill.models.base import LocalModel
from vcskill.planning import MPCPolicy, TaskCost
from vcskill.task import OBS_DIM, TaskConfig, normalize_action

#: The MPC settings MGE explores with. Tuned on closed-loop trials with seeds 100-104, not on the
#: evaluation seeds (docs/planning.md).
EXPLORATION_STIFFNESS_FLOOR = (0.05, 0.25, 0.025)
"""Least k/k^Lmt per DOF the planner may choose. Under the clamped-spring prior (13) the predicted
motion does not depend on k, so the cost alone drives k to 0, where the robot cannot move."""
EXPLORATION_ACTION_WEIGHTS = (0.2, 0.0, 0.2, 0.5, 0.5, 0.5)
"""Trust-region weights on (Δx_d, Δy_d, Δw_d) around 0 and on k around the last stiffness."""
EXPLORATION_ENERGY_WEIGHT = 0.1
"""Weight of the predicted largest possible potential energy (eq. 6) in the cost."""
EXPLORATION_INITIAL_ACTION = (0.0, 0.0, 0.0, -0.8, -0.5, -0.95)
"""First warm start and trust-region centre: a soft lateral and rotational, moderate vertical spring."""
EXPLORATION_ETA = (0.99, 0.5, 0.99)
"""Clamping probabilities η of the planning prior (13): the peg slides along y inside the hole, so η_y < 1."""


UPRIGHT_STIFFNESS = (1000.0, 2000.0, 100.0)
"""(k_x, k_y, k_w) [N/m, N/m, N·m/rad] while a tilted peg is rotated upright, stiff in w: MGE's
upright guide and the lift-and-rotate baseline's rotate phase."""


def measured_tilt(obs: np.ndarray, task: TaskConfig) -> float:
    """The peg's tilt w [rad] from a normalized observation with ``TaskConfig.observe_tilt`` (entry 13)."""
    return float(obs[OBS_DIM]) * task.tilt_scale


def upright_action(obs: np.ndarray, task: TaskConfig) -> np.ndarray:
    """The guide's rotation step for a peg tilted beyond what passive compliance can enter.

    Turns the reference towards the hole's axis (w_d → 0, at most Δw^Lmt per step) with a stiff
    k_w, lifting the reference while the peg presses on something, never moving it sideways. Reads
    the measured tilt, the 14th entry of a normalized observation with ``TaskConfig.observe_tilt``.
    Normalized action (6,).
    """
    reference_w = measured_tilt(obs, task) + obs[2] * task.deviation_scale[2]  # w_d = w + e_w
    pressed = abs(obs[4] * task.force_limit[1]) > 1.0  # |f_y| > 1 N
    step = task.step_limit
    delta = np.array([0.0, step[1] if pressed else 0.0, np.clip(-reference_w, -step[2], step[2])])
    return normalize_action(np.concatenate([delta, UPRIGHT_STIFFNESS]), task)


def exploration_model(task: TaskConfig, n: int = 5, eta_online: bool = False, eta_optimistic: bool = False
                      ) -> LocalModel:
    """KLMF as the exploration planner uses it: η of EXPLORATION_ETA (η0 if eta_online; η̂ ≤ η0 if
    eta_optimistic), fit on the prior's residual."""
    eta = np.asarray(EXPLORATION_ETA, dtype=float)
    return KalmanLocalModel(task, n=n, eta=eta, residual_fit=True, eta_online=eta_online,
                            eta_optimistic=eta_optimistic)


def exploration_mpc(task: TaskConfig, model: LocalModel | None = None, horizon: int = 1, **options) -> MPCPolicy:
    """π^MPC as MGE uses it: one-step iLQG on KLMF (n = 5), the prior while R_fitting fills."""
    floor = np.asarray(EXPLORATION_STIFFNESS_FLOOR, dtype=float)
    low = np.concatenate([-np.ones(3), 2.0 * floor - 1.0])
    cost = TaskCost(task, action_weights=EXPLORATION_ACTION_WEIGHTS, energy_weight=EXPLORATION_ENERGY_WEIGHT)
    options = {"action_low": low, "cost": cost, "initial_action": np.array(EXPLORATION_INITIAL_ACTION)} | options
    eta = np.asarray(EXPLORATION_ETA, dtype=float)
    model = model if model is not None else exploration_model(task)
    return MPCPolicy(model, task, horizon=horizon, prior=SpringPrior(task, eta=eta), **options)


class ModelGuidedExploration:
    """π^MPC on KLMF for the first ``episodes`` episodes (I of Algorithm 1), then the learner's actor.

    task: the TaskConfig (cost weights, limits, normalization). episodes: I. model_n: n, the
    length of R_fitting. horizon: H of the MPC (paper: 1). min_stiffness: the planner's lower
    bound on k with settings='paper' (physical, (3,); 0 is the full box of eq. 3). settings:
    'exploration' (``exploration_mpc``: stiffness floor, trust region, eq. 6 energy term) or 'paper'
    (the bare cost of eq. 10, 11). upright_above_deg: if > 0 (needs TaskConfig.observe_tilt), the
    guide rotates the peg upright (:func:`upright_action`) whenever its measured tilt exceeds this,
    before the MPC inserts (0: the MPC alone, the paper's). eta_online, eta_optimistic: the
    exploration KLMF's η estimated from R_fitting, capped at EXPLORATION_ETA if optimistic
    (:func:`exploration_model`). ``model`` is the KalmanLocalModel,
    ``mpc`` the MPCPolicy on it. The model and the planner see observation (8), the first 13 entries.
    """

    name = "mge"
    mpc_labels = False  # the class default also serves mechanisms pickled before the option

    def __init__(self, task: TaskConfig, episodes: int = 10, model_n: int = 5, horizon: int = 1,
                 min_stiffness=(0.0, 0.0, 0.0), settings: str = "exploration", eta_online: bool = False,
                 upright_above_deg: float = 0.0, eta_optimistic: bool = False, mpc_labels: bool = False):
        if settings not in MPC_SETTINGS:
            raise ValueError(f"settings: must be one of {MPC_SETTINGS}, got {settings!r}")
        if upright_above_deg > 0 and not task.observe_tilt:
            raise ValueError("upright_above_deg: the upright guide reads the measured tilt (TaskConfig.observe_tilt)")
        self.task = task
        self.upright_above = np.radians(upright_above_deg) if upright_above_deg > 0 else None
        self.settings = settings
        self.episodes = int(episodes)
        self.mpc_labels = bool(mpc_labels)
        """The MPC also follows the actor's episodes (R_fitting fed, :meth:`plan` as a label)."""
        if settings == "exploration":
            self.model = exploration_model(task, model_n, eta_online, eta_optimistic)
        else:
            self.model = KalmanLocalModel(task, n=model_n)
        self.horizon = int(horizon)
        self.action_low = -np.ones(6)
        self.action_low[3:] = 2.0 * np.asarray(min_stiffness, dtype=float) / task.stiffness_limit - 1.0
        self.mpc = self._planner()
        self.calls = 0
        """Actions planned so far."""
        self.guiding = False
        """Whether the MPC acts in the current episode."""

    def _planner(self) -> MPCPolicy:
        if self.settings == "exploration":
            return exploration_mpc(self.task, self.model, horizon=self.horizon)
        return MPCPolicy(self.model, self.task, horizon=self.horizon, action_low=self.action_low)

    def active(self, episode: int) -> bool:
        """Whether the MPC chooses the actions of ``episode`` (0-based): episode < I."""
        return episode < self.episodes

    # --- the ExplorationMechanism interface ---------------------------------------------------
    def on_episode_start(self, episode: int, guide: bool = False) -> None:
        """R_fitting ← ∅, forget the MPC's warm start; the MPC guides while episode < I, or if
        ``guide`` (a failed evaluation start run again, ``TrainConfig.mge_guide_failures``)."""
        self.mpc.reset()
        self.guiding = self.active(episode) or guide

    def act(self, obs: np.ndarray, learner: Learner) -> tuple[np.ndarray, str]:
        """a_t = π^MPC(s_t) + noise while guiding (Algorithm 1), else the learner's exploration."""
        if self.guiding:
            if self._bridged(obs):
                return learner.noisy(upright_action(obs, self.task)), "mpc"
            return learner.noisy(self.plan(obs)), "mpc"
        return learner.explore(obs), "actor"

    def expert_label(self, obs: np.ndarray) -> np.ndarray | None:
        """With the upright guide: its rotation step for a state beyond its tilt threshold (DAgger,
        Ross et al. 2011 — the guide labels the states the actor visits), else None."""
        return upright_action(obs, self.task) if self._bridged(obs) else None

    def _bridged(self, obs: np.ndarray) -> bool:
        """The upright guide is on and the measured tilt exceeds its threshold."""
        return self.upright_above is not None and abs(measured_tilt(obs, self.task)) > self.upright_above

    def on_stored(self, s, a, s_next, learner: Learner) -> int:
        """R_fitting ← R_fitting ∪ {(s, a, s')}; refit KLMF once R_fitting is full (Algorithm 1).
        The upright guide's rotation steps are stored for the learner but kept out of R_fitting."""
        if (self.guiding or self.mpc_labels) and not self._bridged(s):  # a guide rotation would mislead the fit
            self.mpc.observe(s[:OBS_DIM], a, s_next[:OBS_DIM])
            if self.model.ready:
                self.model.refit()
        return 0

    def plan(self, obs: np.ndarray) -> np.ndarray:
        """π^MPC(s): normalized action (6,) in [−1, 1], before exploration noise."""
        self.calls += 1
        return self.mpc.act(np.asarray(obs, dtype=float)[:OBS_DIM])

    # --- checkpointing: the MPC holds closures, the model is plain data ---
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["mpc"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.mpc = self._planner()
