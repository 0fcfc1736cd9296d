"""The exploration MPC (one-step iLQG on KLMF), with no learning, in the simulator."""

import numpy as np
import pytest

from vcskill.env import PegInHoleEnv
from vcskill.experiments.baselines import MPCController
from vcskill.planning.settings import EXPLORATION, guide_planner
from vcskill.rollout import Start, rollout


@pytest.mark.parametrize("angle_deg, offset_mm", [(0.0, -0.3), (0.0, 0.2), (1.0, 0.4), (-1.0, -0.1)])
def test_mpc_inserts_from_0_and_1_degree(angle_deg, offset_mm):
    env = PegInHoleEnv()
    result = rollout(env, MPCController(env.task), Start(angle_deg, offset_mm))
    assert result.success, f"{angle_deg}°, offset {offset_mm} mm: {result.ending.value} at {result.depth_mm:.1f} mm"
    # the planner stays inside its own box: the stiffness floor keeps the robot able to move
    assert max(result.peak_wrench[:2]) < env.task.force_limit_xy_N


def test_mpc_actions_inside_bounds_and_stiffness_floor():
    env = PegInHoleEnv()
    mpc = guide_planner(env.task)
    obs, _ = env.reset(seed=3)
    for _ in range(15):
        action = mpc.act(obs)
        assert np.all(action >= -1) and np.all(action <= 1)
        assert np.all((action[3:] + 1) / 2 >= np.array(EXPLORATION.stiffness_floor) - 1e-9)
        next_obs, _, terminated, truncated, _ = env.step(action)
        mpc.observe(obs, action, next_obs)
        obs = next_obs
        if terminated or truncated:
            break
