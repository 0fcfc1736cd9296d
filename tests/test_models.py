"""Mathematical truths of the local dynamics models (prior 13–16, linear 12, KLMF 14/17/18, NIW).

Oracles: hand-computed spring numbers, central finite differences (exact for the prior, which is
bilinear), a known noisy linear system, and the limits the fusion equations imply.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vcskill.models import (
    KalmanLocalModel,
    LinearGaussianFit,
    LocalModel,
    NIWLocalModel,
    SpringPrior,
    WeightedAverageModel,
)
from vcskill.task import (
    ACT_DIM,
    OBS_DIM,
    TaskConfig,
    denormalize_action,
    denormalize_obs,
    normalize_action,
    normalize_obs,
)

TASK = TaskConfig()
SEEDS = st.integers(min_value=0, max_value=2**31 - 1)
FAST = settings(max_examples=25, deadline=None)


def random_sa(rng, size=None):
    """Normalized state (…, 13) and action (…, 6) in typical ranges."""
    shape = () if size is None else (size,)
    s = rng.uniform(-1.0, 1.0, shape + (OBS_DIM,))
    s[..., 12] = rng.uniform(0.0, 1.0, shape)  # ξ ∈ [0, 1]
    a = rng.uniform(-1.0, 1.0, shape + (ACT_DIM,))
    return s, a


def feed(model, transitions):
    for s, a, s_next in transitions:
        model.update(s, a, s_next)


def prior_transitions(rng, n, noise=0.0, eta=None):
    """n transitions whose next state is the spring prior's own prediction (+ Gaussian noise)."""
    prior = SpringPrior(TASK, eta=eta)
    out = []
    for _ in range(n):
        s, a = random_sa(rng)
        out.append((s, a, prior.mean(s, a) + noise * rng.normal(size=OBS_DIM)))
    return out


def central_diff(fun, x, h=1e-5):
    """Jacobian of fun at x by central differences, shape (len(fun(x)), len(x))."""
    cols = []
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = h
        cols.append((fun(x + dx) - fun(x - dx)) / (2 * h))
    return np.stack(cols, axis=1)


def is_psd(M, tol=1e-12):
    return np.linalg.eigvalsh(0.5 * (M + M.T)).min() >= -tol * max(1.0, np.abs(M).max())


# --- Prior (eqs. 13, 15, 16) -------------------------------------------------------------------
def test_all_models_implement_the_interface():
    for model in (SpringPrior(TASK), LinearGaussianFit(), KalmanLocalModel(TASK), NIWLocalModel(TASK),
                  WeightedAverageModel(TASK)):
        assert isinstance(model, LocalModel)


def test_prior_matrices_have_the_block_structure_of_eqs_15_16():
    eta = np.array([0.9, 0.8, 0.7])
    prior = SpringPrior(TASK, eta=eta)
    k = np.array([1000.0, 3000.0, 50.0])
    a_phys = np.concatenate([[1e-4, -2e-4, 0.01], k])
    F, B = prior.transition_matrices_physical(a_phys)
    assert F.shape == (13, 13) and B.shape == (13, 6)
    I3 = np.eye(3)
    H = TASK.hole_depth
    # eq. (15): the e block column, −I from f into Δf, ξ carried over, and nothing else
    np.testing.assert_array_equal(F[0:3, 0:3], np.diag(eta))
    np.testing.assert_array_equal(F[3:6, 0:3], np.diag(eta * k))
    np.testing.assert_array_equal(F[6:9, 0:3], np.diag(eta * k))
    np.testing.assert_array_equal(F[9:12, 0:3], I3 - np.diag(eta))
    np.testing.assert_allclose(F[12, 0:3], np.array([0, 1, 0]) @ (np.diag(eta) - I3) / H)  # with 1/H
    np.testing.assert_array_equal(F[6:9, 3:6], -I3)
    assert F[12, 12] == 1.0
    allowed = np.zeros((13, 13), bool)
    for j in range(4):  # diagonal blocks of the first block column
        allowed[3 * j : 3 * j + 3, 0:3] = np.eye(3, dtype=bool)
    allowed[6:9, 3:6] = np.eye(3, dtype=bool)
    allowed[12, 1] = allowed[12, 12] = True
    assert np.all(F[~allowed] == 0)
    # eq. (16): B's Δx_d columns equal F's e columns; stiffness columns are zero
    np.testing.assert_array_equal(B[:, :3], F[:, :3])
    np.testing.assert_array_equal(B[:, 3:], np.zeros((13, 3)))


def test_normalized_matrices_are_the_similarity_transform_of_the_physical_ones():
    prior = SpringPrior(TASK)
    rng = np.random.default_rng(1)
    s, a = random_sa(rng)
    Fn, Bn = prior.transition_matrices(a)
    F, B = prior.transition_matrices_physical(denormalize_action(a, TASK))
    S = TASK.obs_scale
    D = np.concatenate([TASK.step_limit, TASK.stiffness_limit / 2])
    np.testing.assert_allclose(Fn, np.diag(1 / S) @ F @ np.diag(S), rtol=1e-12, atol=0)
    np.testing.assert_allclose(Bn, np.diag(1 / S) @ B @ np.diag(D), rtol=1e-12, atol=0)
    assert np.all(Bn[:, 3:] == 0)


@FAST
@given(SEEDS)
def test_prior_mean_is_F_s_plus_B_a_and_matches_physical_eq_13(seed):
    rng = np.random.default_rng(seed)
    prior = SpringPrior(TASK, eta=rng.uniform(0, 1, 3))
    s, a = random_sa(rng)
    F, B = prior.transition_matrices(a)
    mean = prior.mean(s, a)
    np.testing.assert_allclose(mean, F @ s + B @ a, atol=1e-12)  # eq. (14) mean, exactly
    physical = prior.predict_physical(denormalize_obs(s, TASK), denormalize_action(a, TASK))
    np.testing.assert_allclose(mean, normalize_obs(physical, TASK), atol=1e-12)


@FAST
@given(SEEDS)
def test_prior_matrices_match_finite_differences(seed):
    rng = np.random.default_rng(seed)
    prior = SpringPrior(TASK, eta=rng.uniform(0, 1, 3))
    s, a = random_sa(rng)
    F, B = prior.transition_matrices(a)
    np.testing.assert_allclose(central_diff(lambda x: prior.mean(x, a), s), F, atol=1e-7)
    J_dxd = central_diff(lambda d: prior.mean(s, np.concatenate([d, a[3:]])), a[:3])
    np.testing.assert_allclose(J_dxd, B[:, :3], atol=1e-7)


@FAST
@given(SEEDS)
def test_prior_linearize_is_the_exact_jacobian_including_stiffness(seed):
    rng = np.random.default_rng(seed)
    prior = SpringPrior(TASK, eta=rng.uniform(0, 1, 3))
    s, a = random_sa(rng)
    A, B, c = prior.linearize(s, a)
    np.testing.assert_allclose(central_diff(lambda x: prior.mean(x, a), s), A, atol=1e-7)
    np.testing.assert_allclose(central_diff(lambda x: prior.mean(s, x), a), B, atol=1e-7)
    np.testing.assert_allclose(A @ s + B @ a + c, prior.mean(s, a), atol=1e-12)
    assert np.any(B[3:9, 3:] != 0)  # ∂f̂/∂k ≠ 0: the planner can choose a stiffness


def test_clamped_peg_predicts_hand_computed_spring_force():
    """η = 1: the peg does not move, so ê' = e + Δx_d, f' = k∘ê', Δx' = 0, ξ' = ξ."""
    prior = SpringPrior(TASK, eta=(1.0, 1.0, 1.0))
    s = np.array([1e-3, -2e-3, 0.01, 1.0, -2.0, 0.5, 0.1, 0.2, 0.3, 1e-4, 2e-4, 1e-3, 0.25])
    a = np.array([0.5e-3, -1e-3, 0.005, 2000.0, 3000.0, 100.0])
    expected = np.array([
        1.5e-3, -3e-3, 0.015,  # e + Δx_d
        3.0, -9.0, 1.5,  # 2000·1.5e-3 N, 3000·(−3e-3) N, 100·0.015 N·m
        2.0, -7.0, 1.0,  # f' − f
        0.0, 0.0, 0.0,  # clamped: no motion
        0.25,  # ξ unchanged
    ])
    np.testing.assert_allclose(prior.predict_physical(s, a), expected, rtol=1e-12, atol=1e-15)
    # the same through the normalized interface: normalize → predict → denormalize
    mean_n, _ = prior.predict(normalize_obs(s, TASK), normalize_action(a, TASK))
    np.testing.assert_allclose(denormalize_obs(mean_n, TASK), expected, rtol=1e-12, atol=1e-15)


def test_free_peg_deepens_xi_by_the_step_over_hole_depth():
    """η_y = 0: the tip follows Δy_d = −1 mm, so ξ grows by 1 mm / H = 1/36."""
    prior = SpringPrior(TASK, eta=(1.0, 0.0, 1.0))
    s = np.zeros(13)
    s[12] = 0.5
    a = np.array([0.0, -1e-3, 0.0, 1000.0, 1000.0, 10.0])
    out = prior.predict_physical(s, a)
    assert out[10] == pytest.approx(-1e-3)
    assert out[12] == pytest.approx(0.5 + 1.0 / 36.0)
    assert out[1] == 0.0 and out[4] == 0.0


def test_prior_covariance_is_the_average_error_covariance_of_its_last_n_predictions():
    prior = SpringPrior(TASK, n=3, p_floor=0.0)
    assert prior.ready
    np.testing.assert_array_equal(prior.predict(np.zeros(13), np.zeros(6))[1], prior.default_var * np.eye(13))
    rng = np.random.default_rng(2)
    errors = []
    for _ in range(5):
        s, a = random_sa(rng)
        err = rng.normal(size=13)
        prior.update(s, a, prior.mean(s, a) + err)
        errors.append(err)
    E = np.array(errors[-3:])  # FIFO: the last n = 3
    np.testing.assert_allclose(prior.P, E.T @ E / 3, atol=1e-12)
    prior.reset()
    np.testing.assert_array_equal(prior.P, prior.default_var * np.eye(13))


def test_bad_input_raises_value_error_naming_the_field():
    prior = SpringPrior(TASK)
    with pytest.raises(ValueError, match="^s:"):
        prior.predict(np.full(13, np.nan), np.zeros(6))
    with pytest.raises(ValueError, match="^a:"):
        prior.linearize(np.zeros(13), np.zeros(5))
    with pytest.raises(ValueError, match="^eta:"):
        SpringPrior(TASK, eta=(1.2, 0.5, 0.5))
    with pytest.raises(ValueError, match="^s_next:"):
        KalmanLocalModel(TASK).update(np.zeros(13), np.zeros(6), np.full(13, np.inf))
    with pytest.raises(ValueError, match="^ridge:"):
        LinearGaussianFit(ridge=0.0)
    with pytest.raises(ValueError, match="^p_mode:"):
        KalmanLocalModel(TASK, p_mode="bogus")
    with pytest.raises(ValueError, match="^mean:"):
        NIWLocalModel(TASK, mean="bogus")


# --- Linear fit (eq. 12) -----------------------------------------------------------------------
def test_linear_fit_recovers_a_known_noisy_linear_system():
    """n = 4000 samples, noise σ = 0.01: slopes within 5e-3 (ridge bias ≈ λ/var·|coef| ≈ 1e-3,
    standard error ≈ σ/(0.5·√n) ≈ 3e-4)."""
    rng = np.random.default_rng(3)
    A_true = 0.3 * rng.normal(size=(13, 13))
    B_true = 0.3 * rng.normal(size=(13, 6))
    c_true = 0.1 * rng.normal(size=13)
    n, sigma = 4000, 0.01
    model = LinearGaussianFit(n=n)
    S = 0.5 * rng.normal(size=(n, 13))
    U = 0.5 * rng.normal(size=(n, 6))
    Y = S @ A_true.T + U @ B_true.T + c_true + sigma * rng.normal(size=(n, 13))
    feed(model, zip(S, U, Y, strict=True))
    assert model.ready
    A, B, c = model.linearize(S[0], U[0])
    np.testing.assert_allclose(A, A_true, atol=5e-3)
    np.testing.assert_allclose(B, B_true, atol=5e-3)
    np.testing.assert_allclose(c, c_true, atol=5e-3)
    # noise estimate of the ridge residuals ≈ σ² (+ floor)
    fit = model.fit()
    np.testing.assert_allclose(fit["noise"], (sigma**2 + model.noise_floor) * np.eye(13), atol=2e-5)
    # eq. (12)'s R is σ²I without ridge; the ridge adds λ·W Σ11 (Σ11 + λI)⁻¹ Wᵀ ≈ λ W Wᵀ
    unridged = LinearGaussianFit(n=n, ridge=1e-12)
    feed(unridged, zip(S, U, Y, strict=True))
    np.testing.assert_allclose(unridged.fit()["R"], sigma**2 * np.eye(13), atol=2e-5)
    W = fit["W"]
    np.testing.assert_allclose(fit["R"] - unridged.fit()["R"], model.ridge * W @ W.T, rtol=0.05, atol=5e-5)
    # BLR predictive covariance at a typical point ≈ noise + floor (parameter term ~19/n)
    R_blr = model.predictive_cov(S[0], U[0])
    np.testing.assert_allclose(R_blr, (sigma**2 + model.noise_floor) * np.eye(13), atol=3e-5)


@FAST
@given(SEEDS, st.floats(min_value=-3.0, max_value=1.0))
def test_linear_fit_at_n5_is_finite_and_well_conditioned(seed, log_scale):
    rng = np.random.default_rng(seed)
    model = LinearGaussianFit(n=5)
    scale = 10.0**log_scale
    for _ in range(8):  # overfill the FIFO
        s, a = random_sa(rng)
        model.update(scale * s, a, scale * rng.normal(size=13))
    fit = model.fit()
    G, Sigma11 = fit["G"], fit["Sigma11"]
    assert np.linalg.matrix_rank(Sigma11) <= 4  # 5 centred samples: singular without ridge
    # eigenvalues of Σ11 + λI lie in [λ, λ + λ_max(Σ11)], and λ_max ≤ tr Σ11
    assert np.linalg.cond(G) <= (1 + np.trace(Sigma11) / model.ridge) * (1 + 1e-9)
    s, a = random_sa(rng)
    z, R = model.predict(s, a)
    assert np.isfinite(z).all() and np.isfinite(R).all()
    assert is_psd(fit["R"]) and is_psd(R)
    R_blr = model.predictive_cov(s, a)
    assert is_psd(R_blr - model.noise_floor * (1 + 1 / 5) * np.eye(13))  # floor × (1 + 1/N) at least
    A, B, c = model.linearize(s, a)
    np.testing.assert_allclose(A @ s + B @ a + c, z, atol=1e-9 * max(1.0, np.abs(z).max()))


def test_linear_fallbacks_with_fewer_than_two_samples():
    model = LinearGaussianFit()
    rng = np.random.default_rng(4)
    s, a = random_sa(rng)
    z, R = model.predict(s, a)
    np.testing.assert_array_equal(z, s)  # N = 0: persistence
    assert np.allclose(R, model.fallback_var * np.eye(13))
    s1, a1 = random_sa(rng)
    y1 = rng.normal(size=13)
    model.update(s1, a1, y1)
    np.testing.assert_allclose(model.predict(s, a)[0], y1)  # N = 1: eq. (12) gives μ2
    assert not model.ready


def test_linear_fifo_keeps_the_last_n_and_blr_variance_grows_off_the_data():
    rng = np.random.default_rng(5)
    data = [(*random_sa(rng), rng.normal(size=13)) for _ in range(9)]
    old, fresh = LinearGaussianFit(n=5), LinearGaussianFit(n=5)
    feed(old, data)
    feed(fresh, data[-5:])
    s, a = random_sa(rng)
    np.testing.assert_allclose(old.predict(s, a)[0], fresh.predict(s, a)[0], atol=1e-12)
    # the predictive covariance is smallest at the buffer's mean input and grows along a ray
    mu1 = old.fit()["mu1"]
    direction = np.concatenate(random_sa(rng)) - mu1
    traces = [np.trace(old.predictive_cov_x(mu1 + t * direction)) for t in (0.0, 0.5, 1.0, 2.0)]
    assert np.all(np.diff(traces) > 0)


# --- KLMF (eqs. 14, 17, 18) --------------------------------------------------------------------
@FAST
@given(SEEDS)
def test_klmf_with_an_exact_prior_is_at_least_as_accurate_as_the_linear_fit(seed):
    rng = np.random.default_rng(seed)
    klmf = KalmanLocalModel(TASK)
    feed(klmf, prior_transitions(rng, 5))  # data generated by the prior itself
    assert klmf.ready
    for _ in range(5):
        s, a = random_sa(rng)
        truth = klmf.prior.mean(s, a)
        err_klmf = np.linalg.norm(klmf.predict(s, a)[0] - truth)
        err_lin = np.linalg.norm(klmf.linear.predict(s, a)[0] - truth)
        assert err_klmf <= err_lin + 1e-12


def test_klmf_with_a_nearly_exact_noisy_prior_beats_the_linear_fit_on_average():
    rng = np.random.default_rng(6)
    err_klmf, err_lin = [], []
    for _ in range(30):
        klmf = KalmanLocalModel(TASK)
        feed(klmf, prior_transitions(rng, 5, noise=1e-3))
        s, a = random_sa(rng)
        truth = klmf.prior.mean(s, a)
        err_klmf.append(np.linalg.norm(klmf.predict(s, a)[0] - truth))
        err_lin.append(np.linalg.norm(klmf.linear.predict(s, a)[0] - truth))
    assert np.mean(err_klmf) < 0.1 * np.mean(err_lin)


def test_klmf_with_a_useless_prior_tends_to_the_empirical_fit():
    rng = np.random.default_rng(7)
    data = [(*random_sa(rng), rng.normal(size=13)) for _ in range(5)]
    s, a = random_sa(rng)
    gaps = []
    for p in (1e0, 1e2, 1e4, 1e6, 1e8):
        klmf = KalmanLocalModel(TASK, P_fixed=p * np.eye(13))
        feed(klmf, data)
        gaps.append(np.linalg.norm(klmf.predict(s, a)[0] - klmf.linear.predict(s, a)[0]))
        np.testing.assert_allclose(klmf.gain, np.eye(13), atol=10 * np.abs(klmf.R).max() / p)
    assert np.all(np.diff(gaps) < 0) and gaps[-1] < 1e-6


def test_gain_limits_of_eqs_17_18():
    rng = np.random.default_rng(8)
    data = prior_transitions(rng, 5, noise=0.05)
    s, a = random_sa(rng)
    # P → 0: K → 0 and the posterior is the prior's prediction
    klmf = KalmanLocalModel(TASK, P_fixed=1e-14 * np.eye(13))
    feed(klmf, data)
    mean, _ = klmf.predict(s, a)
    assert np.abs(klmf.gain).max() < 1e-8
    np.testing.assert_allclose(mean, klmf.prior.mean(s, a), atol=1e-8)
    # R → 0: K → I (P is full rank thanks to p_floor) and the posterior is z
    klmf = KalmanLocalModel(TASK, R_fixed=1e-14 * np.eye(13))
    feed(klmf, data)
    mean, cov = klmf.predict(s, a)
    np.testing.assert_allclose(klmf.gain, np.eye(13), atol=1e-6)
    np.testing.assert_allclose(mean, klmf.linear.predict(s, a)[0], atol=1e-6)
    assert np.abs(cov).max() < 1e-12


@FAST
@given(SEEDS, st.sampled_from(["one_step", "propagated"]), st.sampled_from(["blr", "conditional"]))
def test_klmf_posterior_covariance_is_symmetric_psd_and_below_both_inputs(seed, p_mode, r_mode):
    rng = np.random.default_rng(seed)
    klmf = KalmanLocalModel(TASK, p_mode=p_mode, r_mode=r_mode)
    feed(klmf, prior_transitions(rng, 7, noise=rng.uniform(0, 0.3), eta=rng.uniform(0, 1, 3)))
    s, a = random_sa(rng)
    mean, cov = klmf.predict(s, a)
    assert np.isfinite(mean).all()
    np.testing.assert_array_equal(cov, cov.T)
    assert is_psd(cov, tol=1e-10)
    # eq. (17): P − K P = P (P + R)⁻¹ R is below both P and R in the Loewner order
    assert is_psd(klmf.P_pred - cov, tol=1e-10) and is_psd(klmf.R - cov, tol=1e-10)
    np.testing.assert_allclose(klmf.gain, klmf.P_pred @ np.linalg.inv(klmf.P_pred + klmf.R), atol=1e-8)


def test_klmf_propagated_mode_is_eq_14_literally():
    rng = np.random.default_rng(9)
    klmf = KalmanLocalModel(TASK, p_mode="propagated")
    feed(klmf, prior_transitions(rng, 5, noise=0.1))
    s, a = random_sa(rng)
    klmf.predict(s, a)
    F, _ = klmf.prior.transition_matrices(a)
    np.testing.assert_allclose(klmf.P_pred, F @ klmf.prior.P @ F.T + klmf.prior.p_floor * np.eye(13))


def test_klmf_uses_the_prior_alone_until_the_buffer_is_full():
    rng = np.random.default_rng(10)
    klmf = KalmanLocalModel(TASK)
    data = [(*random_sa(rng), rng.normal(size=13)) for _ in range(5)]
    s, a = random_sa(rng)
    for i, transition in enumerate(data):
        assert not klmf.ready
        mean, _ = klmf.predict(s, a)
        np.testing.assert_array_equal(mean, klmf.prior.mean(s, a))
        assert np.all(klmf.gain == 0)
        for x, y in zip(klmf.linearize(s, a), klmf.prior.linearize(s, a), strict=True):
            np.testing.assert_array_equal(x, y)
        klmf.update(*transition)
        assert klmf.linear.n_samples == i + 1
    assert klmf.ready
    klmf.reset()
    assert not klmf.ready and klmf.linear.n_samples == 0 and klmf.prior.n_errors == 0


@FAST
@given(SEEDS)
def test_klmf_linearize_is_exact_with_the_gain_held_fixed(seed):
    rng = np.random.default_rng(seed)
    R = np.diag(rng.uniform(1e-3, 1e-1, 13))  # constant R: K does not depend on (s, a)
    klmf = KalmanLocalModel(TASK, R_fixed=R)
    feed(klmf, prior_transitions(rng, 5, noise=0.1, eta=rng.uniform(0.5, 1, 3)))
    s, a = random_sa(rng)
    A, B, c = klmf.linearize(s, a)
    mean = klmf.predict(s, a)[0]
    np.testing.assert_allclose(A @ s + B @ a + c, mean, atol=1e-10)
    np.testing.assert_allclose(central_diff(lambda x: klmf.predict(x, a)[0], s), A, atol=1e-6)
    np.testing.assert_allclose(central_diff(lambda x: klmf.predict(s, x)[0], a), B, atol=1e-6)
    # with the default (query-dependent) R, the identity A s + B a + c = mean still holds
    klmf2 = KalmanLocalModel(TASK)
    feed(klmf2, prior_transitions(rng, 5, noise=0.1))
    A, B, c = klmf2.linearize(s, a)
    np.testing.assert_allclose(A @ s + B @ a + c, klmf2.predict(s, a)[0], atol=1e-10)


# --- NIW "Average" and the weighted average ----------------------------------------------------
def niw_data(seed):
    rng = np.random.default_rng(seed)
    return rng, prior_transitions(rng, 5, noise=0.2, eta=rng.uniform(0.5, 1, 3))


@FAST
@given(SEEDS)
def test_niw_with_vanishing_prior_strength_is_the_empirical_fit(seed):
    rng, data = niw_data(seed)
    niw, lin = NIWLocalModel(TASK, m=0.0, n0=0.0), LinearGaussianFit()
    feed(niw, data)
    feed(lin, data)
    s, a = random_sa(rng)
    np.testing.assert_allclose(niw.predict(s, a)[0], lin.predict(s, a)[0], atol=1e-9)
    for x, y in zip(niw.linearize(s, a), lin.linearize(s, a), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-9)
    tiny = NIWLocalModel(TASK, m=1e-9, n0=1e-9)
    feed(tiny, data)
    np.testing.assert_allclose(tiny.predict(s, a)[0], lin.predict(s, a)[0], atol=1e-6)


@FAST
@given(SEEDS, st.sampled_from(["empirical", 1.0]))
def test_niw_with_huge_prior_strength_is_the_prior(seed, input_cov):
    rng, data = niw_data(seed)
    niw = NIWLocalModel(TASK, m=1e12, n0=1e12, input_cov=input_cov)
    feed(niw, data)
    mx = np.mean([np.concatenate([s, a]) for s, a, _ in data], axis=0)
    s0, a0 = mx[:13], mx[13:]
    A_p, B_p, c_p = niw.prior.linearize(s0, a0)
    A, B, c = niw.linearize(*random_sa(rng))
    np.testing.assert_allclose(A, A_p, atol=1e-5)
    np.testing.assert_allclose(B, B_p, atol=1e-5)
    np.testing.assert_allclose(c, c_p, atol=1e-5)
    mean, cov = niw.predict(s0, a0)
    np.testing.assert_allclose(mean, niw.prior.mean(s0, a0), atol=1e-5)
    np.testing.assert_allclose(cov, niw.prior.P, atol=1e-5)


@FAST
@given(SEEDS, st.floats(0.0, 20.0), st.floats(0.0, 20.0))
def test_niw_slope_is_the_weighted_average_of_fit_and_prior_slopes(seed, m, n0):
    """With the empirical input covariance, W = (N·W_lin + n0·M)/(N + n0) exactly."""
    rng, data = niw_data(seed)
    niw, lin = NIWLocalModel(TASK, m=m, n0=n0), LinearGaussianFit()
    feed(niw, data)
    feed(lin, data)
    mx = np.mean([np.concatenate([s, a]) for s, a, _ in data], axis=0)
    A_p, B_p, _ = niw.prior.linearize(mx[:13], mx[13:])
    W = np.concatenate(niw.linearize(*random_sa(rng))[:2], axis=1)
    W_lin = lin.fit()["W"]
    M = np.concatenate([A_p, B_p], axis=1)
    np.testing.assert_allclose(W, (5 * W_lin + n0 * M) / (5 + n0), atol=1e-8)
    _, cov = niw.predict(*random_sa(rng))
    assert is_psd(cov, tol=1e-10)


def test_niw_empirical_mean_keeps_the_buffer_mean():
    rng, data = niw_data(11)
    niw = NIWLocalModel(TASK, m=100.0, n0=1.0, mean="empirical")
    feed(niw, data)
    Z = np.array([np.concatenate([s, a, y]) for s, a, y in data])
    mu = Z.mean(axis=0)
    np.testing.assert_allclose(niw.predict(mu[:13], mu[13:19])[0], mu[19:], atol=1e-10)


def test_weighted_average_interpolates_prior_and_fit():
    rng = np.random.default_rng(12)
    data = prior_transitions(rng, 5, noise=0.2)
    s, a = random_sa(rng)
    preds = {}
    for w in (0.0, 0.5, 1.0):
        model = WeightedAverageModel(TASK, weight=w)
        feed(model, data)
        preds[w] = model.predict(s, a)[0]
        A, B, c = model.linearize(s, a)
        np.testing.assert_allclose(A @ s + B @ a + c, preds[w], atol=1e-10)
    np.testing.assert_allclose(preds[0.0], model.prior.mean(s, a), atol=1e-12)
    np.testing.assert_allclose(preds[1.0], model.linear.predict(s, a)[0], atol=1e-12)
    np.testing.assert_allclose(preds[0.5], 0.5 * (preds[0.0] + preds[1.0]), atol=1e-12)


def test_residual_fit_klmf_equals_the_prior_when_the_prior_is_exact():
    """Fitted to the prior's residual, an exact prior leaves nothing to fit: the posterior is the prior
    everywhere, and the slopes in action directions the buffer never varied are the prior's."""
    rng = np.random.default_rng(7)
    prior = SpringPrior(TASK)
    model = KalmanLocalModel(TASK, n=5, residual_fit=True)
    s0, a0 = random_sa(rng)
    for _ in range(5):  # one action held constant, as a scripted push does
        s = s0 + 0.1 * rng.normal(size=13)
        model.update(s, a0, prior.mean(s, a0))
    for _ in range(5):
        s, a = random_sa(rng)
        np.testing.assert_allclose(model.predict(s, a)[0], prior.mean(s, a), atol=1e-9)
    _, B, _ = model.linearize(s0, a0)
    _, B_prior, _ = prior.linearize(s0, a0)
    np.testing.assert_allclose(B, B_prior, atol=1e-9)
