"""Planning: box-constrained iLQG, the task cost of eq. (10, 11) and the MPC policy.

Oracles: the finite-horizon Riccati recursion (LQR), the condensed QP of an affine-quadratic
problem, scipy's L-BFGS-B on box-constrained problems, central finite differences, the exact
max of eq. (10) as computed by ``vcskill.reward``. The tests use their own small linear systems
so they do not depend on ``vcskill.models``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from vcskill.planning import (
    MPCPolicy,
    QuadraticCost,
    TaskCost,
    ilqg,
    linear_dynamics,
    model_dynamics,
    smooth_max_sq,
    smooth_max_sq_derivatives,
)
from vcskill.reward import reward_terms
from vcskill.task import ACT_DIM, OBS_DIM, TaskConfig, denormalize_action, denormalize_obs

TIGHT = {"tol_fun": 1e-14, "tol_grad": 1e-12, "max_iter": 100}


# --- problem generators and oracles ----------------------------------------------------------
def random_spd(rng, n, low=0.5):
    M = rng.normal(size=(n, n))
    return M @ M.T / n + low * np.eye(n)


def random_stable(rng, n, radius=0.95):
    A = rng.normal(size=(n, n))
    return A * (radius / max(abs(np.linalg.eigvals(A))))


def riccati_lqr(A, B, Q, R, Q_f, x0, H):
    """Finite-horizon discrete LQR: gains K_t (u_t = −K_t x_t) and the optimal rollout."""
    P = Q_f
    gains = []
    for _ in range(H):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A - B @ K)
        gains.append(K)
    gains.reverse()
    x, us = x0, []
    for K in gains:
        u = -K @ x
        us.append(u)
        x = A @ x + B @ u
    return np.array(us), np.array(gains)


def condensed_qp(A, B, c, cost: QuadraticCost, x0, H):
    """J(U) = ½UᵀGU + gᵀU + const for x' = Ax + Bu + c, U = [u_0 … u_{H−1}] (H·m,)."""
    n, m = B.shape
    Phi = np.zeros(((H + 1) * n, n))  # X = Phi x0 + Gam U + Psi, X = [x_0 … x_H]
    Gam = np.zeros(((H + 1) * n, H * m))
    Psi = np.zeros((H + 1) * n)
    Phi[:n] = np.eye(n)
    for t in range(H):
        r, r1 = slice(t * n, (t + 1) * n), slice((t + 1) * n, (t + 2) * n)
        Phi[r1] = A @ Phi[r]
        Gam[r1] = A @ Gam[r]
        Gam[r1, t * m : (t + 1) * m] += B
        Psi[r1] = A @ Psi[r] + c
    Qbig = np.zeros(((H + 1) * n, (H + 1) * n))
    Nbig = np.zeros((H * m, (H + 1) * n))
    for t in range(H):
        Qbig[t * n : (t + 1) * n, t * n : (t + 1) * n] = cost.Q
        Nbig[t * m : (t + 1) * m, t * n : (t + 1) * n] = cost.N
    Qbig[H * n :, H * n :] = cost.Q_f
    Rbig = np.kron(np.eye(H), cost.R)
    qbig = np.concatenate([np.tile(cost.q, H), cost.q_f])
    rbig = np.tile(cost.r, H)
    X0 = Phi @ x0 + Psi
    G = Gam.T @ Qbig @ Gam + Rbig + Nbig @ Gam + Gam.T @ Nbig.T
    g = Gam.T @ (Qbig @ X0 + qbig) + Nbig @ X0 + rbig
    return 0.5 * (G + G.T), g


def lbfgsb_box(G, g, lo, hi, u0):
    res = minimize(
        lambda U: 0.5 * U @ G @ U + g @ U,
        u0,
        jac=lambda U: G @ U + g,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        options={"ftol": 1e-16, "gtol": 1e-13, "maxiter": 10_000, "maxcor": 50},
    )
    return res.x


def projected_gradient(G, g, U, lo, hi):
    """KKT residual of the box QP: the gradient projected onto the feasible directions."""
    grad = G @ U + g
    return np.where((U <= lo + 1e-12) & (grad > 0) | (U >= hi - 1e-12) & (grad < 0), 0.0, grad)


def random_lq(seed, n, m, H, affine=False):
    rng = np.random.default_rng(seed)
    A = random_stable(rng, n)
    B = rng.normal(size=(n, m))
    c = rng.normal(size=n) if affine else np.zeros(n)
    kwargs = {}
    if affine:
        kwargs = {"q": rng.normal(size=n), "r": rng.normal(size=m), "q_f": rng.normal(size=n),
                  "N": 0.1 * rng.normal(size=(m, n))}
    cost = QuadraticCost(random_spd(rng, n), random_spd(rng, m), random_spd(rng, n), **kwargs)
    x0 = 2.0 * rng.normal(size=n)
    return A, B, c, cost, x0, rng


# --- iLQG on linear-quadratic problems ---------------------------------------------------------
@pytest.mark.parametrize("seed", range(6))
def test_unconstrained_lq_equals_riccati_lqr(seed):
    n, m, H = 4 + seed % 3, 1 + seed % 3, 5 + seed
    A, B, _, cost, x0, rng = random_lq(seed, n, m, H)
    u_init = rng.normal(size=(H, m))
    res = ilqg(x0, u_init, linear_dynamics(A, B), cost, -np.inf * np.ones(m), np.inf * np.ones(m), **TIGHT)
    u_lqr, K_lqr = riccati_lqr(A, B, cost.Q, cost.R, cost.Q_f, x0, H)
    assert res.converged, res.status
    np.testing.assert_allclose(res.actions, u_lqr, atol=1e-8, rtol=0)
    # The feedback gains of the last backward pass are the LQR gains (u = ū + K δx, K = −K_lqr).
    np.testing.assert_allclose(res.gains, -K_lqr, atol=1e-8, rtol=0)
    # States are the rollout of the actions.
    x = x0
    for t in range(H):
        x = A @ x + B @ res.actions[t]
        np.testing.assert_allclose(res.states[t + 1], x, atol=1e-12)


def test_h1_full_size_lq_equals_riccati():
    """The planner's size: n = 13, m = 6, H = 1."""
    A, B, _, cost, x0, rng = random_lq(11, 13, 6, 1)
    res = ilqg(x0, np.zeros((1, 6)), linear_dynamics(A, B), cost, -np.inf, np.inf, **TIGHT)
    u_lqr, _ = riccati_lqr(A, B, cost.Q, cost.R, cost.Q_f, x0, 1)
    np.testing.assert_allclose(res.actions, u_lqr, atol=1e-8, rtol=0)


@pytest.mark.parametrize("seed", range(4))
def test_affine_lq_with_cross_terms_equals_condensed_qp(seed):
    n, m, H = 5, 3, 4 + seed
    A, B, c, cost, x0, rng = random_lq(100 + seed, n, m, H, affine=True)
    G, g = condensed_qp(A, B, c, cost, x0, H)
    U_star = np.linalg.solve(G, -g).reshape(H, m)
    res = ilqg(x0, np.zeros((H, m)), linear_dynamics(A, B, c), cost, -np.inf, np.inf, **TIGHT)
    np.testing.assert_allclose(res.actions, U_star, atol=1e-8, rtol=0)


@pytest.mark.parametrize("seed", range(8))
def test_one_step_box_qp_equals_lbfgsb(seed):
    n, m = 6, 4
    A, B, c, cost, x0, rng = random_lq(200 + seed, n, m, 1, affine=True)
    lo, hi = -rng.uniform(0.05, 0.5, m), rng.uniform(0.05, 0.5, m)  # tight: some bounds bind
    G, g = condensed_qp(A, B, c, cost, x0, 1)
    ref = lbfgsb_box(G, g, lo, hi, np.zeros(m))
    res = ilqg(x0, np.zeros((1, m)), linear_dynamics(A, B, c), cost, lo, hi, **TIGHT)
    assert res.converged, res.status
    np.testing.assert_allclose(res.actions[0], ref, atol=1e-7, rtol=0)
    assert np.abs(projected_gradient(G, g, res.actions[0], lo, hi)).max() < 1e-9


@pytest.mark.parametrize("seed", range(4))
def test_multi_step_box_lq_equals_lbfgsb(seed):
    n, m, H = 4, 2, 3
    A, B, c, cost, x0, rng = random_lq(300 + seed, n, m, H, affine=True)
    lo = np.tile(-rng.uniform(0.1, 0.6, m), H)
    hi = np.tile(rng.uniform(0.1, 0.6, m), H)
    G, g = condensed_qp(A, B, c, cost, x0, H)
    ref = lbfgsb_box(G, g, lo, hi, np.zeros(H * m)).reshape(H, m)
    res = ilqg(x0, np.zeros((H, m)), linear_dynamics(A, B, c), cost, lo[:m], hi[:m], **TIGHT)
    assert res.converged, res.status
    np.testing.assert_allclose(res.actions, ref, atol=1e-7, rtol=0)
    assert np.abs(projected_gradient(G, g, res.actions.ravel(), lo, hi)).max() < 1e-9


def test_feedback_gains_zero_on_clamped_controls():
    rng = np.random.default_rng(5)
    n, m = 4, 3
    A, B = random_stable(rng, n), rng.normal(size=(n, m))
    cost = QuadraticCost(np.eye(n), np.eye(m), np.eye(n), r=np.array([50.0, 0.0, -50.0]))
    lo, hi = -np.ones(m), np.ones(m)
    res = ilqg(np.zeros(n), np.zeros((1, m)), linear_dynamics(A, B), cost, lo, hi, **TIGHT)
    assert res.actions[0, 0] == -1.0 and res.actions[0, 2] == 1.0  # a huge linear cost clamps them
    np.testing.assert_array_equal(res.gains[0, [0, 2]], 0.0)
    assert np.abs(res.gains[0, 1]).max() > 0


# --- iLQG on random (also nonlinear) box-constrained problems: invariants ----------------------
def nonlinear_dynamics(A, B, C, D, eps):
    """x' = A x + B u + eps·tanh(C x + D u) with exact Jacobians."""

    def dynamics(x, u):
        z = np.tanh(C @ x + D @ u)
        w = eps * (1.0 - z * z)
        return A @ x + B @ u + eps * z, A + w[:, None] * C, B + w[:, None] * D

    return dynamics


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 6),
    m=st.integers(1, 4),
    H=st.integers(1, 5),
    eps=st.sampled_from([0.0, 0.5, 2.0]),
    width=st.floats(0.01, 3.0),
)
def test_random_box_problems_stay_in_bounds_and_never_increase_cost(seed, n, m, H, eps, width):
    rng = np.random.default_rng(seed)
    A, B = random_stable(rng, n, radius=1.1), rng.normal(size=(n, m))
    dyn = nonlinear_dynamics(A, B, rng.normal(size=(n, n)), rng.normal(size=(n, m)), eps)
    cost = QuadraticCost(random_spd(rng, n, 0.0), random_spd(rng, m, 0.01), random_spd(rng, n, 0.0),
                         q=rng.normal(size=n), r=rng.normal(size=m), q_f=rng.normal(size=n))
    lo = -width * rng.uniform(0.0, 1.0, (H, m))
    hi = width * rng.uniform(0.0, 1.0, (H, m))
    x0 = rng.normal(size=n)
    u_init = 3.0 * rng.normal(size=(H, m))  # mostly outside the box: clamped first
    res = ilqg(x0, u_init, dyn, cost, lo, hi, max_iter=30)
    assert res.actions.shape == (H, m) and res.states.shape == (H + 1, n)
    assert ((res.actions >= lo) & (res.actions <= hi)).all()
    assert (np.diff(res.cost_history) < 0).all()  # every accepted step strictly decreases the cost
    assert res.cost == res.cost_history[-1]
    # The reported states and cost are those of the rollout of the reported actions.
    x, J = x0, 0.0
    for t in range(H):
        J += cost.running(x, res.actions[t], t)
        x = dyn(x, res.actions[t])[0]
        np.testing.assert_allclose(res.states[t + 1], x, atol=1e-10)
    J += cost.terminal(x)
    assert res.cost == pytest.approx(J, rel=1e-12, abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), m=st.integers(1, 6), width=st.floats(0.01, 2.0))
def test_random_one_step_box_qps_match_lbfgsb(seed, m, width):
    rng = np.random.default_rng(seed)
    n = 5
    A, B, c = random_stable(rng, n), rng.normal(size=(n, m)), rng.normal(size=n)
    cost = QuadraticCost(random_spd(rng, n, 0.1), random_spd(rng, m, 0.1), random_spd(rng, n, 0.1),
                         r=3.0 * rng.normal(size=m))
    lo, hi = -width * rng.uniform(0.0, 1.0, m), width * rng.uniform(0.0, 1.0, m)
    x0 = rng.normal(size=n)
    res = ilqg(x0, np.zeros((1, m)), linear_dynamics(A, B, c), cost, lo, hi, **TIGHT)
    G, g = condensed_qp(A, B, c, cost, x0, 1)
    assert ((res.actions[0] >= lo) & (res.actions[0] <= hi)).all()
    assert np.abs(projected_gradient(G, g, res.actions[0], lo, hi)).max() < 1e-8
    ref = lbfgsb_box(G, g, lo, hi, np.zeros(m))
    # Strictly convex QP: unique minimizer; L-BFGS-B itself is accurate to ~1e-7 here.
    np.testing.assert_allclose(res.actions[0], ref, atol=1e-6 * max(1.0, np.abs(ref).max()), rtol=0)


def test_input_errors_are_named():
    dyn = linear_dynamics(np.eye(2), np.eye(2))
    cost = QuadraticCost(np.eye(2), np.eye(2), np.eye(2))
    with pytest.raises(ValueError, match="lower"):
        ilqg(np.zeros(2), np.zeros((1, 2)), dyn, cost, np.ones(2), -np.ones(2))
    with pytest.raises(ValueError, match="u_init"):
        ilqg(np.zeros(2), np.zeros((1, 2)) * np.nan, dyn, cost, -np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="x0"):
        ilqg(np.full(2, np.inf), np.zeros((1, 2)), dyn, cost, -np.ones(2), np.ones(2))
    with pytest.raises(ValueError, match="upper"):
        ilqg(np.zeros(2), np.zeros((1, 2)), dyn, cost, -np.ones(2), np.ones(3))
    with pytest.raises(ValueError, match="dynamics"):
        ilqg(np.zeros(2), np.zeros((1, 2)), lambda x, u: (np.zeros(3), np.eye(2), np.eye(2)), cost, -1, 1)


# --- the smoothed ∞-norm and the task cost ----------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    v=st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=6),
    tau=st.floats(1e-3, 1.0),
)
def test_smoothed_inf_norm_within_stated_bound(v, tau):
    v = np.array(v)
    exact = np.max(np.abs(v)) ** 2  # ‖v‖∞²
    smooth = smooth_max_sq(v, tau)
    assert exact - 1e-12 * max(1.0, exact) <= smooth <= exact + tau * math.log(len(v)) + 1e-12 * max(1, exact)


def test_smoothed_inf_norm_bound_is_attained_by_ties():
    tau = 0.01
    assert smooth_max_sq(np.array([0.3, -0.3, 0.3]), tau) - 0.09 == pytest.approx(tau * math.log(3))


def central_gradient(fun, x, h):
    g = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        g[i] = (fun(x + e) - fun(x - e)) / (2 * h)
    return g


def central_jacobian(fun, x, h):
    return np.array([central_gradient(lambda y, j=j: fun(y)[j], x, h) for j in range(fun(x).size)])


def random_points(seed, count):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        s = rng.normal(size=OBS_DIM) * 0.6
        s[3:6] = rng.uniform(-1.3, 1.3, 3)  # inside, near and beyond the wrench limits
        yield s, rng.uniform(-1.0, 1.0, ACT_DIM)


@pytest.mark.parametrize("temperature, shaped", [(0.01, False), (0.1, False), (0.01, True)])
def test_task_cost_derivatives_match_finite_differences(temperature, shaped):
    # shaped: the exploration planner's trust region around a centre and the eq. (6) energy term
    extra = {"action_weights": (0.2, 0.0, 0.2, 0.5, 0.5, 0.5), "energy_weight": 0.1} if shaped else {}
    cost = TaskCost(TaskConfig(), temperature=temperature, progress_weight=0.3, **extra)
    if shaped:
        cost.action_center[3:] = (-0.8, -0.5, -0.95)
    for s, a in random_points(1, 25):
        g_s, h_s = cost.state_cost_derivatives(s)
        np.testing.assert_allclose(g_s, central_gradient(cost.state_cost, s, 1e-6), rtol=1e-5, atol=1e-6)
        h_fd = central_jacobian(lambda y: cost.state_cost_derivatives(y)[0], s, 1e-6)
        np.testing.assert_allclose(h_s, h_fd, rtol=1e-5, atol=1e-4)
        g_a, h_a = cost.action_cost_derivatives(a)
        np.testing.assert_allclose(g_a, central_gradient(cost.action_cost, a, 1e-6), rtol=1e-5, atol=1e-7)
        h_fd = central_jacobian(lambda y: cost.action_cost_derivatives(y)[0], a, 1e-6)
        np.testing.assert_allclose(h_a, h_fd, rtol=1e-5, atol=1e-5)
        # Convex terms: exact Hessians are symmetric PSD (no Gauss–Newton approximation needed).
        for h in (h_s, h_a):
            np.testing.assert_allclose(h, h.T, atol=1e-12)
            assert np.linalg.eigvalsh(h).min() > -1e-9
        # The ilqg protocol views: t = 0 does not score the given state; t ≥ 1 does.
        l_x, l_u, l_xx, l_uu, l_ux = cost.running_derivatives(s, a, 0)
        assert not l_x.any() and not l_xx.any() and not l_ux.any()
        np.testing.assert_array_equal(l_u, g_a)
        l_x, *_ = cost.running_derivatives(s, a, 1)
        np.testing.assert_array_equal(l_x, g_s)
        assert cost.running(s, a, 1) == pytest.approx(cost.state_cost(s) + cost.action_cost(a))


def test_smooth_max_derivatives_match_finite_differences():
    rng = np.random.default_rng(3)
    for N in (1, 2, 3, 5):
        v = rng.normal(size=N)
        value, g, h = smooth_max_sq_derivatives(v, 0.05)
        assert value == pytest.approx(smooth_max_sq(v, 0.05))
        np.testing.assert_allclose(g, central_gradient(lambda y: smooth_max_sq(y, 0.05), v, 1e-6), atol=1e-7)
        h_fd = central_jacobian(lambda y: smooth_max_sq_derivatives(y, 0.05)[1], v, 1e-6)
        np.testing.assert_allclose(h, h_fd, atol=1e-5)


def test_task_cost_is_minus_reward_of_eq10_within_smoothing_bound():
    """Against vcskill.reward in physical units: 0 ≤ cost − (−r) ≤ (w_f + w_stf) τ log 3."""
    task = TaskConfig()
    cost = TaskCost(task, overload_weight=0.0)
    for s1, a in random_points(7, 50):
        s1[3:6] = np.clip(s1[3:6], -1, 1)
        phys_s1, phys_a = denormalize_obs(s1, task), denormalize_action(a, task)
        terms = reward_terms(phys_s1[10], phys_s1[3:6], phys_a[3:6], task)
        minus_r = -sum(terms.values())
        total = cost.running(np.zeros(OBS_DIM), a, 0) + cost.terminal(s1)  # H = 1: c_a(a_0) + c_s(s_1)
        assert -1e-12 <= total - minus_r <= cost.smoothing_error_bound + 1e-12


def test_overload_penalty_is_a_smooth_hinge_with_stated_bound():
    task = TaskConfig()
    w, beta = 10.0, 20.0
    base = TaskCost(task, overload_weight=0.0)
    cost = TaskCost(task, overload_weight=w, overload_sharpness=beta)
    bound = w * (math.log(2.0) + math.exp(-beta)) / beta
    s = np.zeros(OBS_DIM)
    for f in np.linspace(-3.0, 3.0, 121):
        s[3:6] = [f, 0.2 * f, -0.5 * f]
        excess = cost.state_cost(s) - base.state_cost(s)  # Σ_i φ(f_i)
        hinge = w * np.maximum(0.0, np.abs(s[3:6]) - 1.0).sum()
        assert 0.0 < excess - hinge <= 3 * bound + 1e-12


def test_task_cost_rejects_bad_parameters():
    with pytest.raises(ValueError, match="temperature"):
        TaskCost(TaskConfig(), temperature=0.0)
    with pytest.raises(ValueError, match="overload_weight"):
        TaskCost(TaskConfig(), overload_weight=-1.0)


@pytest.mark.parametrize("seed", range(5))
def test_h1_task_cost_on_linear_model_matches_lbfgsb(seed):
    """H = 1 on a linear model is a convex box problem: iLQG reaches the L-BFGS-B optimum."""
    rng = np.random.default_rng(400 + seed)
    cost = TaskCost(TaskConfig(), temperature=0.05)
    A = np.eye(OBS_DIM) + 0.1 * rng.normal(size=(OBS_DIM, OBS_DIM))
    B, c = 0.3 * rng.normal(size=(OBS_DIM, ACT_DIM)), 0.05 * rng.normal(size=OBS_DIM)
    x0 = 0.3 * rng.normal(size=OBS_DIM)

    def J(a):
        return cost.action_cost(a) + cost.state_cost(A @ x0 + B @ a + c)

    def dJ(a):
        return cost.action_cost_derivatives(a)[0] + B.T @ cost.state_cost_derivatives(A @ x0 + B @ a + c)[0]

    best = min(
        (minimize(J, a0, jac=dJ, method="L-BFGS-B", bounds=[(-1, 1)] * ACT_DIM,
                  options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10_000}).fun
         for a0 in (np.zeros(ACT_DIM), rng.uniform(-1, 1, ACT_DIM))),
    )
    res = ilqg(x0, np.zeros((1, ACT_DIM)), linear_dynamics(A, B, c), cost, -np.ones(6), np.ones(6), **TIGHT)
    assert res.cost == pytest.approx(J(res.actions[0]), abs=1e-12)
    assert res.cost <= best + 1e-8


# --- MPC policy ------------------------------------------------------------------------------
class LinearLocalModel:
    """A LocalModel-like known linear system s' = A s + B a + c (records its calls)."""

    def __init__(self, A, B, c, ready=True):
        self.A, self.B, self.c = A, B, c
        self._ready = ready
        self.calls = {"linearize": 0, "predict": 0, "update": 0, "reset": 0}

    @property
    def ready(self):
        return self._ready

    def linearize(self, s, a):
        self.calls["linearize"] += 1
        return self.A, self.B, self.c

    def predict(self, s, a):
        self.calls["predict"] += 1
        return self.A @ s + self.B @ a + self.c, np.eye(len(s))

    def update(self, s, a, s_next):
        self.calls["update"] += 1

    def reset(self):
        self.calls["reset"] += 1


def descend_model():
    """s'[10] = a[1] (Δy' follows Δy_d), zero wrench: eq. (10) is minimized by a[1] = −1, k = 0."""
    A = np.zeros((OBS_DIM, OBS_DIM))
    B = np.zeros((OBS_DIM, ACT_DIM))
    B[10, 1] = 1.0
    return A, B, np.zeros(OBS_DIM)


def test_mpc_on_a_known_system_pushes_down_with_zero_stiffness():
    policy = MPCPolicy(LinearLocalModel(*descend_model()), TaskConfig())
    action = policy.act(np.zeros(OBS_DIM))
    assert action[1] == -1.0  # full downward reference step
    # k = 0, i.e. (a + 1)/2 = 0. The stiffness term is flat (zero slope) at its minimum, so the
    # default tol_fun = 1e-6 leaves k/k^Lmt ≈ sqrt(tol_fun / w_stf) ~ 3e-3 at most.
    np.testing.assert_allclose(action[3:], -1.0, atol=1e-2)
    assert policy.last_result.converged


def test_mpc_plans_on_prior_until_model_is_ready():
    rng = np.random.default_rng(0)
    model = LinearLocalModel(np.eye(OBS_DIM), 0.3 * rng.normal(size=(OBS_DIM, ACT_DIM)), np.zeros(OBS_DIM),
                             ready=False)
    prior = LinearLocalModel(*descend_model())
    policy = MPCPolicy(model, TaskConfig(), prior=prior)
    obs = np.zeros(OBS_DIM)
    a = policy.act(obs)
    assert policy.planned_on_prior and prior.calls["linearize"] > 0 and model.calls["linearize"] == 0
    assert a[1] == -1.0
    policy.observe(obs, a, obs)
    assert model.calls["update"] == 1 and prior.calls["update"] == 0
    model._ready = True
    policy.act(obs)
    assert not policy.planned_on_prior and model.calls["linearize"] > 0
    policy.reset()
    assert model.calls["reset"] == 1 and policy.last_result is None


def test_mpc_warm_start_reuses_the_previous_solution():
    rng = np.random.default_rng(2)
    A = np.eye(OBS_DIM) + 0.05 * rng.normal(size=(OBS_DIM, OBS_DIM))
    model = LinearLocalModel(A, 0.3 * rng.normal(size=(OBS_DIM, ACT_DIM)), np.zeros(OBS_DIM))
    policy = MPCPolicy(model, TaskConfig(), tol_fun=1e-12, tol_grad=1e-10, max_iter=50)
    obs = 0.2 * rng.normal(size=OBS_DIM)
    first = policy.act(obs)
    second = policy.act(obs)  # same state: the warm start is already optimal
    np.testing.assert_allclose(second, first, atol=1e-8)
    assert policy.last_result.iterations <= 2
    policy.reset()
    policy.act(obs)
    assert policy.last_result.cost_history[0] > policy.last_result.cost  # cold start: work to do


@pytest.mark.parametrize("horizon", [1, 3])
def test_mpc_actions_stay_in_the_normalized_box(horizon):
    rng = np.random.default_rng(horizon)
    A = np.eye(OBS_DIM) + 0.1 * rng.normal(size=(OBS_DIM, OBS_DIM))
    model = LinearLocalModel(A, rng.normal(size=(OBS_DIM, ACT_DIM)), 0.1 * rng.normal(size=OBS_DIM))
    policy = MPCPolicy(model, TaskConfig(), horizon=horizon)
    for _ in range(20):
        a = policy.act(rng.normal(size=OBS_DIM))
        assert a.shape == (ACT_DIM,) and (np.abs(a) <= 1.0).all()
        assert policy.last_result.actions.shape == (horizon, ACT_DIM)
        assert (np.diff(policy.last_result.cost_history) < 0).all()


def test_model_dynamics_adapter():
    rng = np.random.default_rng(4)
    A, B, c = rng.normal(size=(OBS_DIM, OBS_DIM)), rng.normal(size=(OBS_DIM, ACT_DIM)), rng.normal(size=OBS_DIM)
    model = LinearLocalModel(A, B, c)
    s, a = rng.normal(size=OBS_DIM), rng.uniform(-1, 1, ACT_DIM)
    x_next, A_out, B_out = model_dynamics(model)(s, a)
    np.testing.assert_allclose(x_next, A @ s + B @ a + c)
    assert A_out is A and B_out is B and model.calls["predict"] == 0
    x_pred, _, _ = model_dynamics(model, use_predict=True)(s, a)
    np.testing.assert_allclose(x_pred, x_next)
    assert model.calls["predict"] == 1


def test_mpc_rejects_bad_observations():
    policy = MPCPolicy(LinearLocalModel(*descend_model()), TaskConfig())
    with pytest.raises(ValueError, match="obs"):
        policy.act(np.zeros(12))
    with pytest.raises(ValueError, match="obs"):
        policy.act(np.full(OBS_DIM, np.nan))
    with pytest.raises(ValueError, match="horizon"):
        MPCPolicy(LinearLocalModel(*descend_model()), TaskConfig(), horizon=0)



def test_mpc_respects_a_tightened_action_box():
    low = np.array([-1.0, -0.5, -1.0, -0.8, -0.8, -0.8])  # minimum stiffness 10 % of k^Lmt
    policy = MPCPolicy(LinearLocalModel(*descend_model()), TaskConfig(), action_low=low)
    action = policy.act(np.zeros(OBS_DIM))
    assert action[1] == -0.5
    np.testing.assert_allclose(action[3:], -0.8, atol=1e-12)
    with pytest.raises(ValueError, match="action_high"):
        MPCPolicy(LinearLocalModel(*descend_model()), TaskConfig(), action_high=np.full(6, 2.0))


def test_mpc_without_relinearization_plans_on_one_linearization():
    rng = np.random.default_rng(6)
    A = np.eye(OBS_DIM) + 0.1 * rng.normal(size=(OBS_DIM, OBS_DIM))
    B, c = rng.normal(size=(OBS_DIM, ACT_DIM)), 0.1 * rng.normal(size=OBS_DIM)
    obs = rng.normal(size=OBS_DIM)
    frozen = LinearLocalModel(A, B, c)
    a_frozen = MPCPolicy(frozen, TaskConfig()).act(obs)
    assert frozen.calls["linearize"] == 1
    exact = LinearLocalModel(A, B, c)
    a_exact = MPCPolicy(exact, TaskConfig(), relinearize=True).act(obs)
    assert exact.calls["linearize"] > 1
    np.testing.assert_array_equal(a_frozen, a_exact)  # a linear model: the same problem
