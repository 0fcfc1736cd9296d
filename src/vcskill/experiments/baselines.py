"""The non-learned rows of Table II: constant-stiffness push, recovery heuristic, pure MPC on KLMF."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from vcskill.controllers import PurePushController, RecoveryHeuristic
from vcskill.env import PegInHoleEnv
from vcskill.experiments.robustness import ANGLES_DEG, run_trial, seeded_starts
from vcskill.planning import exploration_mpc

BASELINES = ("constant-stiffness push", "recovery heuristic", "pure MPC (KLMF)")


def baseline_controller(name: str, env: PegInHoleEnv) -> tuple[Callable, Callable]:
    """(act(obs, info) -> env action, reset()) for one of BASELINES."""
    task = env.task
    if name == "constant-stiffness push":
        push = PurePushController(task)
        return (lambda obs, info: env.encode_action(push.act(obs, info))), push.reset
    if name == "recovery heuristic":
        heuristic = RecoveryHeuristic(task)
        return (lambda obs, info: env.encode_action(heuristic.act(obs, info))), heuristic.reset
    if name == "pure MPC (KLMF)":
        mpc = exploration_mpc(task)
        last = {}

        def act(obs, info):
            # feed the transition that led here (Algorithm 1: R_fitting gets every stored step)
            if "obs" in last and not info.get("lppr_active", False):
                mpc.observe(last["obs"], last["action"], obs)
            action = mpc.act(obs)
            last["obs"], last["action"] = np.asarray(obs, float), action
            return action

        def reset():
            last.clear()
            mpc.reset()

        return act, reset
    raise ValueError(f"unknown baseline {name!r}; choose from {BASELINES}")


def baseline_job(params: dict, out_dir) -> dict:
    """Sweep job: a non-learned controller on the starts the learned runs 0…runs−1 meet in Table II."""
    from vcskill.experiments.learning import TABLE2_SEED_OFFSET

    env = PegInHoleEnv()
    act, reset = baseline_controller(params["name"], env)
    angles = params.get("angles", ANGLES_DEG)
    trials = []
    for run in range(int(params["runs"])):
        for row in seeded_starts(env.task, angles, 1, TABLE2_SEED_OFFSET + run):
            trials.append(run_trial(env, act, row[0], reset))
    return {"name": params["name"], "trials": trials}


def baseline_trials(name: str, trials: int = 10, seed: int = 0, angles=ANGLES_DEG) -> list[dict]:
    env = PegInHoleEnv()
    act, reset = baseline_controller(name, env)
    results = []
    for row in seeded_starts(env.task, angles, trials, seed):
        for start in row:
            results.append(run_trial(env, act, start, reset))
    return results
