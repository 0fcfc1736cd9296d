"""Learning agents (DESIGN.md "Agents"): DDPG, TD3 and SAC on Stable-Baselines3, model-guided
exploration (MGE, Algorithm 1) with its planner settings, imagination rollouts (ImR), the training
loop with checkpoints and resume, and deterministic evaluation. See docs/agents.md.

    from vcskill.agents import TrainConfig, train
    result = train(TrainConfig(method="mge", episodes=110, seed=0), "runs/mge-0")

Names are imported lazily (torch and SB3 load only when used), so ``vcskill --help`` stays fast.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "TrainConfig": "vcskill.agents.config",
    "METHODS": "vcskill.agents.config",
    "load_config": "vcskill.agents.config",
    "train": "vcskill.agents.training",
    "resume": "vcskill.agents.training",
    "read_run_config": "vcskill.agents.training",
    "RunResult": "vcskill.agents.training",
    "RunDirError": "vcskill.agents.training",
    "Trainer": "vcskill.agents.training",
    "EpisodeRecord": "vcskill.agents.runlog",
    "read_csv": "vcskill.agents.runlog",
    "episodes_to_rolling_success": "vcskill.agents.runlog",
    "episodes_to_eval_success": "vcskill.agents.runlog",
    "load_policy": "vcskill.agents.policy",
    "TrainedPolicy": "vcskill.agents.policy",
    "evaluate_angles": "vcskill.agents.evaluation",
    "evaluate_directions": "vcskill.agents.evaluation",
    "evaluate_starts": "vcskill.agents.evaluation",
    "AngleSummary": "vcskill.agents.evaluation",
    "ActorExploration": "vcskill.agents.exploration",
    "ExplorationMechanism": "vcskill.agents.exploration",
    "ModelGuidedExploration": "vcskill.agents.mge",
    "MPCGuide": "vcskill.agents.mge",
    "UprightGuide": "vcskill.agents.mge",
    "GuideSequence": "vcskill.agents.mge",
    "SearchGuide": "vcskill.agents.search",
    "ImaginationExploration": "vcskill.agents.imr",
    "ImaginationRollouts": "vcskill.agents.imr",
    "synthetic_reward": "vcskill.agents.imr",
    "MixedReplayBuffer": "vcskill.agents.replay",
    "PaperDDPG": "vcskill.agents.algorithms",
    "SplitTD3": "vcskill.agents.algorithms",
    "SplitSAC": "vcskill.agents.algorithms",
    "make_algorithm": "vcskill.agents.algorithms",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'vcskill.agents' has no attribute {name!r}")


def __dir__():
    return __all__
