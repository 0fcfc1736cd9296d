"""η online: the clamping probabilities of the spring prior (13), estimated from R_fitting.

The paper calls η "a state variable of the dynamics model that varies from 0 to 1" and keeps it
constant (§III.C). Eq. (13) itself says how to measure it. With the commanded motion
u = e_t + Δx_d,t (the reference step measured from the actual pose, x_d,t+1 − x_t) the prior
predicts the realized motion Δx_{t+1} = (I − diag(η)) u (eq. 13, 4th row), so per DOF i

    1 − η_i = realized / commanded motion = Δx_{t+1,i} / u_i.

Over the transitions of R_fitting (the last ``window`` stored, non-LPPR transitions of the
episode) we take the least-squares ratio, shrunk toward the constant η0 by κ pseudo-transitions
of one full reference step u0 = Δx_d^Lmt (a conjugate-Gaussian "small filter"):

    1 − η̂_i = (Σ_j u_ij Δx_ij + κ u0_i² (1 − η0_i)) / (Σ_j u_ij² + κ u0_i²),   η̂ clipped to [0, 1].

With no data, or only commands far below a step, η̂ = η0; a free-space step (Δx = u) pulls η̂
toward 0, a clamped one (Δx = 0) toward 1. e_{t+1} = u − Δx_{t+1} exactly (no LPPR step is in
R_fitting), so the deviation row ê = diag(η) u carries the same information and is not used twice.

:class:`OnlineEtaPrior` is :class:`~vcskill.models.prior.SpringPrior` with η re-estimated after
every ``update`` (the error of each transition is stored with the η that predicted it) and reset to
η0 with R_fitting (Algorithm 1, end of episode).
"""

from __future__ import annotations

import numpy as np

from vcskill.models.linear import as_vector, check_count, check_nonneg
from vcskill.models.prior import PAPER_ETA, SpringPrior, check_eta
from vcskill.task import TaskConfig, denormalize_action, denormalize_obs


class ClampingEstimator:
    """Per-DOF η̂ from the realized/commanded motion of the last ``window`` transitions.

    Parameters
    ----------
    task:
        Normalization (obs_scale, step limit) — the estimate is formed in SI units per DOF.
    eta0:
        The constant η (n,), or (3,) per planar DOF, shrunk toward and returned with no data (default PAPER_ETA).
    window:
        FIFO length (default 5, the n of R_fitting).
    strength:
        κ ≥ 0, pseudo-transitions of a full reference step Δx_d^Lmt at η0 (default 1.0;
        0 = the plain least-squares ratio, η0 only while Σ u² = 0).
    optimistic:
        η̂ ≤ η0: the window may show a DOF freer than η0 says, never more clamped (default False).
        A planner on a prior that has learned "clamped" stops commanding motion along that DOF, so
        its window keeps showing no motion and it stays stuck (docs/models.md, "η online").

    ``update(s, a, s')`` takes normalized (4n+1,), (2n,), (4n+1,); ``eta`` is the current η̂ (n,),
    always in [0, 1].
    """

    optimistic = False  # the class default also serves estimators pickled before the option

    def __init__(self, task: TaskConfig, eta0=None, window: int = 5, strength: float = 1.0,
                 optimistic: bool = False):
        self.eta0 = check_eta(task, PAPER_ETA if eta0 is None else eta0, "eta0")
        self.window = check_count(window, "window")
        self.strength = check_nonneg(strength, "strength")
        self.optimistic = bool(optimistic)
        self.task = task
        self._step = task.step_limit
        self._u = np.zeros((self.window, task.n_dof))
        self._dx = np.zeros((self.window, task.n_dof))
        self._head = 0
        self._count = 0
        self.eta = self.eta0.copy()

    @staticmethod
    def commanded_realized(task: TaskConfig, s, a, s_next) -> tuple[np.ndarray, np.ndarray]:
        """(u, Δx') in SI units (..., n): commanded motion e_t + Δx_d,t and realized motion Δx_{t+1}."""
        sl = task.obs_slices
        u = denormalize_obs(s, task)[..., sl["e"]] + denormalize_action(a, task)[..., : task.n_dof]  # eq. (13)
        return u, denormalize_obs(s_next, task)[..., sl["dx"]]

    def update(self, s, a, s_next) -> np.ndarray:
        """Add one transition to the window; return the new η̂ (n,)."""
        t = self.task
        s = as_vector(s, t.state_dim, "s")
        a = as_vector(a, t.act_dim, "a")
        s_next = as_vector(s_next, t.state_dim, "s_next")
        self._u[self._head], self._dx[self._head] = self.commanded_realized(self.task, s, a, s_next)
        self._head = (self._head + 1) % self.window
        self._count = min(self._count + 1, self.window)
        self.eta = self.estimate()
        return self.eta

    def estimate(self) -> np.ndarray:
        """η̂ (n,) of the current window (the shrunk least-squares ratio of the module docstring)."""
        u, dx = self._u[: self._count], self._dx[: self._count]
        pseudo = self.strength * self._step**2  # κ u0²
        num = (u * dx).sum(axis=0) + pseudo * (1.0 - self.eta0)
        den = (u * u).sum(axis=0) + pseudo
        free = np.divide(num, den, out=1.0 - self.eta0.copy(), where=den > 0)  # 1 − η̂ (eq. 13, Δx row)
        eta = np.clip(1.0 - free, 0.0, 1.0)
        return np.minimum(eta, self.eta0) if self.optimistic else eta

    def reset(self) -> None:
        """Empty the window (with R_fitting): η̂ = η0."""
        self._head = 0
        self._count = 0
        self.eta = self.eta0.copy()

    @property
    def n_samples(self) -> int:
        return self._count


class OnlineEtaPrior(SpringPrior):
    """The spring prior (13) whose η is :class:`ClampingEstimator`'s η̂, re-estimated at each update.

    Same parameters as :class:`SpringPrior` (``eta`` is η0) plus ``window`` (default n),
    ``strength`` κ and ``optimistic`` of the estimator.
    """

    def __init__(self, task: TaskConfig, eta=None, n: int = 5, window: int | None = None,
                 strength: float = 1.0, optimistic: bool = False, **kwargs):
        super().__init__(task, eta=eta, n=n, **kwargs)
        self.estimator = ClampingEstimator(task, eta0=self.eta, window=n if window is None else window,
                                           strength=strength, optimistic=optimistic)
        self.eta = self.estimator.eta.copy()

    def update(self, s, a, s_next) -> None:
        super().update(s, a, s_next)  # error of the prediction made with the η in force
        self.eta = self.estimator.update(s, a, s_next)

    def reset(self) -> None:
        super().reset()
        self.estimator.reset()
        self.eta = self.estimator.eta.copy()
