"""Environment construction in one place: ``make_env`` (simulator or robot) and the Gymnasium ids.

``robot="tcp://host:port"`` drives a robot behind the socket bridge (docs/protocol.md) with the
same spaces; otherwise the embedded MuJoCo simulator. The ids of :data:`ENV_IDS` (registered by
``import vcskill``) and the training loop build their env here, so neither ``env.py`` nor the
bridge needs to know the other.
"""

from __future__ import annotations

import gymnasium as gym

from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.env import PegInHoleEnv
from vcskill.task import TaskConfig

ENV_IDS: dict[str, dict] = {
    "vcskill/PegInHole2D-v0": {},
    "vcskill/PegInHole3D-v0": {"dofs": "spatial", "shape": "square", "stall_escape_after": 3},
    "vcskill/RoundPegInHole3D-v0": {"dofs": "spatial", "shape": "round"},
}
"""The registered envs and the TaskConfig fields each sets over the defaults: the paper's planar task; the 3D
square peg 23.00 in a 23.04 mm square hole and the round peg ⌀ 23.00 in ⌀ 23.04 mm, six DOFs (issue 21;
docs/task.md). The square cell's controller runs the stall escape, the round one's does not: measured to
help the one and to hurt the other (docs/task.md, "The stall escape")."""

ENV_ID_FIELDS = ("dofs", "shape")
"""The fields that make an id's env. Its other fields are its cell's defaults, which yours replace."""


def _fields(env_id: str) -> dict:
    if env_id not in ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; vcskill registers {', '.join(ENV_IDS)}")
    return ENV_IDS[env_id]


def env_defining_fields(env_id: str) -> dict:
    """The id's DOFs and shape (ENV_ID_FIELDS); ValueError for an id that is not vcskill's."""
    return {k: v for k, v in _fields(env_id).items() if k in ENV_ID_FIELDS}


def env_defaults(env_id: str) -> dict:
    """The id's cell defaults: its fields other than the DOFs and shape (ValueError for an unknown id)."""
    return {k: v for k, v in _fields(env_id).items() if k not in ENV_ID_FIELDS}


def env_task(env_id: str, task: TaskConfig | None = None) -> TaskConfig:
    """The task of a registered env id. Without ``task``: TaskConfig() with every field of the id (ENV_IDS);
    with one: ``task`` with the id's DOFs and shape, its other fields as they are (a task you pass is yours,
    the square's stall escape included). ValueError for an id that is not vcskill's."""
    base = TaskConfig().replace(**env_defaults(env_id)) if task is None else task
    return base.replace(**env_defining_fields(env_id))


def make_env(robot: str | None = None, *, env_id: str | None = None, **kwargs) -> gym.Env:
    """Entry point of the vcskill ids (``env_id`` sets the task's DOFs and shape, ENV_IDS);
    ``robot="tcp://host:port"`` drives a remote robot."""
    if env_id is not None:
        kwargs["task"] = env_task(env_id, kwargs.get("task"))
    if robot:
        return RemotePegInHoleEnv(robot, **kwargs)
    return PegInHoleEnv(**kwargs)
