"""Load a trained policy (the SB3 zip a run saved) and act with it, deterministically."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vcskill.agents.config import TrainConfig, upgrade_saved

POLICY_FILE = "policy.zip"


@dataclass
class TrainedPolicy:
    """A trained learner: ``act(obs (obs_dim,)) -> action (act_dim,)`` of its task, normalized (the env's default)."""

    model: object
    """The SB3 algorithm (PaperDDPG, SplitTD3 or SplitSAC)."""
    config: TrainConfig
    """The config of the run that trained it (its task, method...)."""
    path: Path

    def act(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        from vcskill.agents.algorithms import policy_actions

        obs = np.asarray(obs, dtype=np.float32)
        n = self.config.task.obs_dim  # 13 (eq. 8), 14 with TaskConfig.observe_tilt
        if obs.shape != (n,) or not np.all(np.isfinite(obs)):
            raise ValueError(f"obs: expected {n} finite numbers, got shape {obs.shape}")
        return policy_actions(self.model, obs[None], deterministic=deterministic)[0].astype(np.float32)

    __call__ = act


def load_policy(path: str | Path) -> TrainedPolicy:
    """Load ``policy.zip`` from a run folder, or a zip saved by ``vcskill train``.

    The zip carries the run's config (attribute ``vcskill_config``), which names the algorithm.
    """
    path = Path(path)
    zip_path = path / POLICY_FILE if path.is_dir() else path
    if not zip_path.is_file():
        hint = " (an interrupted run? finish it with `vcskill train --resume DIR`)" if path.is_dir() else ""
        raise FileNotFoundError(f"no trained policy at {zip_path}{hint}")
    from stable_baselines3.common.save_util import load_from_zip_file

    from vcskill.agents.algorithms import load_algorithm

    try:
        data, _, _ = load_from_zip_file(zip_path, load_data=True, device="cpu")
    except Exception as exc:  # noqa: BLE001 - any unreadable zip is the user's bad input
        raise ValueError(f"{zip_path} is not an SB3 policy zip: {exc}") from None
    if not data or "vcskill_config" not in data:
        raise ValueError(f"{zip_path} was not saved by vcskill train (no vcskill_config in it)")
    saved = data["vcskill_config"]
    config = TrainConfig.from_dict(upgrade_saved(saved))
    model = load_algorithm(zip_path, config.algorithm)
    return TrainedPolicy(model=model, config=config, path=zip_path)
