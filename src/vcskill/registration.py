"""Environment construction in one place: ``make_env`` (simulator or robot) and the Gymnasium id.

``robot="tcp://host:port"`` drives a robot behind the socket bridge (docs/protocol.md) with the
same spaces; otherwise the embedded MuJoCo simulator. The id ``vcskill/PegInHole2D-v0`` (registered
by ``import vcskill``) and the training loop build their env here, so neither ``env.py`` nor the
bridge needs to know the other.
"""

from __future__ import annotations

import gymnasium as gym

from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.env import PegInHoleEnv


def make_env(robot: str | None = None, **kwargs) -> gym.Env:
    """Entry point of ``vcskill/PegInHole2D-v0``; ``robot="tcp://host:port"`` drives a remote robot."""
    if robot:
        return RemotePegInHoleEnv(robot, **kwargs)
    return PegInHoleEnv(**kwargs)

