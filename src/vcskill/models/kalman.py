"""KLMF: Kalman-filter fusion of the spring prior (13–16) with the linear fit (12), eqs. (14, 17, 18).

Prediction stage (14):  ŝ_{t+1|t} = F_t s_t + B_t a_t  (the prior's exact eq. 13 prediction),
                        P_{t+1|t}  from the prior's recent prediction errors (``p_mode``).
Measurement:            z_{t+1} of eq. (12), with covariance R_{t+1} (``r_mode``).
Gain (18):              K_t = P_{t+1|t} (P_{t+1|t} + R_{t+1})⁻¹.
Posterior (17):         ŝ_{t+1} = ŝ_{t+1|t} + K_t (z_{t+1} − ŝ_{t+1|t}),
                        P_{t+1} = P_{t+1|t} − K_t P_{t+1|t}.

Sizes follow the task: s of N = 4n + 1 entries (13 planar, 25 spatial), a of 2n.

Choices the paper leaves open (docs/models.md):

* ``p_mode="one_step"`` (default): P_{t+1|t} = the average error covariance of the prior's last
  n one-step predictions, (1/n) Σ (s_{i+1} − ŝ_{i+1|i})(…)ᵀ + p_floor·I. s_t is observed, so the
  prior's error is model error — the process-noise term Q that (14) leaves out — and that
  average is a direct estimate of the covariance of ŝ_{t+1|t}'s error.
  ``p_mode="propagated"``: eq. (14) literally, P_{t+1|t} = F_t P_{t|t} F_tᵀ (+ p_floor·I) with
  P_{t|t} that same average. F_t has only 4 non-zero columns (e and ξ), so F P Fᵀ has rank ≤ 4:
  errors of f, Δf, Δx at t are dropped, and the Δx error of a free (unclamped) step — sign
  opposite to the e error — is not representable; the gain can then only correct along F's
  columns.
* ``r_mode="blr"`` (default): R = the Bayesian-linear-regression predictive covariance of the fit
  (:meth:`LinearGaussianFit.predictive_cov`): noise estimate with a floor times
  (1 + 1/N + x̃ᵀ(XcᵀXc + NλI)⁻¹x̃). ``r_mode="conditional"``: eq. (12)'s R (+ noise floor), the
  residual scatter — ≈ 0 when 5 samples fit 19 parameters exactly, which makes K ≈ I and KLMF ≈
  Linear.
* ``P_fixed`` / ``R_fixed``: constant (N, N) matrices replacing the estimates (ablations, tests).
* Before the buffer holds ``min_samples`` (default n) transitions the prior alone predicts
  (``ready`` False until n), as Algorithm 1 refits only when R_fitting is full.
"""

from __future__ import annotations

import numpy as np

from vcskill.models.fusion import PriorAndFit
from vcskill.models.linear import DEFAULT_VAR, as_vector
from vcskill.task import TaskConfig


def _fixed(M, name: str, dim: int) -> np.ndarray | None:
    if M is None:
        return None
    M = np.asarray(M, dtype=float)
    if M.shape != (dim, dim) or not np.isfinite(M).all():
        raise ValueError(f"{name}: must be a finite ({dim}, {dim}) matrix")
    if not np.allclose(M, M.T) or np.linalg.eigvalsh(0.5 * (M + M.T)).min() < 0:
        raise ValueError(f"{name}: must be symmetric positive semi-definite")
    return 0.5 * (M + M.T)


class KalmanLocalModel(PriorAndFit):
    """KLMF (eqs. 12, 14, 17, 18): prior prediction corrected toward the linear fit by K.

    Parameters
    ----------
    task, eta:
        Prior of eq. (13) (η defaults to PAPER_ETA).
    n:
        FIFO length of R_fitting and of the prior's error memory (paper: 5).
    ridge, noise_floor:
        λ and σ²_min of the linear fit (see :class:`LinearGaussianFit`).
    p_mode:
        "one_step" (default) or "propagated" (eq. 14 literally) — see the module docstring.
    r_mode:
        "blr" (default) or "conditional" (eq. 12's R).
    p_floor, default_var:
        Prior error covariance floor and its value before any error was seen
        (:class:`SpringPrior`).
    P_fixed, R_fixed:
        Optional constant P_{t+1|t} / R (N, N), symmetric PSD, overriding the estimates.
    min_samples:
        Transitions needed before fusing (1 ≤ min_samples ≤ n; default n).
    residual_fit:
        Fit eq. (12) to the prior's residual (see ``update``; docs/models.md).
    eta_online, eta_strength, eta_optimistic:
        Estimate η of the prior (13) from R_fitting (:class:`~vcskill.models.eta.ClampingEstimator`,
        η0 = ``eta``, κ = ``eta_strength``, η̂ ≤ η0 if ``eta_optimistic``); off by default (the
        paper's constant η).

    Attributes after each fused ``predict``/``linearize``: ``gain`` K (N, N) (zeros while the
    prior alone predicts), ``P_pred`` P_{t+1|t}, ``R`` R_{t+1} (N, N).
    """

    def __init__(
        self,
        task: TaskConfig,
        n: int = 5,
        eta=None,
        ridge: float = 1e-3,
        noise_floor: float = 1e-4,
        p_mode: str = "one_step",
        r_mode: str = "blr",
        p_floor: float = 1e-6,
        default_var: float = DEFAULT_VAR,
        P_fixed=None,
        R_fixed=None,
        min_samples: int | None = None,
        residual_fit: bool = False,
        eta_online: bool = False,
        eta_strength: float = 1.0,
        eta_optimistic: bool = False,
    ):
        if p_mode not in ("one_step", "propagated"):
            raise ValueError(f"p_mode: must be 'one_step' or 'propagated', got {p_mode!r}")
        if r_mode not in ("blr", "conditional"):
            raise ValueError(f"r_mode: must be 'blr' or 'conditional', got {r_mode!r}")
        super().__init__(task, n, eta, ridge, noise_floor, p_floor, default_var, min_samples,
                         eta_online=eta_online, eta_strength=eta_strength, eta_optimistic=eta_optimistic)
        self.p_mode = p_mode
        self.residual_fit = bool(residual_fit)
        # residual_fit: eq. (12) is fitted to the prior's residual s' − ŝ'_prior(s, a), so z = ŝ'_prior + fit.
        # Input directions the buffer never excited (e.g. an action held constant) then keep the
        # prior's sensitivity instead of the ridge's zero slope, and K (Bl − Bp) cannot turn the
        # prior's large ∂e/∂Δx_d into spurious cross-DOF slopes.
        self.r_mode = r_mode
        N = self.state_dim
        self.P_fixed = _fixed(P_fixed, "P_fixed", N)
        self.R_fixed = _fixed(R_fixed, "R_fixed", N)
        self._I = np.eye(N)
        self._next = np.zeros((self.n, N))
        """s' of each transition in the fit's ring buffer, row for row (residual_fit)."""
        self.gain = np.zeros((N, N))
        self.P_pred: np.ndarray | None = None
        self.R: np.ndarray | None = None

    # --- LocalModel ------------------------------------------------------------------------
    def update(self, s, a, s_next) -> None:
        if not self.residual_fit:
            return super().update(s, a, s_next)
        s, a = as_vector(s, self.state_dim, "s"), as_vector(a, self.act_dim, "a")
        s_next = as_vector(s_next, self.state_dim, "s_next")
        self.prior.update(s, a, s_next)
        self._next[self.linear.buffer.next_row] = s_next
        self.linear.update(s, a, s_next - self.prior.mean(s, a))
        if self.eta_online:
            self._recompute_residuals()

    def _recompute_residuals(self) -> None:
        """Every stored residual against the prior's η̂ now in force. Residuals taken against the η̂ of
        their own update would make z = ŝ'_prior + fit wrong at the very points fitted."""
        buffer = self.linear.buffer
        n = self.state_dim
        for row, x in enumerate(buffer.X):
            buffer.Y[row] = self._next[row] - self.prior.mean(x[:n], x[n:])  # s' − ŝ'(13) for (12)
        self.linear.update_fitted()

    def reset(self) -> None:
        super().reset()
        self.gain = np.zeros_like(self._I)

    def predict(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean ŝ_{t+1} (N,) and covariance P_{t+1} (N, N) of eq. (17)."""
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        if not self.fusing:
            self.gain = np.zeros_like(self._I)
            return self.prior.mean(s, a), self.prior.P.copy()
        mean, cov, _, _ = self._fuse(s, a)
        return mean, cov

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, c) of the posterior mean with K held fixed at (s, a).

        ŝ = (I − K)(A_p x + c_p) + K (A_l x + c_l) around x = [s, a], so
        A = (I − K) A_p + K A_l, B = (I − K) B_p + K B_l, c = ŝ − A s − B a.
        """
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        if not self.fusing:
            self.gain = np.zeros_like(self._I)
            return self.prior.linearize(s, a)
        mean, _, Ap, Bp = self._fuse(s, a)
        if Ap is None:
            Ap, Bp, _ = self.prior.linearize(s, a)
        K = self.gain
        Al, Bl, _ = self.linear.linearize(s, a)
        if self.residual_fit:  # the fit is a correction of the prior: z = ŝ'_prior + fit
            Al, Bl = Ap + Al, Bp + Bl
        A = Ap + K @ (Al - Ap)
        B = Bp + K @ (Bl - Bp)
        return A, B, mean - A @ s - B @ a

    # --- the filter ------------------------------------------------------------------------
    def _fuse(self, s: np.ndarray, a: np.ndarray):
        """Eqs. (14, 17, 18) at (s, a); sets gain, P_pred, R.

        Returns (mean (N,), cov (N, N), A_p, B_p), the prior's Jacobian if it was needed
        (``p_mode="propagated"``), else (None, None).
        """
        prior = self.prior
        # eq. (14): ŝ_{t+1|t} = F_t s_t + B_t a_t, the prior's exact prediction
        s_prior = prior.mean(s, a)
        Ap = Bp = None
        if self.P_fixed is not None:
            P = self.P_fixed
        elif self.p_mode == "one_step":
            P = prior.P  # average error covariance of the prior's last n one-step predictions
        else:
            Ap, Bp, _ = prior.linearize(s, a)  # A_p is F_t (15) in normalized coordinates
            P = Ap @ prior.P @ Ap.T + prior.p_floor * self._I  # eq. (14): P_{t+1|t} = F P_{t|t} Fᵀ
        x = np.concatenate([s, a])
        z = self.linear.mean_x(x)  # eq. (12)
        if self.residual_fit:
            z = z + s_prior
        if self.R_fixed is not None:
            R = self.R_fixed
        elif self.r_mode == "blr":
            R = self.linear.predictive_cov_x(x)
        else:
            R = self.linear.conditional_cov()  # eq. (12)'s R
        # eq. (18): K = P (P + R)⁻¹ = ((P + R)⁻¹ P)ᵀ, P and R symmetric
        K = np.linalg.solve(P + R, P).T
        mean = s_prior + K @ (z - s_prior)  # eq. (17)
        cov = P - K @ P  # eq. (17)
        cov = 0.5 * (cov + cov.T)  # = P (P + R)⁻¹ R, symmetric in exact arithmetic
        self.gain, self.P_pred, self.R = K, P, R
        return mean, cov, Ap, Bp
