"""Prior: the clamped-spring model of eq. (13), its matrices F_t, B_t (15, 16) and Jacobian.

Physical units (SI), s = [e, f, Δf, Δx, ξ] (eq. 8), a = [Δx_d, k] (eq. 2), u = e + Δx_d, each block
with one entry per DOF of the task (n = 3 planar, 6 spatial; ``TaskConfig.dofs``):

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
from vcskill.task import TaskConfig

PAPER_ETA = (0.99, 0.99, 0.99)
"""The paper's clamping probabilities η of eq. (13) (§III.C): every DOF almost surely clamped (given per
planar DOF (x, y, w); a spatial task takes each DOF's kind's value, ``TaskConfig.per_dof``)."""


def check_eta(task: TaskConfig, eta, name: str = "eta") -> np.ndarray:
    """η (n,) of ``task`` from 3 values (x, y, w: expanded by DOF kind) or n values, each in [0, 1]."""
    eta = np.asarray(eta, dtype=float)
    if eta.shape not in ((3,), (task.n_dof,)) or not np.all((eta >= 0) & (eta <= 1)):
        raise ValueError(f"{name}: must be 3 (x, y, w) or {task.n_dof} probabilities in [0, 1], got {eta}")
    return task.per_dof(eta)


def state_blocks(task: TaskConfig) -> tuple[slice, slice, slice, slice, int]:
    """(e, f, Δf, Δx slices, ξ index) of the state (8) of ``task``."""
    sl = task.obs_slices
    return sl["e"], sl["f"], sl["df"], sl["dx"], task.xi_index


class SpringPrior(LocalModel):
    """Eq. (13) clamped-spring prior, with the error covariance of its own recent predictions.

    Parameters
    ----------
    task:
        Limits (normalization) and hole depth H.
    eta:
        Clamping probabilities η (n,), or (3,) per planar DOF; default PAPER_ETA = (0.99, 0.99, 0.99)
        (§III.C).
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
        self.eta = check_eta(task, PAPER_ETA if eta is None else eta)
        self.n_dof = task.n_dof
        self.state_dim, self.act_dim = task.state_dim, task.act_dim
        self._E, self._F, self._DF, self._DX, self._XI = state_blocks(task)
        self.n = check_count(n, "n")
        self.default_var = check_nonneg(default_var, "default_var", positive=True)
        self.p_floor = check_nonneg(p_floor, "p_floor")
        # normalization constants, cached (the TaskConfig properties rebuild arrays per call)
        self._S = task.obs_scale  # (4n + 1,)
        self._step = task.step_limit  # (n,)
        self._k_half = 0.5 * task.stiffness_limit  # (n,)
        self._H = task.hole_depth
        self._errors = np.zeros((self.n, self.state_dim))
        self._head = 0
        self._count = 0
        self._P: np.ndarray | None = None

    # --- eq. (13) in physical units --------------------------------------------------------
    def predict_physical(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Eq. (13) in SI units: s (..., 4n + 1), a (..., 2n) -> ŝ' (..., 4n + 1). Broadcasts."""
        s = np.asarray(s, dtype=float)
        a = np.asarray(a, dtype=float)
        eta, n = self.eta, self.n_dof
        u = s[..., self._E] + a[..., :n]  # e_t + Δx_d,t
        e1 = eta * u  # eq. (13): ê = diag(η)(e + Δx_d)
        f1 = a[..., n:] * e1  # eq. (13): f̂ = diag(k) ê
        df1 = f1 - s[..., self._F]  # eq. (13): Δf̂ = f̂ − f
        dx1 = (1.0 - eta) * u  # eq. (13): Δx̂ = (I − diag(η))(e + Δx_d)
        xi1 = s[..., self._XI] - dx1[..., 1] / self._H  # eq. (13): ξ̂ = ξ − Δŷ/H (y is DOF 1)
        return np.concatenate([e1, f1, df1, dx1, xi1[..., None]], axis=-1)

    def transition_matrices_physical(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(F_t (4n+1, 4n+1), B_t (4n+1, 2n)) of eqs. (15, 16) in SI units at the stiffness of ``a``.

        B_t is printed transposed in the paper; (4n+1, 2n) is the shape that multiplies a.
        """
        n, N = self.n_dof, self.state_dim
        k = np.asarray(a, dtype=float)[n:]
        eta = self.eta
        col = np.zeros((N, n))  # ∂ŝ'/∂u, the first block column of (15) and of (16)
        col[self._E] = np.diag(eta)
        col[self._F] = np.diag(eta * k)
        col[self._DF] = np.diag(eta * k)
        col[self._DX] = np.diag(1.0 - eta)
        col[self._XI, 1] = (eta[1] - 1.0) / self._H  # [0,1,0,…](diag(η) − I), with the 1/H
        F = np.zeros((N, N))  # eq. (15)
        F[:, self._E] = col
        F[self._DF, self._F] = -np.eye(n)
        F[self._XI, self._XI] = 1.0
        B = np.zeros((N, self.act_dim))  # eq. (16): stiffness columns zero
        B[:, :n] = col
        return F, B

    # --- normalized coordinates ------------------------------------------------------------
    def _k(self, a_n: np.ndarray) -> np.ndarray:
        return (a_n[..., self.n_dof:] + 1.0) * self._k_half  # k = (a_n + 1)/2 · k_lmt

    def _denorm_a(self, a_n: np.ndarray) -> np.ndarray:
        return np.concatenate([a_n[..., : self.n_dof] * self._step, self._k(a_n)], axis=-1)

    def mean(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Normalized ŝ' for normalized s (..., 4n + 1), a (..., 2n): denormalize → (13) → normalize."""
        s = np.asarray(s, dtype=float)
        a = np.asarray(a, dtype=float)
        return self.predict_physical(s * self._S, self._denorm_a(a)) / self._S

    def transition_matrices(self, a) -> tuple[np.ndarray, np.ndarray]:
        """The paper's (F_t, B_t) of (15, 16) in normalized coordinates.

        F_n = S⁻¹ F S, B_n = S⁻¹ B D; ŝ'_n = F_n s_n + B_n a_n exactly (eq. 14's mean). B_n's
        stiffness columns are zero as in the paper; for ∂/∂k use :meth:`linearize`.
        """
        a = as_vector(a, self.act_dim, "a")
        F, B = self.transition_matrices_physical(self._denorm_a(a))
        S = self._S
        D = np.concatenate([self._step, self._k_half])
        return F * (S[None, :] / S[:, None]), B * (D[None, :] / S[:, None])

    def jacobian_stiffness(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        """∂ŝ'_n/∂a_n[n:] (4n+1, n): f̂' = k∘η∘u is bilinear, so ∂f̂'_i/∂k_i = η_i u_i."""
        n, _E, _F, _DF = self.n_dof, self._E, self._F, self._DF
        u = s[_E] * self._S[_E] + a[:n] * self._step  # physical e + Δx_d
        g = self.eta * u * self._k_half  # ∂f̂'/∂a_n,k = η u · k_lmt/2   (chain rule through k(a_n))
        J = np.zeros((self.state_dim, n))
        J[_F] = np.diag(g / self._S[_F])
        J[_DF] = np.diag(g / self._S[_DF])
        return J

    # --- LocalModel ------------------------------------------------------------------------
    @property
    def P(self) -> np.ndarray:
        """Average error covariance of the last ≤ n predictions (4n+1, 4n+1), normalized units."""
        if self._P is None:
            if self._count == 0:
                self._P = self.default_var * np.eye(self.state_dim)
            else:
                E = self._errors[: self._count]
                P = E.T @ E / self._count + self.p_floor * np.eye(self.state_dim)
                self._P = 0.5 * (P + P.T)
        return self._P

    @property
    def n_errors(self) -> int:
        """How many prediction errors P is averaged over (≤ n)."""
        return self._count

    def update(self, s, a, s_next) -> None:
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        s_next = as_vector(s_next, self.state_dim, "s_next")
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
        """(ŝ' (4n+1,), P (4n+1, 4n+1)), normalized."""
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        return self.mean(s, a), self.P.copy()

    def linearize(self, s, a) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact Jacobian (A (4n+1, 4n+1), B (4n+1, 2n)) at (s, a) and c with A s + B a + c = ŝ'.

        A = F_n (the mean is linear in s at fixed k); B = B_n with its stiffness columns filled
        by :meth:`jacobian_stiffness`.
        """
        s = as_vector(s, self.state_dim, "s")
        a = as_vector(a, self.act_dim, "a")
        A, B = self.transition_matrices(a)
        B[:, self.n_dof:] = self.jacobian_stiffness(s, a)
        return A, B, self.mean(s, a) - A @ s - B @ a
