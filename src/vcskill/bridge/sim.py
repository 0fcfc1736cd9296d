"""The MuJoCo simulator as a :class:`~vcskill.bridge.backend.RobotBackend` (``vcskill serve-sim``)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from vcskill import __version__
from vcskill.bridge.backend import RobotState
from vcskill.env import PegInHoleEnv
from vcskill.sim import PhysicsConfig
from vcskill.task import TaskConfig


class RobotSideEnv(PegInHoleEnv):
    """The simulator as the robot side sees it: physical SI units, float64 observations,
    exact (float64) action bounds — so nothing is rounded before it reaches the wire. Its observation is
    the state (8) whatever the task's learner inputs (``observe_tilt``, ``observe_position``): the wire
    carries (8), and the learner appends its inputs from the reply's ``info`` (docs/protocol.md, "Learner
    inputs beyond (8)")."""

    def __init__(self, task: TaskConfig | None = None, **kwargs):
        kwargs["normalized"] = False
        kwargs["dtype"] = np.float64
        super().__init__(task, **kwargs)

    def _make_spaces(self) -> None:
        super()._make_spaces()
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(self.task.state_dim,), dtype=self.dtype)

    def _emit(self, obs_physical: np.ndarray, info: dict) -> np.ndarray:
        return obs_physical.astype(self.dtype)


class SimBackend:
    """The simulated robot: :class:`RobotSideEnv` behind the backend interface. Its ``hold``
    cannot fail; the transport's rules for one that does are tested with other backends."""

    name = f"vcskill-sim {__version__}"

    def __init__(self, task: TaskConfig | None = None, *, on_overload: str = "recover",
                 physics: PhysicsConfig | None = None, env: RobotSideEnv | None = None):
        if env is not None and not isinstance(env, RobotSideEnv):
            raise ValueError("env must be a vcskill.bridge.sim.RobotSideEnv (physical units, float64)")
        self.env = env if env is not None else RobotSideEnv(task, on_overload=on_overload, physics=physics)

    @property
    def task(self) -> TaskConfig:
        return self.env.task

    @property
    def on_overload(self) -> str:
        return self.env.on_overload

    def reset(self, seed, options):
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        return self.env.step(action)

    def hold(self) -> None:
        self.env.robot.hold()

    def state(self) -> RobotState:
        robot = self.env.robot
        wrench = np.asarray(robot.sensed_wrench(), dtype=float)
        if self.task.sensor_bias_N > 0:  # what the sensor reads (its bias; no noise draw here)
            wrench = wrench + self.env.sensor_bias
        return RobotState(pose=np.asarray(robot.pose, dtype=float), reference=robot.reference.copy(),
                          stiffness=robot.stiffness.copy(), wrench=wrench)

    def close(self) -> None:
        self.env.close()
