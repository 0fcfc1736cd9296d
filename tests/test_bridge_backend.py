"""A robot backend that is not the simulator: a scripted spring robot with a delay, behind the
bridge's transport, driven end to end by RemotePegInHoleEnv over a real loopback socket
(docs/protocol.md, "Connecting your controller")."""

from __future__ import annotations

import math
import time

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from test_bridge import Raw, wait_until
from vcskill.bridge.backend import RobotBackend, RobotState
from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.bridge.server import BridgeServer
from vcskill.reward import is_overload, reward_terms, terminal_reward
from vcskill.task import TaskConfig


class SpringRobot:
    """The peg tip as a point on the robot's spring, f = K (x_d − x): it follows the reference
    except where a wall stops it — the table top y = 0 outside the slot, the slot's floor y = −H
    inside it (|x| within half the clearance). Every command takes ``delay_s`` (a controller's
    cycle). Observation, reward and episode end as docs/protocol.md §2 and §5 describe them."""

    name = "spring-robot (tests)"

    def __init__(self, task: TaskConfig | None = None, delay_s: float = 0.002):
        self.task = task if task is not None else TaskConfig()
        self.on_overload = "recover"  # an overload ends the episode; every reset is a fresh start
        self.delay_s = delay_s
        self.pose = self.reference = np.zeros(3)
        self.stiffness = 0.5 * self.task.stiffness_limit
        self.commands: list[tuple[np.ndarray, np.ndarray]] = []
        """Every (reference, stiffness) commanded, as the controller received it."""
        self._steps = 0
        self._prev_pose, self._prev_wrench = np.zeros(3), np.zeros(3)

    def wrench(self) -> np.ndarray:
        return self.stiffness * (self.reference - self.pose)

    def _settle(self) -> None:
        x, y, w = self.reference
        in_slot = abs(x) <= 0.5 * (self.task.hole_width_mm - self.task.peg_width_mm) * 1e-3
        floor = -self.task.hole_depth if in_slot else 0.0
        time.sleep(self.delay_s)  # the controller's cycle: move, settle, sense
        self.pose = np.array([x, max(y, floor), w])

    def _observation(self, wrench: np.ndarray) -> np.ndarray:
        depth = min(1.0, max(0.0, -self.pose[1] / self.task.hole_depth))
        return np.concatenate([self.reference - self.pose, wrench, wrench - self._prev_wrench,
                               self.pose - self._prev_pose, [depth]])

    def _info(self, obs: np.ndarray, wrench: np.ndarray, **flags) -> dict:
        return {"success": False, "overload": False, "lppr_active": False, "clipped": False,
                "out_of_workspace": False, "depth_mm": float(obs[12] * self.task.hole_depth_mm),
                "pose": self.pose, "reference": self.reference, "stiffness": self.stiffness, "wrench": wrench,
                **flags}

    def reset(self, seed, options):
        angle = float(options.get("angle_deg", 0.0))
        if abs(angle) >= self.task.workspace_angle_deg:
            raise ValueError(f"angle_deg must be inside ±{self.task.workspace_angle_deg}°, got {angle}")
        self.pose = np.array([0.0, self.task.start_gap_mm * 1e-3, math.radians(angle)])
        self.reference = self.pose.copy()
        self.stiffness = 0.5 * self.task.stiffness_limit
        self._steps = 0
        self._prev_pose, self._prev_wrench = self.pose.copy(), np.zeros(3)
        obs = self._observation(np.zeros(3))
        return obs, self._info(obs, np.zeros(3), start="fresh")

    def step(self, action):
        self._prev_pose, self._prev_wrench = self.pose.copy(), self.wrench()
        self.reference, self.stiffness = self.reference + action[:3], action[3:].copy()
        self.commands.append((self.reference.copy(), self.stiffness.copy()))
        self._settle()
        self._steps += 1
        t, wrench = self.task, self.wrench()
        obs = self._observation(wrench)
        overload = bool(is_overload(wrench, t).any())
        success = obs[12] > t.success_depth_fraction and not overload
        out = (abs(self.pose[0]) > t.workspace_lateral_mm * 1e-3 or self.pose[1] > t.workspace_above_mm * 1e-3
               or abs(math.degrees(self.pose[2])) > t.workspace_angle_deg)
        terms = reward_terms(obs[10], wrench, action[3:], t)
        terms["end"] = terminal_reward(success, overload, out)
        terminated = bool(success or overload or out)
        truncated = not terminated and self._steps >= t.max_steps
        info = self._info(obs, wrench, success=success, overload=overload, out_of_workspace=out, reward_terms=terms)
        return obs, float(sum(terms.values())), terminated, truncated, info

    def hold(self) -> None:
        self.reference = self.pose.copy()

    def state(self) -> RobotState:
        return RobotState(self.pose.copy(), self.reference.copy(), self.stiffness.copy(), self.wrench())

    def close(self) -> None:
        pass


def test_the_spring_robot_is_a_backend():
    assert isinstance(SpringRobot(), RobotBackend)
    with pytest.raises(TypeError, match="lacks"):
        BridgeServer(object())


def test_a_spring_robot_with_a_delay_is_driven_end_to_end_over_a_socket():
    robot = SpringRobot(delay_s=0.01)
    with BridgeServer(robot, port=0) as server:
        env = gym.make("vcskill/PegInHole2D-v0", robot=server.url)
        assert env.unwrapped.hello["server"] == SpringRobot.name
        obs, info = env.reset(seed=0)
        assert info["start"] == "fresh" and np.all(obs == 0)
        down = np.array([0.0, -1.0, 0.0, 1.0, 1.0, -1.0], dtype=np.float32)  # full-scale push, stiff in x, y
        steps = 0
        while steps < 60:
            t0 = time.perf_counter()
            obs, reward, terminated, truncated, info = env.step(down)
            steps += 1
            assert time.perf_counter() - t0 >= robot.delay_s  # the round trip waits for the controller
            if terminated or truncated:
                break
        assert terminated and info["success"] and info["reward_terms"]["end"] == 1.0, info
        assert steps == 36  # 0.3 mm above the mouth, 1 mm per step, success past 0.98 of 36 mm
        reference, stiffness = robot.commands[-1]
        np.testing.assert_allclose(stiffness, [4000.0, 4000.0, 0.0])
        assert math.isclose(reference[1], 0.3e-3 - 36e-3, abs_tol=1e-12)
        np.testing.assert_allclose(info["wrench"], robot.stiffness * (robot.reference - robot.pose))
        env.close()


def test_the_transport_clips_holds_and_watches_the_spring_robot():
    robot = SpringRobot()
    with BridgeServer(robot, port=0, timeout=0.2) as server:
        raw = Raw(server.address)
        raw.hello()
        raw.request({"type": "reset"})
        reply = raw.request({"type": "step", "action": [5.0, -5.0, 1.0, 1e9, -3.0, 1e9]})
        assert reply["info"]["clipped"] is True
        reference, stiffness = robot.commands[-1]
        task = robot.task
        np.testing.assert_array_equal(stiffness, [task.stiffness_limit[0], 0.0, task.stiffness_limit[2]])
        start = np.array([0.0, task.start_gap_mm * 1e-3, 0.0])
        np.testing.assert_array_equal(reference, start + task.step_limit * [1, -1, 1])  # exact bounds of eq. (3)
        assert not np.array_equal(robot.reference, robot.pose)  # the table stops the tip: the spring pulls
        assert wait_until(lambda: np.array_equal(robot.reference, robot.pose), 1.0) is not None  # watchdog hold
        assert server.holds[-1]["reason"] == "watchdog"
        raw.close()


def test_the_remote_env_on_the_spring_robot_passes_the_gymnasium_checker():
    with BridgeServer(SpringRobot(delay_s=0.0), port=0) as server:
        env = RemotePegInHoleEnv(server.url)
        check_env(env, skip_render_check=True)
        env.close()


def test_a_backend_whose_state_raises_is_still_held():
    robot = SpringRobot()
    calls = []

    def broken_state():
        calls.append(1)
        raise OSError("encoder read timed out")

    robot.state = broken_state
    with BridgeServer(robot, port=0, timeout=0.2) as server:
        raw = Raw(server.address)
        raw.hello()
        raw.request({"type": "reset"})
        raw.request({"type": "step", "action": [1e-3, -1e-3, 0.0, 1000.0, 1000.0, 10.0]})  # the table stops it
        assert wait_until(lambda: server.holds, 1.0) is not None
        hold = server.holds[-1]
        assert hold["reason"] == "watchdog" and hold["ok"] and hold["pose"] is None and calls
        np.testing.assert_array_equal(robot.reference, robot.pose)
        assert raw.request({"type": "reset"})["type"] == "reset"  # and the robot goes on
        raw.close()
