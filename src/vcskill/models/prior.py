"""Prior: the clamped-spring model of eq. (13), its matrices F_t, B_t (15, 16) and Jacobian.

Physical units (SI), s = [e, f, Δf, Δx, ξ] (eq. 8), a = [Δx_d, k] (eq. 2), u = e + Δx_d:

    ê'  = η ∘ u                     (the clamped part of the reference step stays as deviation)
    f̂'  = k ∘ ê'                    (spring wrench at the action's stiffness)
    Δf̂' = f̂' − f
    Δx̂' = (1 − η) ∘ u               (the unclamped part is followed)
    ξ̂'  = ξ − Δŷ'/H                 (+y is the hole's opening, so moving down deepens ξ)

The paper writes ξ̂' = ξ − Δŷ/d with d the hole depth, but its matrix row of (15, 16),
[0,1,0](diag(η) − I), drops the 1/d: with ξ = depth/H dimensionless and Δy in metres the 1/H
is required, and we keep it (docs/models.md).

The model is linear in (s, Δx_d) at fixed k — that is (14): ŝ' = F_t s + B_t a with F_t, B_t of
(15, 16) evaluated at the action's k_t, B_t's stiffness columns zero — and bilinear in (u, k)
through f̂' = k ∘ η ∘ u. ``linearize`` returns the exact Jacobian, including ∂/∂k, which the
planner needs to choose a stiffness; ``transition_matrices`` returns the paper's (F_t, B_t).

Everything public works in NORMALIZED coordinates (vcskill.task): s = S s_n with
S = diag(task.obs_scale), a = D a_n + o with D = diag(Δx_lmt, k_lmt/2), o = (0, k_lmt/2). So
F_n = S⁻¹ F S, B_n = S⁻¹ B D (B o = 0 because B's stiffness columns are zero), and the mean is
computed as denormalize → eq. (13) → normalize, exactly.
"""

from __future__ import annotations

import numpy as np

from vcskill.models.base import LocalModel
from vcskill.models.linear import DEFAULT_VAR, as_vector, check_count, check_nonneg
from vcskill.task import ACT_DIM, OBS_DIM, TaskConfig

PAPER_ETA = (0.99, 0.99, 0.99)
"""The paper's clamping probabilities η of eq. (13) (§III.C): every DOF almost surely clamped."""

_E, _F, _DF, _DX, _XI = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), 12  # eq. (8)


class SpringPrior(LocalModel):
    """Eq. (13) clamped-spring prior, with the error covariance of its own recent predictions.

    Parameters
    ----------
    task:
        Limits (normalization) and hole depth H.
    eta:
        Clamping probabilities η (3,); default PAPER_ETA = (0.99, 0.99, 0.99) (§III.C).
    n:
        How many of its own last prediction errors the prior remembers (paper: the same n = 5
        as R_fitting) for P = the average error covariance (eq. 14 text).
    default_var:
        P = default_var·I while it has no error to average (normalized units²; default the
        paper's Table I Prior error, E‖err‖²/13 ≈ 3.6e-3).
    p_floor:
        Added to the diagonal of the averaged P (default 1e-6, an error std of 1e-3 — 0.04 N):
        n ≤ 13 errors give a rank-n matrix; the floor keeps it positive definite so the Kalman
        gain (18) is defined in every direction and says "trust the prior" where it has not
        erred.

    ``update(s, a, s')`` stores the error s' − ŝ'(s, a); ``predict`` returns (ŝ', P) with
    P = (1/N) Σᵢ εᵢ εᵢᵀ + p_floor·I, the (uncentred) average error covariance
    E[(s − ŝ)(s − ŝ)ᵀ] of the eq. (14) text. ``ready`` is always True.
    """

    def __init__(
        self,
        task: TaskConfig,
        eta=None,
        n: int = 5,
        default_var: float = DEFAULT_VAR,
        p_floor: float = 1e-6,
    ):
        self.task = task
        eta = np.asarray(PAPER_ETA if eta is None else eta, dtype=float)
        if eta.shape != (3,) or not np.all((eta >= 0) & (eta <= 1)):
            raise ValueError(f"eta: must be three probabilities in [0, 1], got {eta}")
        self.eta = eta
        self.n = check_count(n, "n")
        self.default_var = check_nonneg(default_var, "default_var", positive=True)
        self.p_floor = check_nonneg(p_floor, "p_floor")
        # normalization constants, cached (the TaskConfig properties rebuild arrays per call)
        self._S = task.obs_scale  # (13,)
        self._step = task.step_limit  # (3,)
        self._k_half = 0.5 * task.stiffness_limit  # (3,)
        self._H = task.hole_depth
        self._errors = np.zeros((self.n, OBS_DIM))
        self._head = 0
        self._count = 0
        self._P: np.ndarray | None = None

    # --- eq. (13) in physical units --------------------------------------------------------
    def predict_physical(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Eq. (13) in SI units: s (..., 13), a (..., 6) -> ŝ' (..., 13). Broadcasts."""
        s = np.asarray(s, dtype=float)
        a = np.asarray(a, dtype=float)
        eta = self.eta
        u = s[..., _E] + a[..., :3]  # e_t + Δx_d,t
        e1 = eta * u  # eq. (13): ê = diag(η)(e + Δx_d)
        f1 = a[..., 3:] * e1  # eq. (13): f̂ = diag(k) ê
        df1 = f1 - s[..., _F]  # eq. (13): Δf̂ = f̂ − f
        dx1 = (1.0 - eta) * u  # eq. (13): Δx̂ = (I − diag(η))(e + Δx_d)
        xi1 = s[..., _XI] - dx1[..., 1] / self._H  # eq. (13): ξ̂ = ξ − Δŷ/H
        return np.concatenate([e1, f1, df1, dx1, xi1[..., None]], axis=-1)

    def transition_matrices_physical(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F_t (13, 13), B_t (13, 6)) of eqs. (15, 16) in SI units at the stiffness of ``a``.

        B_t is printed transposed in the paper; (13, 6) is the shape that multiplies a.
        """
        k = np.asarray(a, dtype=float)[3:]
        eta = self.eta
        col = np.zeros((OBS_DIM, 3))  # ∂ŝ'/∂u, the first block column of (15) and of (16)
        col[_E] = np.diag(eta)
        col[_F] = np.diag(eta * k)
        col[_DF] = np.diag(eta * k)
        col[_DX] = np.diag(1.0 - eta)
        col[_XI, 1] = (eta[1] - 1.0) / self._H  # [0,1,0](diag(η) − I), with the 1/H
        F = np.zeros((OBS_DIM, OBS_DIM))  # eq. (15)
        F[:, _E] = col
        F[_DF, _F] = -np.eye(3)
        F[_XI, _XI] = 1.0
        B = np.zeros((OBS_DIM, ACT_DIM))  # eq. (16): stiffness columns zero
        B[:, :3] = col
        return F, B

    # --- normalized coordinates ------------------------------------------------------------
    def _k(self, a_n: np.ndarray) -> np.ndarray:
        return (a_n[..., 3:] + 1.0) * self._k_half  # k = (a_n + 1)/2 · k_lmt

    def _denorm_a(self, a_n: np.ndarray) -> np.ndarray:
        return np.concatenate([a_n[..., :3] * self._step, self._k(a_n)], axis=-1)

    def mean(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Normalized ŝ' for normalized s (..., 13), a (..., 6): denormalize → (13) → normalize."""
        s = np.asarray(s, dtype=float)
        a = np.asarray(a, dtype=float)
        return self.predict_physical(s * self._S, self._denorm_a(a)) / self._S

    def transition_matrices(self, a) -> tuple[np.ndarray, np.ndarray]:
        """The paper's (F_t (13, 13), B_t (13, 6)) of (15, 16) in normalized coordinates.

        F_n = S⁻¹ F S, B_n = S⁻¹ B D; ŝ'_n = F_n s_n + B_n a_n exactly (eq. 14's mean). B_n's
        stiffness columns are zero as in the paper; for ∂/∂k use :meth:`linearize`.
        """
        a = as_vector(a, ACT_DIM, "a")
        F, B = self.transition_matrices_physical(self._denorm_a(a))
        S = self._S
        D = np.concatenate([self._step, self._k_half])
        return F * (S[None, :] / S[:, None]), B * (D[None, :] / S[:, None])

    def jacobian_stiffness(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """∂ŝ'_n/∂a_n[3:] (13, 3): f̂' = k∘η∘u is bilinear, so ∂f̂'_i/∂k_i = η_i u_i."""
        u = s[_E] * self._S[_E] + a[:3] * self._step  # physical e + Δx_d
        g = self.eta * u * self._k_half  # ∂f̂'/∂a_n,k = η u · k_lmt/2   (chain rule through k(a_n))
        J = np.zeros((OBS_DIM, 3))
        J[_F] = np.diag(g / self._S[_F])
        J[_DF] = np.diag(g / self._S[_DF])
        return J

    # --- LocalModel ------------------------------------------------------------------------
    @property
    def P(self) -> np.ndarray:
        """Average error covariance of the last ≤ n predictions (13, 13), normalized units."""
        if self._P is None:
            if self._count == 0:
                self._P = self.default_var * np.eye(OBS_DIM)
            else:
                E = self._errors[: self._count]
                P = E.T @ E / self._count + self.p_floor * np.eye(OBS_DIM)
                self._P = 0.5 * (P + P.T)
        return self._P

    @property
    def n_errors(self) -> int:
        """How many prediction errors P is averaged over (≤ n)."""
        return self._count

    def update(self, s, a, s_next) -> None:
        s = as_vector(s, OBS_DIM, "s")
        a = as_vector(a, ACT_DIM, "a")
        s_next = as_vector(s_next, OBS_DIM, "s_next")
        self._errors[self._head] = s_next - self.mean(s, a)  # s_{i+1} − ŝ_{i+1|i}
        self._head = (self._head + 1) % self.n
        self._count = min(self._count + 1, self.n)
        self._P = None

    def reset(self) -> None:
        self._head = 0
        self._count = 0
        self._P = None

    @property
    def ready(self) -> bool:
        return True

    def predict(self, s, a) -> tuple[np.ndarray, np.ndarray]:
        """(ŝ' (13,), P (13, 13)), normalized."""
        s = as_vector(s, OBS_DIM, "s")
        a = as_vector(a, ACT_DIM, "a")
        return self.mean(s, a), self.P.copy()

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact Jacobian (A (13, 13), B (13, 6)) at (s, a) and c with A s + B a + c = ŝ'.

        A = F_n (the mean is linear in s at fixed k); B = B_n with its stiffness columns filled
        by :meth:`jacobian_stiffness`.
        """
        s = as_vector(s, OBS_DIM, "s")
        a = as_vector(a, ACT_DIM, "a")
        A, B = self.transition_matrices(a)
        B[:, 3:] = self.jacobian_stiffness(s, a)
        return A, B, self.mean(s, a) - A @ s - B @ a
