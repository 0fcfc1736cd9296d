"""Costs for the iLQG planner: the task cost −r of eq. (10) and a generic quadratic cost.

**TaskCost** works in normalized coordinates (``vcskill.task.normalize_obs`` /
``normalize_action``), where the quantities of eq. (10) read, for a task of n DOFs (planar n = 3:
s'[10], s'[3:6], a[3:6]; spatial n = 6: s'[19], s'[6:12], a[6:12])

    Δy_{t+1}/Δy_d^Lmt = s'[3n+1],    f_{t+1}/f^upperLmt = s'[n:2n],    k_t/k^upperLmt = (a[n:2n] + 1)/2,

so that (with (w_dis, w_f, w_stf) of the task, eq. 10)

    −r_t = w_dis s'[3n+1] + w_f ‖s'[n:2n]‖∞² + w_stf ‖(a[n:2n] + 1)/2‖∞²      (r_end aside).

**Smoothing of the ∞-norms.** ‖v‖∞² = max_i v_i² is replaced by the log-sum-exp soft maximum of
the squares, with temperature τ::

    smax_τ(v) = τ log Σ_i exp(v_i²/τ),      0 ≤ smax_τ(v) − ‖v‖∞² ≤ τ log N      (N = n, the DOFs),

(the lower bound: the largest term alone; the upper: N equal terms). It is C^∞, convex (a convex
increasing function of the convex v_i²) and its exact Hessian is positive semi-definite, so the
planner needs no Gauss–Newton approximation. With τ = 0.01 the error is ≤ 0.011 per ∞-norm term
(planar; 0.018 spatial), i.e. the smoothed −r exceeds the true one by at most (w_f + w_stf) τ log n
≈ 0.012 per step (0.020 spatial).

**Overload (eq. 11).** The overload branch r_end = −1 for |f_i| > f_i^Lmt is a step, useless to a
gradient method; it is replaced by a convex softplus hinge per DOF on the normalized wrench::

    φ(f) = (w_over/β) [log(1 + e^{β(f − 1)}) + log(1 + e^{β(−f − 1)})],

a smooth version of w_over·max(0, |f| − 1): 0 < φ(f) − w_over·max(0, |f| − 1) ≤ w_over (log 2 + e^{−β})/β,
the excess being largest at |f| = 1 and decaying as e^{−β(1 − |f|)} inside the limits. Defaults
w_over = 10 (an overshoot of 10 % of the limit costs as much as the −1 of eq. 11), β = 20.

**Progress (optional).** −w_ξ s'[4n] rewards insertion depth ξ (default w_ξ = 0: eq. 10 has none;
the success bonus r_end = +1 of eq. 11 is not modelled).

**Stage split.** r_t(a_t, s_{t+1}) of eq. (10) scores an action and the state it leads to, so the
action term lives in the running cost and the state terms score each *next* state:
l(s_t, a_t, t) = c_a(a_t) + [t ≥ 1] c_s(s_t), l_f(s_H) = c_s(s_H), and
Σ_t l + l_f = −Σ_{t<H} r_t exactly (without r_end). For H = 1: minimize c_a(a_0) + c_s(s_1).
"""

from __future__ import annotations

import math

import numpy as np

from vcskill.task import TaskConfig


def _smax_sq(v: list[float], tau: float) -> tuple[float, list[float]]:
    """smax_τ(v) and the softmax weights p = softmax(v²/τ), on a short list (no numpy overhead)."""
    z = [vi * vi for vi in v]
    z_max = max(z)
    e = [math.exp((zi - z_max) / tau) for zi in z]  # shifted by the max: no overflow
    s = sum(e)
    return z_max + tau * math.log(s), [ei / s for ei in e]


def _smax_sq_derivatives(v: list[float], tau: float) -> tuple[float, list[float], list[list[float]]]:
    """Value, gradient and exact Hessian of smax_τ(v) as lists (see smooth_max_sq_derivatives)."""
    value, p = _smax_sq(v, tau)
    pv = [pi * vi for pi, vi in zip(p, v, strict=True)]
    c = 4.0 / tau
    N = len(v)
    hess = [[-c * pv[i] * pv[j] for j in range(N)] for i in range(N)]
    for i in range(N):
        hess[i][i] += c * pv[i] * v[i] + 2.0 * p[i]
    return value, [2.0 * x for x in pv], hess


def smooth_max_sq(v: np.ndarray, temperature: float) -> float:
    """smax_τ(v) = τ log Σ exp(v_i²/τ), the smoothed ‖v‖∞², v (N,): 0 ≤ smax_τ(v) − ‖v‖∞² ≤ τ log N."""
    return _smax_sq(np.asarray(v, dtype=float).ravel().tolist(), temperature)[0]


def smooth_max_sq_derivatives(v: np.ndarray, temperature: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Value, gradient (N,) and exact Hessian (N, N) of smax_τ(v) (``smooth_max_sq``).

    With p = softmax(v²/τ): ∂/∂v_i = 2 p_i v_i and
    ∂²/∂v_i∂v_j = 2 p_i δ_ij + (4/τ) v_i v_j (p_i δ_ij − p_i p_j)   (PSD).
    """
    value, grad, hess = _smax_sq_derivatives(np.asarray(v, dtype=float).ravel().tolist(), temperature)
    return value, np.array(grad), np.array(hess)


def _softplus(y: float) -> float:
    """log(1 + e^y) without overflow."""
    return max(y, 0.0) + math.log1p(math.exp(-abs(y)))


def _sigmoid(y: float) -> float:
    """1 / (1 + e^−y) without overflow."""
    return 0.5 * (1.0 + math.tanh(0.5 * y))


class TaskCost:
    """−r of eq. (10) in normalized coordinates, smoothed, plus the overload penalty of eq. (11).

    State s: normalized state (4n+1,) of eq. (8); action a: normalized action (2n,) in [−1, 1]; n the
    task's DOFs.
    Implements the ``vcskill.planning.ilqg.Cost`` protocol; see the module docstring for the
    terms, the smoothing and its error bounds.
    """

    def __init__(
        self,
        task: TaskConfig,
        *,
        temperature: float = 0.01,
        overload_weight: float = 10.0,
        overload_sharpness: float = 20.0,
        progress_weight: float = 0.0,
        action_weights=None,
        energy_weight: float = 0.0,
    ):
        for name, value in (
            ("temperature", temperature),
            ("overload_sharpness", overload_sharpness),
        ):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
        for name, value in (("overload_weight", overload_weight), ("progress_weight", progress_weight)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: must be a non-negative finite number, got {value!r}")
        self.task = task
        n = task.n_dof
        self.state_dim, self.act_dim = task.state_dim, task.act_dim
        sl = task.obs_slices
        self._E = sl["e"]  # normalized deviation e/(f^Lmt/k^Lmt), s[0:n]
        self._F = sl["f"]  # normalized wrench f/f^Lmt, s[n:2n]
        self._DY = task.dy_index  # normalized Δy/Δy_d^Lmt, s[3n+1]
        self._XI = task.xi_index  # insertion fraction ξ, s[4n]
        self._K = slice(n, 2 * n)  # stiffness part of the normalized action
        self.w_dis, self.w_f, self.w_stf = (float(w) for w in task.reward_weights)
        self.temperature = float(temperature)
        """τ of the log-sum-exp soft maximum."""
        self.overload_weight = float(overload_weight)
        """w_over: slope of the overload hinge per unit of normalized wrench beyond the limit."""
        self.overload_sharpness = float(overload_sharpness)
        """β of the softplus hinge (in 1/normalized wrench)."""
        self.progress_weight = float(progress_weight)
        """w_ξ of the optional progress bonus −w_ξ ξ'."""
        weights = np.zeros(self.act_dim) if action_weights is None else np.asarray(action_weights, dtype=float)
        if weights.shape != (self.act_dim,) or not np.all(np.isfinite(weights)) or np.any(weights < 0):
            raise ValueError(f"action_weights: must be {self.act_dim} non-negative numbers, got {action_weights!r}")
        if not (math.isfinite(energy_weight) and energy_weight >= 0):
            raise ValueError(f"energy_weight: must be a non-negative finite number, got {energy_weight!r}")
        self.action_weights = weights
        """w_a: optional trust-region cost Σ w_a,i (a_i − ā_i)² (not in the paper): a local model fitted
        on 5 transitions says little far from them, so the planner is kept near ``action_center``."""
        self.action_center = np.zeros(self.act_dim)
        """ā (2n,), set by the MPC each step (e.g. no increment, the previous stiffness)."""
        self.energy_weight = float(energy_weight)
        """w_p: optional cost w_p ‖e'‖² on the predicted normalized deviation — the largest possible
        potential energy ½ k^Lmt e² of eq. (6) in units of (f^Lmt)²/k^Lmt (not in the paper)."""

    @property
    def smoothing_error_bound(self) -> float:
        """Upper bound on (smoothed − exact) of the ∞-norm terms per step: (w_f + w_stf) τ log n."""
        return (self.w_f + self.w_stf) * self.temperature * math.log(float(self.task.n_dof))

    # --- the two stage terms (n-vectors as Python floats: numpy overhead dominates at this size) ---
    def action_cost(self, a: np.ndarray) -> float:
        """c_a(a) = w_stf smax_τ((a[n:2n] + 1)/2), the stiffness term of eq. (10); a (2n,)."""
        k01 = [0.5 * (ai + 1.0) for ai in a[self._K].tolist()]  # k/k^Lmt
        d = a - self.action_center
        return self.w_stf * _smax_sq(k01, self.temperature)[0] + float(self.action_weights @ (d * d))

    def state_cost(self, s: np.ndarray) -> float:
        """c_s(s') = w_dis s'[3n+1] + w_f smax_τ(s'[n:2n]) + Σ_i φ(s'[n+i]) − w_ξ s'[4n]; s (4n+1,)."""
        _E = self._E
        f = s[self._F].tolist()
        beta = self.overload_sharpness
        overload = sum(_softplus(beta * (fi - 1.0)) + _softplus(-beta * (fi + 1.0)) for fi in f)
        return float(
            self.w_dis * s[self._DY]  # eq. (10), displacement
            + self.w_f * _smax_sq(f, self.temperature)[0]  # eq. (10), force
            + self.overload_weight / beta * overload  # eq. (11), overload branch (smoothed)
            - self.progress_weight * s[self._XI]
            + self.energy_weight * float(s[_E] @ s[_E])  # eq. (6), largest possible potential energy
        )

    def action_cost_derivatives(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradient (2n,) and exact Hessian (2n, 2n) of ``action_cost``."""
        _K = self._K
        k01 = [0.5 * (ai + 1.0) for ai in a[_K].tolist()]
        _, g, h = _smax_sq_derivatives(k01, self.temperature)
        grad = np.zeros(self.act_dim)
        hess = np.zeros((self.act_dim, self.act_dim))
        grad[_K] = g
        grad[_K] *= 0.5 * self.w_stf  # chain rule through k/k^Lmt = (a + 1)/2
        hess[_K, _K] = h
        hess[_K, _K] *= 0.25 * self.w_stf
        grad += 2.0 * self.action_weights * (a - self.action_center)
        hess += np.diag(2.0 * self.action_weights)
        return grad, hess

    def state_cost_derivatives(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gradient (4n+1,) and exact Hessian (4n+1, 4n+1) of ``state_cost``."""
        _E, _F = self._E, self._F
        f = s[_F].tolist()
        beta = self.overload_sharpness
        w_f = self.w_f
        w_over = self.overload_weight
        _, g, h = _smax_sq_derivatives(f, self.temperature)
        grad = np.zeros(self.state_dim)
        hess = np.zeros((self.state_dim, self.state_dim))
        for i, fi in enumerate(f):
            sig_hi = _sigmoid(beta * (fi - 1.0))  # φ' = w_over (σ_hi − σ_lo), φ'' = w_over β Σ σ(1 − σ)
            sig_lo = _sigmoid(-beta * (fi + 1.0))
            g[i] = w_f * g[i] + w_over * (sig_hi - sig_lo)
            h[i] = [w_f * hij for hij in h[i]]
            h[i][i] += w_over * beta * (sig_hi * (1.0 - sig_hi) + sig_lo * (1.0 - sig_lo))
        grad[_F] = g
        grad[self._DY] = self.w_dis
        grad[self._XI] = -self.progress_weight
        grad[_E] = 2.0 * self.energy_weight * s[_E]
        hess[_F, _F] = h
        hess[_E, _E] = 2.0 * self.energy_weight * np.eye(self.task.n_dof)
        return grad, hess

    # --- the ilqg Cost protocol -----------------------------------------------------------
    def running(self, x: np.ndarray, u: np.ndarray, t: int) -> float:
        """l(s_t, a_t, t) = c_a(a_t) + [t ≥ 1] c_s(s_t) (s_0 is given, so it is not scored)."""
        value = self.action_cost(u)
        if t > 0:
            value += self.state_cost(x)
        return value

    def running_derivatives(self, x: np.ndarray, u: np.ndarray, t: int):
        """(l_x (4n+1,), l_u (2n,), l_xx, l_uu, l_ux (2n, 4n+1)); l_ux = 0."""
        l_u, l_uu = self.action_cost_derivatives(u)
        if t > 0:
            l_x, l_xx = self.state_cost_derivatives(x)
        else:
            l_x, l_xx = np.zeros(self.state_dim), np.zeros((self.state_dim, self.state_dim))
        return l_x, l_u, l_xx, l_uu, np.zeros((self.act_dim, self.state_dim))

    def terminal(self, x: np.ndarray) -> float:
        """l_f(s_H) = c_s(s_H)."""
        return self.state_cost(x)

    def terminal_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(l_x (4n+1,), l_xx (4n+1, 4n+1)) of the terminal cost."""
        return self.state_cost_derivatives(x)


class QuadraticCost:
    """l(x, u) = ½xᵀQx + ½uᵀRu + uᵀNx + qᵀx + rᵀu,  l_f(x) = ½xᵀQ_f x + q_fᵀx.

    Q (n, n), Q_f (n, n) symmetric PSD; R (m, m) symmetric PD; N (m, n); q, q_f (n,); r (m,).
    Time-invariant; the LQR oracle of the tests and a generic building block.
    """

    def __init__(self, Q, R, Q_f, *, N=None, q=None, r=None, q_f=None):
        self.Q = np.asarray(Q, dtype=float)
        self.R = np.asarray(R, dtype=float)
        self.Q_f = np.asarray(Q_f, dtype=float)
        n, m = self.Q.shape[0], self.R.shape[0]
        if self.Q.shape != (n, n) or self.Q_f.shape != (n, n) or self.R.shape != (m, m):
            raise ValueError(f"Q, Q_f: expected ({n}, {n}); R: expected ({m}, {m})")
        self.N = np.zeros((m, n)) if N is None else np.asarray(N, dtype=float)
        self.q = np.zeros(n) if q is None else np.asarray(q, dtype=float)
        self.r = np.zeros(m) if r is None else np.asarray(r, dtype=float)
        self.q_f = np.zeros(n) if q_f is None else np.asarray(q_f, dtype=float)
        if self.N.shape != (m, n) or self.q.shape != (n,) or self.r.shape != (m,) or self.q_f.shape != (n,):
            raise ValueError("N, q, r, q_f: shapes must be (m, n), (n,), (m,), (n,)")

    def running(self, x, u, t):
        return float(
            0.5 * x @ self.Q @ x + 0.5 * u @ self.R @ u + u @ self.N @ x + self.q @ x + self.r @ u
        )

    def running_derivatives(self, x, u, t):
        return (
            self.Q @ x + self.N.T @ u + self.q,
            self.R @ u + self.N @ x + self.r,
            self.Q,
            self.R,
            self.N,
        )

    def terminal(self, x):
        return float(0.5 * x @ self.Q_f @ x + self.q_f @ x)

    def terminal_derivatives(self, x):
        return self.Q_f @ x + self.q_f, self.Q_f
