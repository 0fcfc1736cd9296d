"""Our DDPG/TD3 update (vcskill.agents.update) against SB3's own ``TD3.train``, and the cloning loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3

from vcskill.agents.algorithms import make_algorithm
from vcskill.agents.cloning import DemoBuffer, bc_actor_loss
from vcskill.agents.config import TrainConfig
from vcskill.agents.update import sb3_actor_loss

OBS = spaces.Box(-np.inf, np.inf, (13,), np.float32)
ACT = spaces.Box(-1.0, 1.0, (6,), np.float32)
UPDATES = 60


@pytest.fixture(autouse=True)
def _one_thread():
    """As the training loop runs (two threads on a busy machine are ~100× slower here)."""
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


def _model(method: str, symmetric: bool, bc_weight: float = 0.0, seed: int = 3):
    config = TrainConfig.from_preset("paper", {
        "method": method, "seed": seed, "cloning": {"weight": bc_weight}, "run": {"tensorboard": False},
        "learner": {"symmetric_actor": symmetric, "batch_size": 32, "buffer_size": 1000}})
    model = make_algorithm(config, OBS, ACT)
    rng = np.random.default_rng(0)  # the same contents in every model's buffer
    for _ in range(400):
        obs, next_obs = rng.normal(size=(2, 1, 13)).astype(np.float32)
        model.replay_buffer.add(obs, next_obs, rng.uniform(-1, 1, (1, 6)).astype(np.float32),
                                rng.normal(size=1).astype(np.float32), rng.random(1) < 0.1,
                                [{"TimeLimit.truncated": bool(rng.random() < 0.05)}])
    return model


def _trained(model, train) -> dict[str, th.Tensor]:
    np.random.seed(11)  # replay sampling
    th.manual_seed(12)  # target smoothing noise
    for _ in range(UPDATES):
        train(model)
    return {k: v.detach().clone() for k, v in model.policy.state_dict().items()}


def _max_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a)


def _sb3_train(model) -> None:
    TD3.train(model, gradient_steps=1, batch_size=model.batch_size)  # SB3's own, bypassing ours


def _our_train(model) -> None:
    model.train(gradient_steps=1, batch_size=model.batch_size)


@pytest.mark.parametrize("method, symmetric", [("ddpg", False), ("td3", False), ("ddpg", True)])
def test_with_bc_weight_0_our_update_gives_sb3s_parameters(method, symmetric):
    initial = {k: v.detach().clone() for k, v in _model(method, symmetric).policy.state_dict().items()}
    sb3 = _trained(_model(method, symmetric), _sb3_train)
    ours = _trained(_model(method, symmetric), _our_train)
    assert _max_difference(sb3, initial) > 1e-3  # the comparison is not between untrained networks
    assert _max_difference(ours, sb3) <= 1e-6


def test_the_comparison_detects_a_changed_actor_loss(monkeypatch):
    sb3 = _trained(_model("ddpg", False), _sb3_train)
    model = _model("ddpg", False)
    monkeypatch.setattr(type(model), "actor_loss", lambda self, nets, obs: (1.01 * sb3_actor_loss(nets, obs)[0], {}))
    assert _max_difference(_trained(model, _our_train), sb3) > 1e-6


def test_with_demonstrations_the_update_uses_the_cloning_loss():
    model = _model("ddpg", True, bc_weight=0.4)
    model.demo_buffer = DemoBuffer(100, 13, 6, np.random.default_rng(0))
    for _ in range(50):
        model.demo_buffer.add(np.ones(13, np.float32), np.zeros(6, np.float32))
    plain = _trained(_model("ddpg", True, bc_weight=0.4), _our_train)  # no demo buffer: SB3's loss
    cloned = _trained(model, _our_train)
    assert "train/bc_loss" in model.logger.name_to_value
    assert _max_difference(cloned, plain) > 1e-4


class _Nets:
    """Stand-in networks: μ(s) = θ s (θ a scalar) and Q₁(s, a) = Σ_j s_j a_j."""

    def __init__(self, theta: float):
        self.theta = th.tensor(theta, requires_grad=True)

    def actor(self, obs):
        return self.theta * obs

    def q1(self, obs, actions):
        return (obs * actions).sum(dim=1, keepdim=True)


def test_bc_actor_loss_is_the_normalized_q_term_plus_the_weighted_cloning_error():
    gen = th.Generator().manual_seed(0)
    obs, demo_obs, demo_actions = (th.randn(n, 6, generator=gen) for n in (4, 5, 5))
    nets, weight, theta = _Nets(0.7), 0.4, 0.7
    loss, extra = bc_actor_loss(nets, obs, demo_obs, demo_actions, weight)
    loss.backward()
    # Q = θ Σ s² > 0: −mean Q / mean |Q| = −1; its gradient with the scale held fixed is −1/θ
    error = theta * demo_obs - demo_actions
    assert float(extra["bc_loss"].detach()) == pytest.approx(float((error ** 2).mean()), rel=1e-6)
    assert float(loss.detach()) == pytest.approx(-1.0 + weight * float((error ** 2).mean()), rel=1e-6)
    expected_grad = -1.0 / theta + weight * float((2 * error * demo_obs).mean())
    assert float(nets.theta.grad) == pytest.approx(expected_grad, rel=1e-5)


def test_bc_actor_loss_floors_the_q_scale():
    nets = _Nets(0.0)  # μ = 0: Q = 0, the scale floored at 1e-6 instead of dividing by zero
    obs, demo_obs = th.ones(3, 6), th.ones(2, 6)
    loss, _ = bc_actor_loss(nets, obs, demo_obs, th.full((2, 6), 0.5), 2.0)
    assert float(loss.detach()) == pytest.approx(2.0 * 0.25)
