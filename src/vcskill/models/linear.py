"""Linear: the empirical Gaussian linear fit of eq. (12) over the last n transitions.

A FIFO ``R_fitting`` of the last n transitions (x_i = [s_i, a_i] (19,), y_i = s_{i+1} (13,) for the
planar task; (37,) and (25,) for the spatial one — every size follows the task's DOFs)
gives the empirical mean μ = [μ1, μ2] and covariance Σ = [[Σ11, Σ12], [Σ21, Σ22]] (divided
by N, the maximum-likelihood estimate), and eq. (12) conditions it:

    z = μ2 + Σ21 Σ11⁻¹ (x − μ1),        R = Σ22 − Σ21 Σ11⁻¹ Σ12.

With 19 input dimensions and n = 5 samples Σ11 has rank ≤ 4 and cannot be inverted, so Σ11 is
replaced by Σ11 + λI (ridge). The value λ = 1e-3 (normalized units) is argued in
:class:`LinearGaussianFit` and in docs/models.md.

The same fit read as Bayesian linear regression (BLR) gives the predictive covariance
:meth:`LinearGaussianFit.predictive_cov`, which KLMF uses as its measurement covariance R
(eq. 18): eq. (12)'s R is the residual scatter of an (almost) exact fit, ≈ 0 at n = 5, and
would make the Kalman gain ≈ I.
"""

from __future__ import annotations

import numpy as np

from vcskill.models.base import LocalModel
from vcskill.task import ACT_DIM, OBS_DIM

IN_DIM = OBS_DIM + ACT_DIM  # 19: x = [s, a] of the planar task (any task: state_dim + act_dim)

#: Default per-component variance (normalized units²) when a model has no data to estimate a
#: covariance from: the paper's Table I Prior row, E‖err‖² ≈ 0.1882² + 0.1051² ≈ 0.0465,
#: spread over the 13 components.
DEFAULT_VAR = (0.1882**2 + 0.1051**2) / OBS_DIM


def as_vector(value, dim: int, name: str) -> np.ndarray:
    """``value`` as a finite float vector of shape (dim,), or ValueError naming ``name``."""
    x = np.asarray(value, dtype=float)
    if x.shape != (dim,):
        raise ValueError(f"{name}: expected shape ({dim},), got {x.shape}")
    if not np.isfinite(x).all():
        raise ValueError(f"{name}: contains NaN or inf: {x}")
    return x


def check_count(value, name: str, minimum: int = 1) -> int:
    """A positive integer parameter, or ValueError naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name}: must be an integer ≥ {minimum}, got {value!r}")
    return int(value)


def check_nonneg(value, name: str, positive: bool = False) -> float:
    """A non-negative (or positive) finite float parameter, or ValueError naming it."""
    v = float(value)
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        kind = "positive" if positive else "non-negative"
        raise ValueError(f"{name}: must be a {kind} finite number, got {value!r}")
    return v


class TransitionBuffer:
    """FIFO of the last ``n`` transitions as arrays X (N, in_dim) = [s, a] and Y (N, out_dim) = s' (the planar
    task's 19 and 13 by default).

    Storage is a ring: once full, a new transition overwrites the oldest. The rows are not in
    time order; every statistic computed from them (means, covariances) does not care.
    """

    def __init__(self, n: int, in_dim: int = IN_DIM, out_dim: int = OBS_DIM):
        self.n = check_count(n, "n")
        self.in_dim, self.out_dim = in_dim, out_dim
        self._Z = np.zeros((self.n, in_dim + out_dim))  # rows [s, a, s'], one array for one covariance
        self._head = 0
        self.count = 0

    def push(self, x: np.ndarray, y: np.ndarray) -> None:
        row = self._Z[self._head]
        row[: self.in_dim] = x
        row[self.in_dim:] = y
        self._head = (self._head + 1) % self.n
        self.count = min(self.count + 1, self.n)

    def clear(self) -> None:
        self._head = 0
        self.count = 0

    @property
    def next_row(self) -> int:
        """The row the next ``push`` writes."""
        return self._head

    @property
    def Z(self) -> np.ndarray:
        """Joint rows [s, a, s'] of the stored transitions, shape (N, in_dim + out_dim) (a view)."""
        return self._Z[: self.count]

    @property
    def X(self) -> np.ndarray:
        """Inputs [s, a] of the stored transitions, shape (N, in_dim) (a view)."""
        return self._Z[: self.count, : self.in_dim]

    @property
    def Y(self) -> np.ndarray:
        """Next states of the stored transitions, shape (N, out_dim) (a view)."""
        return self._Z[: self.count, self.in_dim:]


class LinearGaussianFit(LocalModel):
    """Eq. (12): Gaussian conditional p(s' | s, a) from the last ``n`` transitions.

    Parameters
    ----------
    n:
        Capacity of the FIFO R_fitting (paper §IV.A: n = 5).
    ridge:
        λ added to the diagonal of Σ11 before it is inverted (normalized units). Default 1e-3:

        * Σ11 + λI shrinks the slope along an input direction of empirical variance σ² by the
          factor σ²/(σ² + λ). λ = 1e-3 is a standard deviation of 0.032 in normalized units —
          1.3 N of force, 0.03 mm of reference step, 0.06° of rotation step, 1.6 % of the
          stiffness range. Directions the exploration really moved (action noise σ = 0.2 →
          σ² = 0.04) keep ≥ 97.5 % of their slope; directions that only carry sensor or
          settling noise (≈ 0.03 N → σ² ≈ 6e-7) get none, so 5 samples do not fit noise.
        * Equivalently it is ridge regression with penalty Nλ on the centred design, i.e. BLR
          with a Gaussian prior on the slopes (see :meth:`predictive_cov`); the directions the
          buffer never explored predict the buffer mean μ2.
        * cond(Σ11 + λI) ≤ 1 + tr(Σ11)/λ: for normalized inputs (tr Σ11 = O(1–10)) the
          solve is always well conditioned (≲ 1e4), far from the rounding limit.
    noise_floor:
        σ²_min added to the BLR noise-variance estimate (normalized units²); default 1e-4, a
        one-step standard deviation of 0.01 (0.4 N, 0.01 mm, 0.02°): settling residual and
        stick-slip scatter of a quasi-static step, the noise no linear fit can remove. It also
        keeps eq. (12)'s R positive definite in :meth:`predict`.
    min_dof:
        Floor on the residual degrees of freedom N − df of the noise estimate (default 1); at
        n = 5 a 19-input fit is (nearly) exact, N − df → 0.
    fallback_var:
        Per-component variance returned before any transition is stored.
    task:
        Sizes the fit: s of ``task.state_dim``, a of ``task.act_dim`` (default None: the planar task's
        13 and 6).

    Fall-backs: with no transition, ``predict`` returns s' = s (persistence) with covariance
    ``fallback_var·I`` and ``linearize`` returns (I, 0, 0). With one transition Σ = 0, and eq.
    (12) with the ridge gives z = μ2, the one observed next state (slope 0) — no special case.
    """

    def __init__(
        self,
        n: int = 5,
        ridge: float = 1e-3,
        noise_floor: float = 1e-4,
        min_dof: float = 1.0,
        fallback_var: float = DEFAULT_VAR,
        task=None,
    ):
        self.obs_dim = OBS_DIM if task is None else task.state_dim
        self.act_dim = ACT_DIM if task is None else task.act_dim
        self.in_dim = self.obs_dim + self.act_dim
        self.buffer = TransitionBuffer(n, self.in_dim, self.obs_dim)
        self.n = self.buffer.n
        self.ridge = check_nonneg(ridge, "ridge", positive=True)
        self.noise_floor = check_nonneg(noise_floor, "noise_floor", positive=True)
        self.min_dof = check_nonneg(min_dof, "min_dof", positive=True)
        self.fallback_var = check_nonneg(fallback_var, "fallback_var", positive=True)
        self._ridge_I = self.ridge * np.eye(self.in_dim)
        self._floor_I = self.noise_floor * np.eye(self.obs_dim)
        self._fit: dict | None = None

    # --- LocalModel ------------------------------------------------------------------------
    def update(self, s, a, s_next) -> None:
        self.buffer.push(self._x(s, a), as_vector(s_next, self.obs_dim, "s_next"))
        self._fit = None  # refit lazily on the next query

    def reset(self) -> None:
        self.buffer.clear()
        self._fit = None

    def update_fitted(self) -> None:
        """The buffer's rows were changed in place: refit on the next query."""
        self._fit = None

    @property
    def ready(self) -> bool:
        return self.buffer.count >= self.n

    @property
    def n_samples(self) -> int:
        """Transitions currently in the buffer, N ≤ n."""
        return self.buffer.count

    def predict(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        """z (13,) and eq. (12)'s R + noise_floor·I (13, 13) at x = [s, a]."""
        x = self._x(s, a)
        if self.buffer.count == 0:
            return x[: self.obs_dim].copy(), self.fallback_var * np.eye(self.obs_dim)
        return self.mean_x(x), self.conditional_cov()

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (13, 13), B (13, 6), c (13,)): eq. (12) is affine, z = [A B] x + c exactly."""
        self._x(s, a)
        n = self.obs_dim
        if self.buffer.count == 0:
            return np.eye(n), np.zeros((n, self.act_dim)), np.zeros(n)
        fit = self.fit()
        W = fit["W"]
        return W[:, :n].copy(), W[:, n:].copy(), fit["mu2"] - W @ fit["mu1"]

    # --- the fit ---------------------------------------------------------------------------
    def fit(self) -> dict:
        """Query-independent statistics of the buffer (N ≥ 1), cached until the next update.

        Keys: ``N``; ``mu`` (32,) and ``Sigma`` (32, 32), the joint empirical mean and
        covariance (/N) of [x, y]; ``mu1`` (19,), ``mu2`` (13,); ``Sigma11`` (19, 19) (unregularized);
        ``G`` = Σ11 + λI (19, 19); ``W`` = Σ21 (Σ11 + λI)⁻¹ (13, 19); ``R`` (13, 13) of eq.
        (12); ``noise`` (13, 13), the BLR noise covariance estimate; ``dof`` = tr of the hat
        matrix (effective number of fitted parameters, intercept included).
        """
        if self._fit is not None:
            return self._fit
        N = self.buffer.count
        if N == 0:
            raise ValueError("buffer: the linear fit needs at least one transition")
        Z = self.buffer.Z
        mu = Z.sum(axis=0) / N
        Zc = Z - mu
        D = self.in_dim
        Sigma = Zc.T @ Zc / N  # joint empirical covariance of [x, y] (32, 32 planar)
        Xc, Yc = Zc[:, :D], Zc[:, D:]
        Sigma11 = Sigma[:D, :D]
        Sigma12 = Sigma[:D, D:]
        G = Sigma11 + self._ridge_I  # ridge: Σ11 is singular for N ≤ 19
        # one solve for the slopes and for the hat matrix: G⁻¹ [Σ12 | Xcᵀ]
        sol = np.linalg.solve(G, np.concatenate([Sigma12, Xc.T], axis=1))
        Wt = sol[:, : self.obs_dim]  # (19, 13 planar) = Σ11⁻¹ Σ12
        R = Sigma[D:, D:] - Sigma12.T @ Wt  # eq. (12): Σ22 − Σ21 Σ11⁻¹ Σ12
        R = 0.5 * (R + R.T)
        E = Yc - Xc @ Wt  # in-sample residuals (N, 13)
        # hat matrix H = 11ᵀ/N + Xc (XcᵀXc + NλI)⁻¹ Xcᵀ; only its trace (the dof) is needed
        dof = 1.0 + (Xc * sol[:, self.obs_dim:].T).sum() / N
        noise = E.T @ E / max(N - dof, self.min_dof) + self._floor_I
        mu1, mu2 = mu[:D], mu[D:]
        self._fit = {
            "N": N, "mu": mu, "Sigma": Sigma, "mu1": mu1, "mu2": mu2, "Sigma11": Sigma11, "G": G, "W": Wt.T.copy(),
            "R": R, "noise": 0.5 * (noise + noise.T), "dof": dof,
        }
        return self._fit

    def mean_x(self, x: np.ndarray) -> np.ndarray:
        """z of eq. (12) at x = [s, a] (19,) (N ≥ 1): μ2 + Σ21 (Σ11 + λI)⁻¹ (x − μ1)."""
        fit = self.fit()
        return fit["mu2"] + fit["W"] @ (x - fit["mu1"])  # eq. (12)

    def conditional_cov(self) -> np.ndarray:
        """Eq. (12)'s R = Σ22 − Σ21 (Σ11 + λI)⁻¹ Σ12 plus noise_floor·I, (13, 13) (N ≥ 1)."""
        return self.fit()["R"] + self._floor_I

    def predictive_cov(self, s, a) -> np.ndarray:
        """Bayesian-linear-regression predictive covariance of z at (s, a), shape (13, 13).

        Read eq. (12) with the ridge as BLR: y = μ2 + W (x − μ1) + ε, ε ~ N(0, Σε), with a
        Gaussian prior on the slopes W whose precision is Nλ/σ² (the ridge). With x̃ = x − μ1,
        the posterior predictive covariance of a new s' is

            R(x) = Σε · (1 + 1/N + x̃ᵀ (XcᵀXc + NλI)⁻¹ x̃),

        the noise (1), the uncertainty of the intercept μ2 (1/N), and the uncertainty of the
        slopes, which grows as x leaves the span the buffer explored (≈ ‖x̃⊥‖²/(Nλ) for the
        part x̃⊥ outside it). Σε = EᵀE / max(N − df, min_dof) + σ²_min·I, with E the ridge
        residuals and df = tr(hat matrix); at n = 5 the residuals vanish and the floor σ²_min
        carries the scale. Before any data: ``fallback_var·I``.
        """
        return self.predictive_cov_x(self._x(s, a))

    def predictive_cov_x(self, x: np.ndarray) -> np.ndarray:
        """:meth:`predictive_cov` for x = [s, a] (19,) already checked."""
        if self.buffer.count == 0:
            return self.fallback_var * np.eye(self.obs_dim)
        fit = self.fit()
        xt = x - fit["mu1"]
        # x̃ᵀ (XcᵀXc + NλI)⁻¹ x̃ = x̃ᵀ G⁻¹ x̃ / N, since XcᵀXc + NλI = N·G
        q = xt @ np.linalg.solve(fit["G"], xt) / fit["N"]
        return fit["noise"] * (1.0 + 1.0 / fit["N"] + q)

    def _x(self, s, a) -> np.ndarray:
        return np.concatenate([as_vector(s, self.obs_dim, "s"), as_vector(a, self.act_dim, "a")])
