"""Control-limited iLQG (Tassa, Mansard, Todorov 2014, "Control-limited differential dynamic
programming", ICRA) — the trajectory optimizer of the paper's MPC (§III.B, Algorithm 1).

Problem, for a horizon H ≥ 1 (the paper uses H = 1)::

    minimize_{u_0..u_{H-1}}  Σ_{t<H} l(x_t, u_t, t) + l_f(x_H)
    subject to               x_{t+1} = f(x_t, u_t),  x_0 given,  lower_t ≤ u_t ≤ upper_t.

One iteration (docs/planning.md gives the full derivation):

1. **Backward pass.** Quadratic model of the action-value function along the current
   trajectory (Tassa, Erez, Todorov 2012, eq. 5; no second derivatives of f — that is the
   "iLQG" of Todorov & Li rather than full DDP)::

       Q_x  = l_x  + Aᵀ V_x'            Q_u  = l_u  + Bᵀ V_x'
       Q_xx = l_xx + Aᵀ V_xx' A         Q_uu = l_uu + Bᵀ V_xx' B       Q_ux = l_ux + Bᵀ V_xx' A

   The feedforward step solves the box QP of Tassa et al. 2014 eq. (11) with
   ``mujoco.mju_boxQP``::

       k = argmin_δu ½ δuᵀ (Q_uu + λI) δu + δuᵀ Q_u   s.t.  lower − u ≤ δu ≤ upper − u

   and the feedback gain (eq. 14 there) is K_f = −(Q_uu + λI)_ff⁻¹ Q_ux,f on the free
   dimensions f (reusing the box-QP's Cholesky factor), K = 0 on the clamped rows: a clamped
   control cannot respond to a state perturbation. The value function is then propagated with
   the unregularized Q_uu (Tassa 2012 eq. 11)::

       V_x  = Q_x  + Kᵀ Q_uu k + Kᵀ Q_u  + Q_uxᵀ k
       V_xx = Q_xx + Kᵀ Q_uu K + Kᵀ Q_ux + Q_uxᵀ K
       ΔV   = [Σ kᵀ Q_u,  Σ ½ kᵀ Q_uu k]

2. **Forward pass with backtracking line search** over α ∈ ``alphas`` (default 10^linspace(0, −3, 11),
   as Tassa's iLQG.m)::

       û_t = clamp(u_t + α k_t + K_t (x̂_t − x_t), lower_t, upper_t),   x̂_{t+1} = f(x̂_t, û_t)

   accepted when the actual reduction is positive and its ratio to the expected reduction
   −(α ΔV_1 + α² ΔV_2) exceeds ``z_min``. Only accepted trajectories replace the current one,
   so **the cost never increases across iterations** (``ILQGResult.cost_history``).

3. **Levenberg–Marquardt schedule** on λ (Tassa 2012 §II.F): a failed backward pass (Q_uu + λI
   not positive definite on the free set, non-finite numbers) or a failed line search increases
   λ ← max(λ_min, λ·Δ), Δ ← max(Δ·λ_factor, λ_factor); an accepted step decreases
   Δ ← min(Δ/λ_factor, 1/λ_factor), λ ← λ·Δ (0 once below λ_min).

Stops on: small feedforward step (mean_t max_i |k_t,i| / (|u_t,i| + 1) < ``tol_grad``), small
expected decrease −(ΔV_1 + ΔV_2) < ``tol_fun`` (both tests only while λ < 1e−5, else k is merely
damped), small accepted cost decrease (< ``tol_fun``), λ > ``reg_max``, or ``max_iter``.

Interfaces
----------
``dynamics(x, u) -> (x_next (n,), A (n, n), B (n, m))``: the next state and the Jacobians
∂f/∂x, ∂f/∂u at (x, u). Each forward-pass call returns the Jacobians too, so the accepted
trajectory comes with its linearization and no separate derivative sweep is needed.
``vcskill.planning.model_dynamics`` adapts any ``LocalModel`` (``linearize -> (A, B, c)``).

``cost``: an object with ``running(x, u, t) -> float``, ``terminal(x) -> float``,
``running_derivatives(x, u, t) -> (l_x, l_u, l_xx, l_uu, l_ux)`` and
``terminal_derivatives(x) -> (l_x, l_xx)`` (shapes (n,), (m,), (n, n), (m, m), (m, n)); see
``vcskill.planning.cost``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import mujoco
import numpy as np
from scipy.linalg.lapack import dpotrs

#: ``dynamics(x (n,), u (m,)) -> (x_next (n,), A (n, n), B (n, m))``.
Dynamics = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]

#: Line-search step sizes, Tassa's iLQG.m default: 10^linspace(0, −3, 11).
DEFAULT_ALPHAS = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))

# Status strings of ILQGResult.status.
CONVERGED_GRADIENT = "converged_gradient"
"""The feedforward step k became negligible (a KKT point of the box-constrained problem)."""
CONVERGED_COST = "converged_cost"
"""An accepted step decreased the cost, or the next full step promises to, by less than ``tol_fun``."""
MAX_ITER = "max_iter"
"""``max_iter`` iterations ran without meeting a convergence test."""
REGULARIZATION_LIMIT = "regularization_limit"
"""λ exceeded ``reg_max``: no descent step could be found (the best trajectory is returned)."""

#: Tassa's iLQG.m: the small-gradient test only counts when λ is this small (else k is damped).
_REG_FOR_GRADIENT_TEST = 1e-5


class Cost(Protocol):
    """Running cost l(x, u, t) and terminal cost l_f(x) with analytic derivatives."""

    def running(self, x: np.ndarray, u: np.ndarray, t: int) -> float:
        """l(x_t, u_t, t)."""
        ...

    def running_derivatives(
        self, x: np.ndarray, u: np.ndarray, t: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(l_x (n,), l_u (m,), l_xx (n, n), l_uu (m, m), l_ux (m, n))."""
        ...

    def terminal(self, x: np.ndarray) -> float:
        """l_f(x_H)."""
        ...

    def terminal_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(l_x (n,), l_xx (n, n)) of the terminal cost."""
        ...


@dataclass
class ILQGResult:
    """Outcome of one ``ilqg`` solve."""

    actions: np.ndarray
    """Optimized controls u_0..u_{H-1}, shape (H, m); always inside [lower, upper]."""
    states: np.ndarray
    """States x_0..x_H of the rollout of ``actions``, shape (H+1, n)."""
    cost: float
    """Total cost Σ l(x_t, u_t, t) + l_f(x_H) of that rollout."""
    iterations: int
    """Backward passes run (outer iterations)."""
    status: str
    """One of CONVERGED_GRADIENT, CONVERGED_COST, MAX_ITER, REGULARIZATION_LIMIT."""
    cost_history: np.ndarray
    """Cost of the initial rollout, then after each accepted step; non-increasing, shape (≥1,)."""
    feedforward: np.ndarray
    """k of the last backward pass, shape (H, m)."""
    gains: np.ndarray
    """K of the last backward pass, shape (H, m, n); zero rows on clamped controls."""
    regularization: float
    """λ at exit."""

    @property
    def converged(self) -> bool:
        """True when a convergence test (gradient or cost) stopped the solver."""
        return self.status in (CONVERGED_GRADIENT, CONVERGED_COST)


def linear_dynamics(A: np.ndarray, B: np.ndarray, c: np.ndarray | None = None) -> Dynamics:
    """Dynamics of the affine system x' = A x + B u + c (A (n, n), B (n, m), c (n,))."""
    A = np.ascontiguousarray(A, dtype=float)
    B = np.ascontiguousarray(B, dtype=float)
    c = np.zeros(A.shape[0]) if c is None else np.asarray(c, dtype=float)

    def dynamics(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return A @ x + B @ u + c, A, B

    return dynamics


def _as_bounds(value, name: str, H: int, m: int) -> np.ndarray:
    if isinstance(value, np.ndarray) and value.shape == (H, m) and value.dtype == float and value.flags.c_contiguous:
        if np.isnan(value).any():
            raise ValueError(f"{name}: contains NaN")
        return value  # already in shape: the MPC passes the same arrays every step
    arr = np.asarray(value, dtype=float)
    if arr.shape in ((), (m,)):
        arr = np.broadcast_to(arr, (H, m))
    if arr.shape != (H, m):
        raise ValueError(f"{name}: expected a scalar or shape ({m},) or ({H}, {m}), got {arr.shape}")
    if np.isnan(arr).any():
        raise ValueError(f"{name}: contains NaN")
    return np.ascontiguousarray(arr)


def ilqg(
    x0: np.ndarray,
    u_init: np.ndarray,
    dynamics: Dynamics,
    cost: Cost,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    max_iter: int = 50,
    tol_fun: float = 1e-9,
    tol_grad: float = 1e-7,
    reg_init: float = 0.0,
    reg_min: float = 1e-6,
    reg_max: float = 1e10,
    reg_factor: float = 1.6,
    alphas: tuple[float, ...] | np.ndarray = DEFAULT_ALPHAS,
    z_min: float = 0.0,
) -> ILQGResult:
    """Minimize Σ l(x_t, u_t, t) + l_f(x_H) over box-bounded controls (module docstring).

    x0: initial state, shape (n,). u_init: initial controls, shape (H, m), H ≥ 1 (clamped into
    the bounds first). lower, upper: control bounds, scalar, shape (m,) or (H, m); ±inf allowed.
    max_iter: outer iterations (backward passes); 0 returns the rollout of u_init.
    tol_fun: stop when an accepted step reduces the cost, or the next full step promises to,
    by less than this (absolute). Near a smooth minimum with curvature h this leaves the controls
    within about sqrt(2 tol_fun / h) of it; tol_grad is the finer test.
    tol_grad: stop when mean_t max_i |k_t,i| / (|u_t,i| + 1) < tol_grad (and λ < 1e−5).
    reg_init, reg_min, reg_max, reg_factor: λ₀, λ_min, λ_max, λ-factor of the schedule.
    alphas: line-search step sizes, tried in order. z_min: minimum accepted ratio of actual
    to expected cost reduction (the actual reduction must also be > 0).
    Returns an ILQGResult; raises ValueError on malformed input or a non-finite initial rollout.
    """
    x0 = np.asarray(x0, dtype=float)
    u = np.array(u_init, dtype=float, ndmin=2)
    if x0.ndim != 1:
        raise ValueError(f"x0: expected shape (n,), got {x0.shape}")
    if not np.isfinite(x0).all():
        raise ValueError("x0: contains NaN or inf")
    if u.ndim != 2 or u.shape[0] < 1:
        raise ValueError(f"u_init: expected shape (H, m) with H >= 1, got {u.shape}")
    if not np.isfinite(u).all():
        raise ValueError("u_init: contains NaN or inf")
    H, m = u.shape
    n = x0.shape[0]
    lo = _as_bounds(lower, "lower", H, m)
    hi = _as_bounds(upper, "upper", H, m)
    if (lo > hi).any():
        raise ValueError("lower: exceeds upper in some dimension")
    if max_iter < 0:
        raise ValueError(f"max_iter: must be >= 0, got {max_iter}")
    if not (reg_factor > 1.0):
        raise ValueError(f"reg_factor: must be > 1, got {reg_factor}")
    np.clip(u, lo, hi, out=u)

    # --- initial rollout (also yields the linearization A_t, B_t) ---
    x = np.empty((H + 1, n))
    A = np.empty((H, n, n))
    B = np.empty((H, n, m))
    x[0] = x0
    J = 0.0
    for t in range(H):
        x_next, A_t, B_t = dynamics(x[t], u[t])
        x_next = np.asarray(x_next, dtype=float)
        if x_next.shape != (n,) or np.shape(A_t) != (n, n) or np.shape(B_t) != (n, m):
            raise ValueError(
                f"dynamics: expected shapes ({n},), ({n}, {n}), ({n}, {m}); got "
                f"{x_next.shape}, {np.shape(A_t)}, {np.shape(B_t)}"
            )
        x[t + 1] = x_next
        A[t] = A_t
        B[t] = B_t
        J += cost.running(x[t], u[t], t)
    J += cost.terminal(x[H])
    if not (np.isfinite(J) and np.isfinite(x).all() and np.isfinite(A).all() and np.isfinite(B).all()):
        raise ValueError("dynamics/cost: the rollout of u_init is not finite")

    # --- work arrays, allocated once ---
    l_x = np.empty((H + 1, n))
    l_u = np.empty((H, m))
    l_xx = np.empty((H + 1, n, n))
    l_uu = np.empty((H, m, m))
    l_ux = np.empty((H, m, n))
    k = np.zeros((H, m))
    K = np.zeros((H, m, n))
    x_new = np.empty_like(x)
    u_new = np.empty_like(u)
    A_new = np.empty_like(A)
    B_new = np.empty_like(B)
    qp_res = np.zeros(m)
    qp_R = np.zeros((m, m + 7))  # mju_boxQP needs n·(n+7) of scratch; the factor sits in front
    qp_index = np.zeros(m, dtype=np.int32)
    eye_m = np.eye(m)

    lam = float(reg_init)
    dlam = 1.0
    history = [J]
    status = MAX_ITER
    need_derivatives = True
    iterations = 0

    def increase_reg() -> bool:
        """Tassa 2012 §II.F increase; False once λ exceeds reg_max."""
        nonlocal lam, dlam
        dlam = max(dlam * reg_factor, reg_factor)
        lam = max(lam * dlam, reg_min)
        return lam <= reg_max

    while iterations < max_iter:
        iterations += 1
        if need_derivatives:
            for t in range(H):
                l_x[t], l_u[t], l_xx[t], l_uu[t], l_ux[t] = cost.running_derivatives(x[t], u[t], t)
            l_x[H], l_xx[H] = cost.terminal_derivatives(x[H])
            need_derivatives = False

        # --- backward pass, retried with a larger λ until every Q_uu + λI is PD (on the free set) ---
        while True:
            ok = True
            dV1 = 0.0
            dV2 = 0.0
            V_x = l_x[H]
            V_xx = l_xx[H]
            for t in range(H - 1, -1, -1):
                A_t = A[t]
                B_t = B[t]
                VA = V_xx @ A_t
                Q_u = l_u[t] + B_t.T @ V_x  # Tassa 2012 eq. (5b)
                Q_ux = l_ux[t] + B_t.T @ VA  # (5d)
                Q_uu = l_uu[t] + B_t.T @ (V_xx @ B_t)  # (5e)
                Q_uu_reg = Q_uu + lam * eye_m if lam > 0.0 else Q_uu
                # Box QP, Tassa 2014 eq. (11); warm start from the previous k_t (their §III.B).
                du_lo = lo[t] - u[t]
                du_hi = hi[t] - u[t]
                np.minimum(np.maximum(k[t], du_lo, out=qp_res), du_hi, out=qp_res)
                nfree = mujoco.mju_boxQP(qp_res, qp_R, qp_index, Q_uu_reg, Q_u, du_lo, du_hi)
                if nfree < 0:
                    ok = False  # Q_uu + λI not PD on the free subspace
                    break
                k_t = k[t]
                k_t[:] = qp_res
                K_t = K[t]
                K_t[:] = 0.0  # clamped rows stay zero
                if nfree > 0:
                    # Tassa 2014 eq. (14): K_f = −(Q_uu,ff + λI)⁻¹ Q_ux,f with the boxQP's Cholesky
                    # factor (row-major lower triangle in the first nfree² entries of R).
                    free = qp_index[:nfree]
                    L = qp_R.ravel()[: nfree * nfree].reshape(nfree, nfree)
                    sol, info = dpotrs(L.T, Q_ux[free], lower=0)
                    if info != 0:
                        ok = False
                        break
                    K_t[free] = -sol
                # Expected reduction terms and value update with the unregularized Q_uu, Tassa 2012
                # eq. (11a-c). V at t = 0 is never used (x_0 is fixed), so it is not formed.
                Quu_k = Q_uu @ k_t
                dV1 += float(k_t @ Q_u)
                dV2 += 0.5 * float(k_t @ Quu_k)
                if t > 0:
                    Q_x = l_x[t] + A_t.T @ V_x  # (5a)
                    Q_xx = l_xx[t] + A_t.T @ VA  # (5c)
                    KT_Qux = K_t.T @ Q_ux
                    V_x = Q_x + K_t.T @ (Quu_k + Q_u) + Q_ux.T @ k_t
                    V_xx = Q_xx + K_t.T @ Q_uu @ K_t + KT_Qux + KT_Qux.T
                    V_xx = 0.5 * (V_xx + V_xx.T)
            # A non-finite Q_u or Q_uu shows up in k, hence in ΔV; a non-finite Q_ux in K is caught
            # by the forward pass (its rollout is rejected).
            if ok and np.isfinite(V_xx).all() and np.isfinite(dV1 + dV2):
                break
            if not increase_reg():
                status = REGULARIZATION_LIMIT
                break
        if status == REGULARIZATION_LIMIT:
            break

        # --- small feedforward step: a KKT point of the box-constrained problem ---
        if lam < _REG_FOR_GRADIENT_TEST:
            g_norm = float((np.abs(k) / (np.abs(u) + 1.0)).max(axis=1).sum()) / H
            if g_norm < tol_grad:
                status = CONVERGED_GRADIENT
                break
            if -(dV1 + dV2) < tol_fun:
                # The full step promises less than tol_fun: any measured change would be rounding.
                status = CONVERGED_COST
                break

        # --- forward pass with backtracking line search ---
        accepted = False
        for alpha in alphas:
            x_new[0] = x0
            J_new = 0.0
            for t in range(H):
                u_t = u[t] + alpha * k[t] + K[t] @ (x_new[t] - x[t])
                np.minimum(np.maximum(u_t, lo[t], out=u_t), hi[t], out=u_new[t])  # feedback may leave the box
                x_next, A_new[t], B_new[t] = dynamics(x_new[t], u_new[t])
                x_new[t + 1] = x_next
                J_new += cost.running(x_new[t], u_new[t], t)
            J_new += cost.terminal(x_new[H])
            dcost = J - J_new  # NaN compares False: a non-finite rollout is never accepted
            expected = -alpha * (dV1 + alpha * dV2)  # Tassa 2012 §II.E
            z = dcost / expected if expected > 0 else np.sign(dcost)
            if dcost > 0.0 and z > z_min:
                if not (np.isfinite(x_new).all() and np.isfinite(A_new).all() and np.isfinite(B_new).all()):
                    continue  # a state the cost ignores, or a Jacobian, blew up
                accepted = True
                break

        if accepted:
            # Tassa 2012 §II.F decrease.
            dlam = min(dlam / reg_factor, 1.0 / reg_factor)
            lam = lam * dlam if lam * dlam > reg_min else 0.0
            x, x_new = x_new, x
            u, u_new = u_new, u
            A, A_new = A_new, A
            B, B_new = B_new, B
            J = J_new
            history.append(J)
            need_derivatives = True
            if dcost < tol_fun:
                status = CONVERGED_COST
                break
        elif not increase_reg():
            status = REGULARIZATION_LIMIT
            break

    return ILQGResult(
        actions=u.copy(),
        states=x.copy(),
        cost=float(J),
        iterations=iterations,
        status=status,
        cost_history=np.asarray(history),
        feedforward=k.copy(),
        gains=K.copy(),
        regularization=lam,
    )
