"""Model-predictive control on a LocalModel: the π^MPC of the paper's §III.B and Algorithm 1.

At every step the planner re-optimizes an H-step action sequence from the current observation
with box-constrained iLQG (``ilqg.py``) on the task cost −r of eq. (10, 11) (``cost.py``) and
executes the first action. The paper uses H = 1 ("a one-step iLQG optimizer"). By default the
model is linearized once per step at the current observation ("the estimated dynamics model is
linear but refitted at each time step", §III.B) and iLQG plans on that affine model. Until the
model's fitting buffer is full (``model.ready`` False) it plans on the analytic prior (DESIGN.md
"Planning"); Algorithm 1 refits the LocalModel after each stored transition (``observe``) and
empties R_fitting at the end of each episode (``reset``).
"""

from __future__ import annotations

import numpy as np

from vcskill.models.base import LocalModel
from vcskill.planning.cost import TaskCost
from vcskill.planning.ilqg import Cost, Dynamics, ILQGResult, ilqg, linear_dynamics
from vcskill.task import TaskConfig

#: iLQG settings of the MPC. At most 10 iterations bound the latency (one H = 1 solve: ~0.8 ms
#: median, docs/planning.md); tol_fun = 1e-6 and tol_grad = 1e-4 resolve the action to ~1e-3,
#: far below the σ = 0.2 exploration noise MGE adds to it (Algorithm 1, eq. 9).
MPC_ILQG_DEFAULTS = {"max_iter": 10, "tol_fun": 1e-6, "tol_grad": 1e-4}


def model_dynamics(model: LocalModel, *, use_predict: bool = False) -> Dynamics:
    """Adapt a LocalModel to the iLQG dynamics interface.

    Returns ``dynamics(s (4n+1,), a (2n,)) -> (s_next (4n+1,), A (4n+1, 4n+1), B (4n+1, 2n))`` with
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
    """Receding-horizon iLQG policy: normalized state (8) (4n+1,) -> normalized action (2n,), sized by the
    task's DOFs (13 -> 6 planar, 25 -> 12 spatial).

    model: the LocalModel being fitted (e.g. KLMF); it is fed by ``observe`` and emptied by
    ``reset``. task: the TaskConfig (reward weights and limits of the cost). horizon: H ≥ 1.
    prior: a LocalModel planned on while ``model.ready`` is False (None: always plan on
    ``model``); it is never updated. cost: defaults to ``TaskCost(task)``. initial_action: the
    first warm start, shape (2n,) (default: zeros — half stiffness, no reference motion).
    action_low, action_high: a tighter normalized box inside [−1, 1]^6 for the planner, shape (2n,)
    (e.g. a minimum stiffness: on the clamped-spring prior (13) the predicted motion does not
    depend on k, so the cost alone drives k to 0).
    warm_start: start each solve from the previous solution shifted by one step.
    relinearize: False (default) — linearize the model once per ``act`` at (obs, first
    warm-start action) and plan on that affine model: the paper's "linear [model] refitted at
    each time step", one model call per step, and Jacobians exact for the planned model by
    construction. True — iLQG re-linearizes at every rollout step of every iteration (textbook
    iLQG on the model's mean, bilinear in k for the prior (13)); only sound when
    ``model.linearize`` returns the true derivative of the mean (KLMF's holds its gain fixed,
    which is not: its line searches then stall, docs/planning.md).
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
        action_low: np.ndarray | None = None,
        action_high: np.ndarray | None = None,
        warm_start: bool = True,
        relinearize: bool = False,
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
        self.act_dim, self.obs_dim = task.act_dim, task.state_dim
        if initial_action is None:
            initial_action = np.zeros(self.act_dim)
        initial_action = np.asarray(initial_action, dtype=float)
        if initial_action.shape != (self.act_dim,) or not np.isfinite(initial_action).all():
            raise ValueError(f"initial_action: expected {self.act_dim} finite numbers, got {initial_action!r}")
        self.initial_action = np.clip(initial_action, -1.0, 1.0)
        self.warm_start = warm_start
        self.relinearize = relinearize
        self.ilqg_options = {**MPC_ILQG_DEFAULTS, **ilqg_options}
        # Normalized action box of eq. (3), optionally tightened.
        self.lower = self._box(action_low, -1.0, "action_low")
        self.upper = self._box(action_high, 1.0, "action_high")
        self._bounds = None
        if (self.lower > self.upper).any():
            raise ValueError("action_low: exceeds action_high in some dimension")
        self._model_dynamics = model_dynamics(model, use_predict=use_predict)
        self._prior_dynamics = None if prior is None else model_dynamics(prior, use_predict=use_predict)
        self._plan: np.ndarray | None = None
        self.last_result: ILQGResult | None = None
        """The ILQGResult of the latest ``act``."""
        self.planned_on_prior = False
        """Whether the latest ``act`` planned on the prior."""

    def _box(self, value, default: float, name: str) -> np.ndarray:
        if value is None:
            return np.full(self.act_dim, default)
        box = np.asarray(value, dtype=float)
        if box.shape != (self.act_dim,) or not (np.abs(box) <= 1.0).all():
            raise ValueError(f"{name}: expected {self.act_dim} numbers in [-1, 1], got {value!r}")
        return box

    def _initial_plan(self) -> np.ndarray:
        if self.warm_start and self._plan is not None:
            # Shift the previous solution by one step, repeat its last action (receding horizon).
            return np.concatenate([self._plan[1:], self._plan[-1:]], axis=0)
        return np.tile(self.initial_action, (self.horizon, 1))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The first action of the plan from ``obs`` (4n+1,), shape (2n,) inside [action_low, action_high]."""
        obs = np.asarray(obs, dtype=float)
        if obs.shape != (self.obs_dim,):
            raise ValueError(f"obs: expected shape ({self.obs_dim},), got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("obs: contains NaN or inf")
        self.planned_on_prior = self.prior is not None and not self.model.ready
        u_init = self._initial_plan()
        if self.relinearize:
            dynamics = self._prior_dynamics if self.planned_on_prior else self._model_dynamics
        else:
            planning_model = self.prior if self.planned_on_prior else self.model
            dynamics = linear_dynamics(*planning_model.linearize(obs, np.clip(u_init[0], self.lower, self.upper)))
        if self._bounds is None:  # (H, m) once: ilqg then skips broadcasting on every call
            self._bounds = tuple(np.ascontiguousarray(np.broadcast_to(b, (self.horizon, self.act_dim)))
                                 for b in (self.lower, self.upper))
        result = ilqg(obs, u_init, dynamics, self.cost, *self._bounds, **self.ilqg_options)
        self.last_result = result
        self._plan = result.actions
        return np.clip(result.actions[0], self.lower, self.upper)

    __call__ = act

    def observe(self, s: np.ndarray, a: np.ndarray, s_next: np.ndarray) -> None:
        """Feed one transition (s (4n+1,), a (2n,), s_next (4n+1,)) to the model (Algorithm 1)."""
        self.model.update(s, a, s_next)
        if hasattr(self.cost, "action_center"):
            # trust region around what was just tried: no increment, the stiffness just used
            n = self.task.n_dof
            self.cost.action_center[n:] = np.asarray(a, dtype=float)[n:]

    def reset(self) -> None:
        """Empty the model's fitting buffer and forget the warm start (end of an episode)."""
        self.model.reset()
        if hasattr(self.cost, "action_center"):
            n = self.task.n_dof
            self.cost.action_center[:] = 0.0
            self.cost.action_center[n:] = self.initial_action[n:]
        self._plan = None
        self.last_result = None
        self.planned_on_prior = False
