import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from vcskill.task import (
    ConfigError,
    TaskConfig,
    denormalize_action,
    denormalize_obs,
    normalize_action,
    normalize_obs,
)


def test_paper_limits(task):
    # the paper's parameter table (§III.D) in SI units
    np.testing.assert_allclose(task.force_limit, [40, 40, 5])
    np.testing.assert_allclose(task.step_limit, [1e-3, 1e-3, np.radians(2)])
    np.testing.assert_allclose(task.stiffness_limit, [4000, 4000, 200])
    assert task.reward_weights == (1.0, 1.0, 0.1)
    assert task.max_steps == 100
    assert task.clearance == pytest.approx(40e-6)


@pytest.mark.parametrize(
    "field, value",
    [("hole_width_mm", 22.9), ("force_limit_xy_N", -1.0), ("torque_limit_Nm", float("nan")),
     ("max_steps", 0), ("peg_length_mm", 10.0), ("friction", -0.1)],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ConfigError) as err:
        TaskConfig(**{field: value})
    assert err.value.field_name == field
    assert field in str(err.value)


def test_from_dict_rejects_unknown_key():
    with pytest.raises(ConfigError, match="bogus"):
        TaskConfig.from_dict({"bogus": 1})
    assert TaskConfig.from_dict({"friction": 0.3}).friction == 0.3


@given(st.lists(st.floats(-1, 1), min_size=6, max_size=6))
def test_action_normalization_round_trip(values):
    task = TaskConfig()
    a = np.array(values)
    physical = denormalize_action(a, task)
    assert np.all(physical >= task.action_low - 1e-12) and np.all(physical <= task.action_high + 1e-12)
    np.testing.assert_allclose(normalize_action(physical, task), a, atol=1e-12)


def test_normalization_constants(task):
    # a spring at full stiffness on a deviation of f_lmt/k_lmt is exactly at the force limit
    obs = np.concatenate([task.deviation_scale, task.force_limit, task.force_limit, task.step_limit, [0.5]])
    np.testing.assert_allclose(normalize_obs(obs, task), [1] * 12 + [0.5])
    np.testing.assert_allclose(denormalize_obs(normalize_obs(obs, task), task), obs)
    np.testing.assert_allclose(denormalize_action(np.array([0, 0, 0, -1, 1, 0]), task)[3:], [0, 4000, 100])
