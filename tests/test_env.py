"""The Gymnasium contract, determinism, bad input."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tests.conftest import physical_step

import vcskill  # noqa: F401  (registers the env)
from vcskill.env import PegInHoleEnv


@pytest.mark.filterwarnings("ignore:.*Box observation space:UserWarning")
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning")
@pytest.mark.parametrize("normalized", [True, False])
def test_check_env(normalized):
    env = PegInHoleEnv(normalized=normalized)
    check_env(env, skip_render_check=True)


def test_registered_and_spaces():
    env = gym.make("vcskill/PegInHole2D-v0")
    assert env.observation_space.shape == (13,)
    assert env.action_space.shape == (6,)
    np.testing.assert_array_equal(env.action_space.low, -1)
    np.testing.assert_array_equal(env.action_space.high, 1)
    env.close()


def _rollout(seed, n=40):
    env = PegInHoleEnv()
    rng = np.random.default_rng(123)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(rng.uniform(-1, 1, 6))
        out.append(np.append(obs, r))
        if term or trunc:
            obs, _ = env.reset()
            out.append(obs)
    return out


def test_same_seed_same_trajectory():
    a, b = _rollout(7), _rollout(7)
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = _rollout(8)
    assert not all(np.array_equal(x, y) for x, y in zip(a, c, strict=False))


def test_observation_layout_physical(physical_env):
    env = physical_env
    obs, info = env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0})
    np.testing.assert_allclose(obs[:12], 0, atol=1e-9)  # reference on the pose: zero force
    obs, *_ , info = physical_step(env, dy=-0.2e-3, k=(1000.0, 2000.0, 5.0))
    # free space: e = 0, f = 0 after settling (to the settle accuracy, < 1 µm); Δx = the step (eq. 8)
    np.testing.assert_allclose(obs[9:12], [0, -0.2e-3, 0], atol=1e-6)
    np.testing.assert_allclose(obs[0:3], 0, atol=1e-6)
    np.testing.assert_allclose(obs[3:6], 0, atol=2e-3)
    assert obs[12] == 0.0


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_action_raises_naming_it(env, bad):
    env.reset(seed=0)
    action = np.zeros(6)
    action[4] = bad
    with pytest.raises(ValueError, match="k_y"):
        env.step(action)


def test_wrong_shape_raises(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))


def test_out_of_range_is_clipped_and_flagged(physical_env):
    env = physical_env
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0})
    y0 = env.unwrapped.robot.reference[1]
    _, _, _, _, info = env.step(np.array([0, 5e-3, 0, 1000, 9000, 5], dtype=np.float32))
    assert info["clipped"]
    assert env.unwrapped.robot.reference[1] - y0 == pytest.approx(1e-3, rel=1e-5)
    assert info["stiffness"][1] == pytest.approx(4000)
    _, _, _, _, info = env.step(np.array([0, -0.5e-3, 0, 1000, 2000, 5], dtype=np.float32))
    assert not info["clipped"]


def _diverged(result, physics):
    result.diverged = True


def _unsettled(result, physics):
    result.settled = False
    result.residual = 10 * physics.settle_residual_tol  # far from equilibrium at the substep cap


@pytest.mark.parametrize("fault, message", [(_diverged, "diverged"), (_unsettled, "did not settle")])
def test_faulty_step_ends_with_sim_error_never_nan(env, monkeypatch, fault, message):
    env.reset(seed=0)
    robot = env.unwrapped.robot
    original = robot.step

    def faulty(reference, stiffness):
        result = original(reference, stiffness)
        fault(result, robot.physics)
        return result

    monkeypatch.setattr(robot, "step", faulty)
    obs, reward, terminated, truncated, info = env.step(np.zeros(6))
    assert message in info["sim_error"] and truncated and not terminated
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)


def test_render_rgb_array():
    env = PegInHoleEnv(render_mode="rgb_array")
    env.reset(seed=0, options={"angle_deg": 3.0})
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 10  # something is drawn


def test_reward_terms_sum_and_signs(physical_env):
    env = physical_env
    env.reset(seed=0, options={"angle_deg": 0.0, "offset_mm": 0.0})
    _, reward, _, _, info = physical_step(env, dy=-1e-3, k=(0.0, 4000.0, 0.0))
    terms = info["reward_terms"]
    assert reward == pytest.approx(sum(terms.values()))
    assert terms["displacement"] == pytest.approx(1.0, abs=1e-3)  # moved down 1 mm = Δy_lmt
    assert terms["stiffness"] == pytest.approx(-0.1)  # ‖k/k_lmt‖∞ = 1, w_stf = 0.1
    assert terms["end"] == 0.0
