"""η online (vcskill.models.eta): the realized/commanded-motion estimator of the clamping
probabilities of the spring prior (13) recovers a known clamping and stays in [0, 1]."""

import numpy as np
import pytest

from vcskill.models import ClampingEstimator, KalmanLocalModel, OnlineEtaPrior, SpringPrior
from vcskill.models.prior import PAPER_ETA
from vcskill.task import TaskConfig

TASK = TaskConfig()


def transitions(eta, count, seed=0, noise=0.0):
    """(s, a, s') normalized, s' made by eq. (13) with clamping ``eta`` (+ Gaussian noise)."""
    rng = np.random.default_rng(seed)
    truth = SpringPrior(TASK, eta=eta)
    out = []
    for _ in range(count):
        s = rng.normal(0, 0.3, 13)
        a = rng.uniform(-1, 1, 6)
        out.append((s, a, truth.mean(s, a) + rng.normal(0, noise, 13)))
    return out


@pytest.mark.parametrize("eta", [(0.3, 0.8, 0.6), (0.0, 1.0, 0.5), (0.99, 0.5, 0.99)])
def test_recovers_known_clamping_exactly_without_shrinkage(eta):
    estimator = ClampingEstimator(TASK, window=5, strength=0.0)
    for s, a, s_next in transitions(eta, 7):
        estimator.update(s, a, s_next)
    np.testing.assert_allclose(estimator.eta, eta, atol=1e-9)


def test_recovers_known_clamping_with_noise_and_shrinkage():
    eta = np.array([0.2, 0.7, 0.4])
    estimator = ClampingEstimator(TASK, window=200, strength=1.0)
    for s, a, s_next in transitions(eta, 200, seed=1, noise=0.01):
        estimator.update(s, a, s_next)
    np.testing.assert_allclose(estimator.eta, eta, atol=0.03)


def test_shrinks_toward_eta0_and_resets():
    estimator = ClampingEstimator(TASK, eta0=(0.99, 0.99, 0.99), strength=1.0)
    np.testing.assert_array_equal(estimator.eta, [0.99, 0.99, 0.99])  # no data: η0
    (s, a, s_next), = transitions((0.0, 0.0, 0.0), 1)
    eta = estimator.update(s, a, s_next)
    # one free step of commanded motion u: 1 − η̂ = u²/(u² + u0²)·1 + u0²/(u² + u0²)·0.01, between the two
    u, _ = ClampingEstimator.commanded_realized(TASK, s, a, s_next)
    w = u**2 / (u**2 + TASK.step_limit**2)
    np.testing.assert_allclose(1 - eta, w + (1 - w) * 0.01, rtol=1e-9)
    estimator.reset()
    np.testing.assert_array_equal(estimator.eta, [0.99, 0.99, 0.99])
    assert estimator.n_samples == 0


def test_optimistic_estimate_finds_freer_motion_but_never_more_clamping_than_eta0():
    eta0 = np.array([0.99, 0.5, 0.99])
    optimistic = ClampingEstimator(TASK, eta0=eta0, window=5, strength=0.0, optimistic=True)
    plain = ClampingEstimator(TASK, eta0=eta0, window=5, strength=0.0)
    for s, a, s_next in transitions((0.2, 1.0, 0.3), 5):  # x and w freer than η0, y fully clamped (a jam)
        optimistic.update(s, a, s_next)
        plain.update(s, a, s_next)
    np.testing.assert_allclose(plain.eta, (0.2, 1.0, 0.3), atol=1e-9)
    np.testing.assert_allclose(optimistic.eta, (0.2, 0.5, 0.3), atol=1e-9)  # y stays at η0


def test_window_forgets_old_transitions():
    estimator = ClampingEstimator(TASK, window=3, strength=0.0)
    for s, a, s_next in transitions((0.1, 0.1, 0.1), 5) + transitions((0.9, 0.6, 0.3), 3, seed=2):
        estimator.update(s, a, s_next)
    np.testing.assert_allclose(estimator.eta, (0.9, 0.6, 0.3), atol=1e-9)


def test_stays_in_unit_interval_on_any_data():
    rng = np.random.default_rng(3)
    for strength in (0.0, 1.0):
        estimator = ClampingEstimator(TASK, window=5, strength=strength)
        for _ in range(300):
            s, a, s_next = rng.normal(0, 2, 13), rng.uniform(-1, 1, 6), rng.normal(0, 5, 13)
            eta = estimator.update(s, a, s_next)
            assert np.all((eta >= 0) & (eta <= 1))
    # overshoot (Δx = 3u ⇒ ratio −2) and reversal (Δx = −u ⇒ ratio 2) clip to 0 and 1
    for factor, expected in ((3.0, 0.0), (-1.0, 1.0)):
        estimator = ClampingEstimator(TASK, strength=0.0)
        s, a = np.zeros(13), np.full(6, 0.5)
        s_next = np.zeros(13)
        s_next[9:12] = factor * a[:3] * TASK.step_limit / TASK.obs_scale[9:12]
        np.testing.assert_array_equal(estimator.update(s, a, s_next), np.full(3, expected))


def test_rejects_bad_parameters():
    with pytest.raises(ValueError, match="eta0"):
        ClampingEstimator(TASK, eta0=(1.2, 0.5, 0.5))
    with pytest.raises(ValueError, match="strength"):
        ClampingEstimator(TASK, strength=-1)


def test_online_prior_becomes_exact_on_its_own_dynamics():
    eta = (0.3, 0.8, 0.6)
    data = transitions(eta, 10)
    prior = OnlineEtaPrior(TASK, strength=0.0)
    for s, a, s_next in data[:5]:
        prior.update(s, a, s_next)
    for s, a, s_next in data[5:]:
        np.testing.assert_allclose(prior.mean(s, a), s_next, atol=1e-9)
    prior.reset()
    np.testing.assert_array_equal(prior.eta, PAPER_ETA)


def test_klmf_with_online_eta_beats_constant_eta_on_unclamped_data():
    data = transitions((0.2, 0.5, 0.3), 40, seed=4, noise=0.005)
    online, constant = KalmanLocalModel(TASK, eta_online=True), KalmanLocalModel(TASK)
    errors = {"online": [], "constant": []}
    for s, a, s_next in data:
        for name, model in (("online", online), ("constant", constant)):
            errors[name].append(np.linalg.norm(model.predict(s, a)[0] - s_next))
            model.update(s, a, s_next)
    assert np.mean(errors["online"][5:]) < 0.5 * np.mean(errors["constant"][5:])
    assert online.eta_online and not constant.eta_online


def test_train_config_option_and_guide_model():
    from vcskill.agents.config import TrainConfig
    from vcskill.planning.settings import EXPLORATION, guide_model
    from vcskill.task import ConfigError

    config = TrainConfig.from_dict({"guide": {"eta": "constant"}})
    assert TrainConfig.from_toml(config.to_toml()) == config and TrainConfig().guide.eta == "online"
    assert TrainConfig.from_preset("paper").guide.eta == "constant"
    with pytest.raises(ConfigError, match="guide.eta"):
        TrainConfig.from_dict({"guide": {"eta": "yes"}})
    model = guide_model(TASK, EXPLORATION, "online")
    assert isinstance(model.prior, OnlineEtaPrior) and model.residual_fit
    np.testing.assert_array_equal(model.prior.estimator.eta0, EXPLORATION.eta)
    assert not isinstance(guide_model(TASK, EXPLORATION).prior, OnlineEtaPrior)


@pytest.mark.parametrize("eta_online", [True, False])
def test_residual_fit_is_exact_at_its_points_with_eta_online(eta_online):
    """KLMF fitting eq. (12) to the prior's residual: on noise-free data of eq. (13) with η = (0.2, 0.5,
    0.3), z = ŝ'_prior + fit reproduces s' at the 5 fitted transitions (to the ridge's shrinkage).
    Each residual must be taken against the η̂ in force when z is formed, not the η̂ of its own update
    (as shipped before: max |z − s'| 0.33)."""
    from vcskill.planning.settings import EXPLORATION

    model = KalmanLocalModel(TASK, n=5, eta=np.array(EXPLORATION.eta), residual_fit=True, eta_online=eta_online)
    data = transitions((0.2, 0.5, 0.3), 5, seed=3)
    for s, a, s_next in data:
        model.update(s, a, s_next)
    if eta_online:
        assert np.abs(model.prior.eta - EXPLORATION.eta).max() > 0.1  # η̂ moved while the window filled
    errors = [np.abs(model.linear.mean_x(np.concatenate([s, a])) + model.prior.mean(s, a) - s_next).max()
              for s, a, s_next in data]
    assert max(errors) < 0.01, errors
