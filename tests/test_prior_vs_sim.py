"""The clamped-spring prior (13) against the simulator where its assumption holds: a peg on the floor."""

import numpy as np
from tests.test_physics import _push_to_floor

from vcskill.env import PegInHoleEnv
from vcskill.models import SpringPrior
from vcskill.task import TaskConfig, normalize_action, normalize_obs


def test_prior_predicts_e_and_f_of_a_peg_clamped_on_the_floor():
    # success never ends the episode here, so the peg rests on the hole's floor (clamped in −y)
    task = TaskConfig(success_depth_fraction=1.0)
    env = PegInHoleEnv(task, normalized=False)
    obs, _ = _push_to_floor(env, 20.0)
    prior = SpringPrior(task)
    eta = np.asarray(prior.eta)
    for dy in (-0.3e-3, -0.2e-3, 0.1e-3):  # press harder twice, then ease off (still in contact)
        action = np.array([0.0, dy, 0.0, 1000.0, 4000.0, 50.0])
        next_obs, *_ = env.step(action)
        mean = prior.predict(normalize_obs(obs, task), normalize_action(action, task))[0]
        predicted = mean * task.obs_scale  # back to physical units
        target = obs[0:3] + action[:3]  # e + Δx_d: the deviation if the peg does not move at all
        # Tolerance: the prior's own (1 − η) share of the deviation, plus the contact's give
        # (settled penetration stays below 5 µm at these loads) and the settle accuracy (< 5 µm).
        tol_e = (1 - eta) * np.abs(target) + 10e-6
        assert np.all(np.abs(predicted[0:3] - next_obs[0:3]) <= tol_e), (predicted[0:3], next_obs[0:3])
        tol_f = action[3:] * tol_e
        assert np.all(np.abs(predicted[3:6] - next_obs[3:6]) <= tol_f), (predicted[3:6], next_obs[3:6])
        obs = next_obs
