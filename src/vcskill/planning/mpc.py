"""Model-predictive control on a LocalModel: the π^MPC of the paper's §III.B and Algorithm 1.

At every step the planner re-optimizes an H-step action sequence from the current observation
with box-constrained iLQG (``ilqg.py``) on the task cost −r of eq. (10, 11) (``cost.py``) and
executes the first action. The paper uses H = 1 ("a one-step iLQG optimizer"). Until the
model's fitting buffer is full (``model.ready`` False) it plans on the analytic prior (DESIGN.md
"Planning"); Algorithm 1 refits the LocalModel after each stored transition (``observe``) and
empties R_fitting at the end of each episode (``reset``).
"""

from __future__ import annotations

import numpy as np

from vcskill.models.base import LocalModel
from vcskill.planning.cost import TaskCost
from vcskill.planning.ilqg import Cost, Dynamics, ILQGResult, ilqg
from vcskill.task import ACT_DIM, OBS_DIM, TaskConfig

#: iLQG settings of the MPC: few iterations keep one H = 1 solve well under a millisecond.
MPC_ILQG_DEFAULTS = {"max_iter": 10, "tol_fun": 1e-7, "tol_grad": 1e-6}


def model_dynamics(model: LocalModel, *, use_predict: bool = False) -> Dynamics:
    """Adapt a LocalModel to the iLQG dynamics interface.

    Returns ``dynamics(s (13,), a (6,)) -> (s_next (13,), A (13, 13), B (13, 6))`` with
    (A, B, c) = model.linearize(s, a) and s_next = A s + B a + c — the linearization evaluated
    at its own point, one model call per step. ``use_predict=True`` takes s_next from
    ``model.predict(s, a)[0]`` instead (for a model whose linearize is not exact at the point).
    """

    def dynamics(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        A, B, c = model.linearize(x, u)
        A = np.asarray(A, dtype=float)
        B = np.asarray(B, dtype=float)
        if use_predict:
            x_next = np.asarray(model.predict(x, u)[0], dtype=float)
        else:
            x_next = A @ x + B @ u + np.asarray(c, dtype=float)
        return x_next, A, B

    return dynamics


class MPCPolicy:
    """Receding-horizon iLQG policy: normalized observation (13,) -> normalized action (6,).

    model: the LocalModel being fitted (e.g. KLMF); it is fed by ``observe`` and emptied by
    ``reset``. task: the TaskConfig (reward weights and limits of the cost). horizon: H ≥ 1.
    prior: a LocalModel planned on while ``model.ready`` is False (None: always plan on
    ``model``); it is never updated. cost: defaults to ``TaskCost(task)``. initial_action: the
    first warm start, shape (6,) (default: zeros — half stiffness, no reference motion).
    warm_start: start each solve from the previous solution shifted by one step.
    use_predict: see ``model_dynamics``. ilqg_options: passed to ``ilqg``
    (defaults ``MPC_ILQG_DEFAULTS``).
    """

    def __init__(
        self,
        model: LocalModel,
        task: TaskConfig,
        horizon: int = 1,
        prior: LocalModel | None = None,
        *,
        cost: Cost | None = None,
        initial_action: np.ndarray | None = None,
        warm_start: bool = True,
        use_predict: bool = False,
        **ilqg_options,
    ):
        if not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
            raise ValueError(f"horizon: must be an integer >= 1, got {horizon!r}")
        self.model = model
        self.prior = prior
        self.task = task
        self.horizon = int(horizon)
        self.cost = TaskCost(task) if cost is None else cost
        if initial_action is None:
            initial_action = np.zeros(ACT_DIM)
        initial_action = np.asarray(initial_action, dtype=float)
        if initial_action.shape != (ACT_DIM,) or not np.isfinite(initial_action).all():
            raise ValueError(f"initial_action: expected {ACT_DIM} finite numbers, got {initial_action!r}")
        self.initial_action = np.clip(initial_action, -1.0, 1.0)
        self.warm_start = warm_start
        self.ilqg_options = {**MPC_ILQG_DEFAULTS, **ilqg_options}
        self.lower = -np.ones(ACT_DIM)  # normalized action box of eq. (3)
        self.upper = np.ones(ACT_DIM)
        self._model_dynamics = model_dynamics(model, use_predict=use_predict)
        self._prior_dynamics = None if prior is None else model_dynamics(prior, use_predict=use_predict)
        self._plan: np.ndarray | None = None
        self.last_result: ILQGResult | None = None
        """The ILQGResult of the latest ``act``."""
        self.planned_on_prior = False
        """Whether the latest ``act`` planned on the prior."""

    def _initial_plan(self) -> np.ndarray:
        if self.warm_start and self._plan is not None:
            # Shift the previous solution by one step, repeat its last action (receding horizon).
            return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)
        return np.tile(self.initial_action, (self.horizon, 1))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The first action of the plan from ``obs`` (13,), shape (6,) inside [−1, 1]."""
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (OBS_DIM,):
            raise ValueError(f"obs: expected shape ({OBS_DIM},), got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("obs: contains NaN or inf")
        self.planned_on_prior = self._prior_dynamics is not None and not self.model.ready
        dynamics = self._prior_dynamics if self.planned_on_prior else self._model_dynamics
        result = ilqg(
            obs, self._initial_plan(), dynamics, self.cost, self.lower, self.upper, **self.ilqg_options
        )
        self.last_result = result
        self._plan = result.actions
        return np.clip(result.actions[0], -1.0, 1.0)

    __call__ = act

    def observe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """Feed one transition (s (13,), a (6,), s_next (13,)) to the model (Algorithm 1)."""
        self.model.update(s, a, s_next)

    def reset(self) -> None:
        """Empty the model's fitting buffer and forget the warm start (end of an episode)."""
        self.model.reset()
        self._plan = None
        self.last_result = None
        self.planned_on_prior = False
