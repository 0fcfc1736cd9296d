"""Average: normal-inverse-Wishart fusion (guided policy search) and a plain weighted average.

**NIWLocalModel** — the "Average" row of Table I, the data fusion of guided policy search
(Levine & Abbeel 2014; Fu et al. 2016; the paper's refs. [15, 19, 25]). The joint y = [x, s']
(32,), x = [s, a] (19,), gets a normal-inverse-Wishart prior (μ0, Φ, m, n0); with the buffer's
empirical mean μ̂ and covariance S (divided by N) the posterior covariance is

    Σ = [N·S + Φ + (N·m/(N + m)) (μ̂ − μ0)(μ̂ − μ0)ᵀ] / (N + n0),

and the dynamics follow by conditioning Σ as in (12). Our prior is analytic, so (μ0, Φ) is
built as a joint Gaussian at the empirical input mean μ̂_x: with the prior's exact linear map
[A_p B_p], c_p at μ̂_x (``SpringPrior.linearize``), its error covariance P, and an input
covariance C (default the empirical one, S_xx + λI),

    μ0 = [μ̂_x, M μ̂_x + c_p],   Σ0 = [[C, C Mᵀ], [M C, M C Mᵀ + P]],   Φ = n0·Σ0,   M = [A_p B_p].

Σ0 conditioned alone gives exactly s' = M x + c_p with covariance P. The empirical S gets the
linear fit's ridge λ on its x block (as in :class:`LinearGaussianFit`), so m, n0 → 0 is exactly
Linear and m, n0 → ∞ is exactly the prior's linearization at μ̂_x.

With the default C = S_xx + λI the fused slope is exactly the weighted average
(N·W_lin + n0·M)/(N + n0) — the paper's remark that the NIW fusion "is equivalent to a weighted
average synthesizer".

Mean: ``mean="blend"`` (default) uses the NIW posterior mean (N·μ̂ + m·μ0)/(N + m) (Fu et al.
2016), the mean that goes with the (N·m/(N+m)) scatter term above; ``mean="empirical"`` keeps μ̂
as the GPS code does (there μ0 comes from a GMM fitted to the same data).

Defaults m = n0 = 1: GPS's DynamicsPriorGMM with strength 1 (m = 1, n0 ≈ 1, Φ = m·Σ_gmm); the
prior counts as one pseudo-observation against the buffer's N = 5.

**WeightedAverageModel** — ŝ = (1 − w) ŝ_prior + w z, a Kalman update with the constant scalar
gain K = w·I (w = 0.5: the plain 50/50 average), an extra Table I row.
"""

from __future__ import annotations

import numpy as np

from vcskill.models.fusion import PriorAndFit
from vcskill.models.linear import (
    DEFAULT_VAR,
    as_vector,
    check_nonneg,
)
from vcskill.task import TaskConfig


class NIWLocalModel(PriorAndFit):
    """NIW ("Average") fusion of the spring prior and the buffer statistics, conditioned as (12).

    Parameters
    ----------
    task, eta:
        The prior of eq. (13).
    n:
        FIFO length (paper: 5).
    m, n0:
        NIW prior strengths (≥ 0): m weighs μ0 in the mean, n0 the covariance Φ = n0·Σ0.
        Default 1 and 1 (GPS).
    ridge:
        λ on the empirical input covariance (as in :class:`LinearGaussianFit`).
    mean:
        "blend" (default, NIW posterior mean) or "empirical" (GPS: μ̂).
    input_cov:
        "empirical" (default): C = S_xx + λI; or a positive float v: C = v·I, a broad input
        prior in the manner of GPS's GMM prior, under which unexplored input directions take
        the prior's slope.
    min_samples:
        Transitions needed before fusing (default n); before, the prior alone predicts.
    """

    def __init__(
        self,
        task: TaskConfig,
        n: int = 5,
        m: float = 1.0, n0: float = 1.0,  # NIW strengths of μ0 and Φ
        eta=None,
        ridge: float = 1e-3,
        mean: str = "blend",
        input_cov="empirical",
        p_floor: float = 1e-6,
        default_var: float = DEFAULT_VAR,
        min_samples: int | None = None,
        eta_online: bool = False,
        eta_optimistic: bool = False,
    ):
        if mean not in ("blend", "empirical"):
            raise ValueError(f"mean: must be 'blend' or 'empirical', got {mean!r}")
        if not (isinstance(input_cov, str) and input_cov == "empirical"):
            if isinstance(input_cov, str):
                raise ValueError(f"input_cov: must be 'empirical' or a positive number, got {input_cov!r}")
            input_cov = check_nonneg(input_cov, "input_cov", positive=True)
        super().__init__(task, n, eta, ridge, 1e-4, p_floor, default_var, min_samples,  # the fit's default floor
                         eta_online=eta_online, eta_optimistic=eta_optimistic)
        self.m = check_nonneg(m, "m")
        self.n0 = check_nonneg(n0, "n0")
        self.ridge = self.linear.ridge
        self.mean_mode = mean
        self.input_cov = input_cov
        self._fit: tuple | None = None

    def update(self, s, a, s_next) -> None:
        super().update(s, a, s_next)
        self._fit = None

    def reset(self) -> None:
        super().reset()
        self._fit = None

    def fit(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(W (13, 19), c (13,), cov (13, 13)): s' ~ N(W x + c, cov) from the NIW posterior."""
        if self._fit is not None:
            return self._fit
        pts = self.linear.buffer.Z  # (N, 32) rows [s, a, s']
        N = pts.shape[0]
        if N == 0:
            raise ValueError("buffer: the NIW fit needs at least one transition")
        D = self.linear.in_dim
        mu_hat = pts.mean(axis=0)
        diff = pts - mu_hat
        S = diff.T @ diff / N  # empirical covariance (/N)
        S[:D, :D] += self.ridge * np.eye(D)  # the linear fit's ridge (m, n0 → 0 gives Linear)
        # NIW prior (μ0, Φ) from the spring prior's linear map at the empirical input mean
        mx = mu_hat[:D]
        A_p, B_p, c_p = self.prior.linearize(mx[: self.state_dim], mx[self.state_dim:])
        M = np.concatenate([A_p, B_p], axis=1)  # (13, 19)
        C = S[:D, :D].copy() if self.input_cov == "empirical" else self.input_cov * np.eye(D)
        CMt = C @ M.T
        Sigma0 = np.block([[C, CMt], [CMt.T, M @ CMt + self.prior.P]])
        mu0 = np.concatenate([mx, M @ mx + c_p])
        d = mu_hat - mu0
        n0, m = self.n0, self.m
        # NIW posterior covariance (Levine & Abbeel 2014; Fu et al. 2016), Φ = n0·Σ0
        Sigma = (N * S + n0 * Sigma0 + (N * m / (N + m)) * np.outer(d, d)) / (N + n0)
        Sigma = 0.5 * (Sigma + Sigma.T)
        mu = (N * mu_hat + m * mu0) / (N + m) if self.mean_mode == "blend" else mu_hat
        # condition as in eq. (12)
        W = np.linalg.solve(Sigma[:D, :D], Sigma[:D, D:]).T  # Σ21 Σ11⁻¹ (13, 19)
        c = mu[D:] - W @ mu[:D]
        cov = Sigma[D:, D:] - W @ Sigma[:D, D:]  # Σ22 − Σ21 Σ11⁻¹ Σ12
        self._fit = (W, c, 0.5 * (cov + cov.T))
        return self._fit

    def predict(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        """Mean (13,) and covariance (13, 13) of s'."""
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        if not self.fusing:
            return self.prior.mean(s, a), self.prior.P.copy()
        W, c, cov = self.fit()
        return W @ np.concatenate([s, a]) + c, cov.copy()

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c): the NIW conditional is affine, exact."""
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        if not self.fusing:
            return self.prior.linearize(s, a)
        W, c, _ = self.fit()
        return W[:, : self.state_dim].copy(), W[:, self.state_dim:].copy(), c.copy()


class WeightedAverageModel(PriorAndFit):
    """ŝ = (1 − w)·ŝ_prior + w·z: the prior (13) and the linear fit (12) averaged with weight w.

    A Kalman update (17) with the constant gain K = w·I: w = 0 is the prior, w = 1 Linear,
    w = 0.5 (default) the plain average. Covariance (Joseph form, independent errors):
    (1 − w)²·P + w²·R with P the prior's error covariance and R the fit's BLR predictive
    covariance. Before ``min_samples`` (default n) transitions the prior alone predicts.
    """

    def __init__(
        self,
        task: TaskConfig,
        n: int = 5,
        weight: float = 0.5,
        eta=None,
        ridge: float = 1e-3,
        noise_floor: float = 1e-4,
        p_floor: float = 1e-6,
        default_var: float = DEFAULT_VAR,
        min_samples: int | None = None,
        eta_online: bool = False,
        eta_optimistic: bool = False,
    ):
        w = check_nonneg(weight, "weight")
        if w > 1:
            raise ValueError(f"weight: must lie in [0, 1], got {weight!r}")
        self.weight = w
        super().__init__(task, n, eta, ridge, noise_floor, p_floor, default_var, min_samples,
                         eta_online=eta_online, eta_optimistic=eta_optimistic)

    def predict(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        s_prior = self.prior.mean(s, a)
        if not self.fusing:
            return s_prior, self.prior.P.copy()
        w = self.weight
        x = np.concatenate([s, a])
        mean = s_prior + w * (self.linear.mean_x(x) - s_prior)  # eq. (17) with K = w·I
        cov = (1 - w) ** 2 * self.prior.P + w**2 * self.linear.predictive_cov_x(x)
        return mean, cov

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        Ap, Bp, cp = self.prior.linearize(s, a)
        if not self.fusing:
            return Ap, Bp, cp
        Al, Bl, cl = self.linear.linearize(s, a)
        w = self.weight
        return (1 - w) * Ap + w * Al, (1 - w) * Bp + w * Bl, (1 - w) * cp + w * cl
