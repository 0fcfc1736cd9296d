"""MuJoCo simulation of the compliant robot and the peg-in-hole cell."""

from vcskill.sim.model import PhysicsConfig, build_mjcf, build_model
from vcskill.sim.robot import SettleResult, StiffnessRobot

__all__ = ["PhysicsConfig", "SettleResult", "StiffnessRobot", "build_mjcf", "build_model"]
