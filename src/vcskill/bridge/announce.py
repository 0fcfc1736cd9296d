"""The robot's announcement in the hello reply: its task, limits and overload mode.

One place builds the announcement (:func:`announce`, the server), reads it back into a
:class:`~vcskill.task.TaskConfig` (:func:`task_from_hello`, the client) and compares two of them
(:func:`robot_differences`, the client at every reconnect): a robot that changed between two
connections must never be driven with the old normalization.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from vcskill.bridge.protocol import ProtocolError, to_jsonable
from vcskill.task import TaskConfig

_TASK_FIELDS = tuple(f.name for f in dataclasses.fields(TaskConfig) if f.name != "extra")


def announce(task: TaskConfig, on_overload: str) -> dict:
    """The hello reply's task fields (§4.1): SI ``limits`` and the full ``task`` object (§4.6)."""
    return {
        "limits": {
            "step": task.step_limit.tolist(),
            "stiffness": task.stiffness_limit.tolist(),
            "force": task.force_limit.tolist(),
        },
        "max_steps": task.max_steps,
        "hole_depth": task.hole_depth,
        "success_depth_fraction": task.success_depth_fraction,
        "on_overload": on_overload,
        "task": to_jsonable(task.to_dict()),
    }


def task_from_hello(hello: dict) -> TaskConfig:
    """The robot's TaskConfig: its ``task`` object if it sent one, else the SI ``limits`` over
    TaskConfig's own defaults (a robot server that is not vcskill may send only those)."""
    try:
        if isinstance(hello.get("task"), dict):
            return TaskConfig.from_dict({k: v for k, v in hello["task"].items() if k in _TASK_FIELDS})
        return _task_from_limits(hello)
    except (KeyError, TypeError, ValueError) as exc:
        raise ProtocolError("bad_request", f"the robot's hello has unusable limits/task: {exc}") from None


def _task_from_limits(hello: dict) -> TaskConfig:
    limits = hello["limits"]
    step, stiffness, force = (np.asarray(limits[k], dtype=float) for k in ("step", "stiffness", "force"))
    if not (step.shape == stiffness.shape == force.shape == (3,)):
        # a robot of six DOFs must send its task object (its DOFs and cell), not only the limits
        raise ValueError("limits must be three 3-vectors (a 6-DOF robot sends its 'task' with dofs = 'spatial')")
    if step[0] != step[1] or stiffness[0] != stiffness[1] or force[0] != force[1]:
        raise ValueError("vcskill needs equal x and y limits")
    values = dict(
        max_step_xy_mm=float(step[0]) * 1e3, max_step_w_deg=math.degrees(step[2]),
        max_stiffness_xy_N_per_m=float(stiffness[0]), max_stiffness_w_Nm_per_rad=float(stiffness[2]),
        force_limit_xy_N=float(force[0]), torque_limit_Nm=float(force[2]),
    )
    if "max_steps" in hello:
        values["max_steps"] = int(hello["max_steps"])
    if "success_depth_fraction" in hello:
        values["success_depth_fraction"] = float(hello["success_depth_fraction"])
    if "hole_depth" in hello:
        values["hole_depth_mm"] = float(hello["hole_depth"]) * 1e3
        # the peg must stick out of a deeper hole than the default
        values["peg_length_mm"] = max(TaskConfig.peg_length_mm, values["hole_depth_mm"] + 10.0)
    return TaskConfig(**values)


def robot_differences(mine: TaskConfig, my_mode: str, theirs: TaskConfig, their_mode: str,
                      fields: tuple[str, ...] = _TASK_FIELDS) -> list[str]:
    """Each difference between two announcements, as ``"name: mine -> theirs"``."""
    a, b = mine.to_dict(), theirs.to_dict()
    out = [f"{name}: {a[name]!r} -> {b[name]!r}" for name in fields if not _same(a[name], b[name])]
    if my_mode != their_mode:
        out.append(f"on_overload: {my_mode!r} -> {their_mode!r}")
    return out


LIMIT_FIELDS = ("dofs", "force_limit_xy_N", "torque_limit_Nm", "max_step_xy_mm", "max_step_w_deg",
                "max_stiffness_xy_N_per_m", "max_stiffness_w_Nm_per_rad", "max_steps")
"""What a learner's ``task`` expectation is checked on at the first connect: the DOFs (a 3-DOF learner must
never drive a 6-DOF robot, nor the reverse) and the limits."""


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=0.0)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b
