"""A robot backend that is not the simulator: a scripted spring robot with a delay (an
ImpedanceRobot: read state and wrench, command reference and stiffness, hold, move to a start),
turned into episodes by ImpedanceBackend, behind the bridge's transport, driven end to end by
RemotePegInHoleEnv over a real loopback socket (docs/protocol.md, "Connecting your controller")."""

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
from vcskill.bridge.impedance import ImpedanceBackend, ImpedanceRobot
from vcskill.bridge.server import BridgeServer
from vcskill.task import TaskConfig


class SpringRobot:
    """A scripted robot controller (an :class:`ImpedanceRobot`): the peg tip as a point on the
    robot's spring, f = K (x_d − x). It follows the reference except where a wall stops it — the
    table top y = 0 outside the slot, the slot's floor y = −H inside it (|x| within half the
    clearance). Every command takes ``delay_s`` (a controller's cycle)."""

    def __init__(self, task: TaskConfig | None = None, delay_s: float = 0.002):
        self.task = task if task is not None else TaskConfig()
        self.delay_s = delay_s
        self.pose, self.reference = np.zeros(3), np.zeros(3)
        self.stiffness = 0.5 * self.task.stiffness_limit
        self.commands: list[tuple[np.ndarray, np.ndarray]] = []
        """Every (reference, stiffness) commanded, as the controller received it."""

    def read_state(self) -> RobotState:
        wrench = self.stiffness * (self.reference - self.pose)
        return RobotState(self.pose.copy(), self.reference.copy(), self.stiffness.copy(), wrench)

    def command(self, reference, stiffness) -> None:
        self.reference, self.stiffness = np.array(reference, dtype=float), np.array(stiffness, dtype=float)
        self.commands.append((self.reference.copy(), self.stiffness.copy()))
        x, y, w = self.reference
        in_slot = abs(x) <= 0.5 * (self.task.hole_width_mm - self.task.peg_width_mm) * 1e-3
        floor = -self.task.hole_depth if in_slot else 0.0
        time.sleep(self.delay_s)  # the controller's cycle: move, settle
        self.pose = np.array([x, max(y, floor), w])

    def hold(self) -> None:
        self.reference = self.pose.copy()

    def move_to_start(self, pose, stiffness) -> None:
        self.pose, self.reference = np.array(pose, dtype=float), np.array(pose, dtype=float)
        self.stiffness = np.array(stiffness, dtype=float)

    def close(self) -> None:
        pass


def spring_backend(delay_s: float = 0.002) -> tuple[ImpedanceBackend, SpringRobot]:
    robot = SpringRobot(delay_s=delay_s)
    return ImpedanceBackend(robot, robot.task, name="spring-robot (tests)"), robot


def test_the_spring_robot_is_a_backend():
    backend, robot = spring_backend()
    assert isinstance(robot, ImpedanceRobot) and isinstance(backend, RobotBackend)
    with pytest.raises(TypeError, match="lacks"):
        BridgeServer(object())


def test_a_spring_robot_with_a_delay_is_driven_end_to_end_over_a_socket():
    backend, robot = spring_backend(delay_s=0.01)
    with BridgeServer(backend, port=0) as server:
        env = gym.make("vcskill/PegInHole2D-v0", robot=server.url)
        assert env.unwrapped.hello["server"] == "spring-robot (tests)"
        obs, info = env.reset(seed=0, options={"angle_deg": 0.0})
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
    backend, robot = spring_backend()
    with BridgeServer(backend, port=0, timeout=0.2) as server:
        raw = Raw(server.address)
        raw.hello()
        raw.request({"type": "reset", "options": {"angle_deg": 0.0}})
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
    with BridgeServer(spring_backend(delay_s=0.0)[0], port=0) as server:
        env = RemotePegInHoleEnv(server.url)
        check_env(env, skip_render_check=True)
        env.close()


def test_a_backend_whose_state_raises_is_still_held():
    backend, robot = spring_backend()
    calls = []

    def broken_state():
        calls.append(1)
        raise OSError("encoder read timed out")

    backend.state = broken_state  # what the transport reads to record a hold
    with BridgeServer(backend, port=0, timeout=0.2) as server:
        raw = Raw(server.address)
        raw.hello()
        raw.request({"type": "reset", "options": {"angle_deg": 0.0}})
        raw.request({"type": "step", "action": [1e-3, -1e-3, 0.0, 1000.0, 1000.0, 10.0]})  # the table stops it
        assert wait_until(lambda: server.holds, 1.0) is not None
        hold = server.holds[-1]
        assert hold["reason"] == "watchdog" and hold["ok"] and hold["pose"] is None and calls
        np.testing.assert_array_equal(robot.reference, robot.pose)
        assert raw.request({"type": "reset"})["type"] == "reset"  # and the robot goes on
        raw.close()


@pytest.mark.parametrize("mode", ["recover", "continue"])
def test_the_impedance_backend_applies_lppr_on_overload(mode):
    """Pushing down on the table beside the slot (0.3 mm above it): 4 N more per step until |f_y| > 40 N."""
    robot = SpringRobot(delay_s=0.0)
    with BridgeServer(ImpedanceBackend(robot, robot.task, on_overload=mode), port=0) as server:
        env = RemotePegInHoleEnv(server.url, normalized=False, busy_timeout=0)
        env.reset(options={"angle_deg": 0.0})
        env.step(np.array([1e-3, 0.0, 0.0, 4000.0, 4000.0, 100.0]))  # beside the slot, on the table
        push = np.array([0.0, -1e-3, 0.0, 4000.0, 4000.0, 100.0])
        infos = [env.step(push) for _ in range(11)]
        _, _, terminated, _, info = infos[-1]
        assert [i[4]["overload"] for i in infos] == [False] * 10 + [True]
        force = info["wrench"][1]
        assert math.isclose(force, -4000.0 * (11 - 0.3) * 1e-3, rel_tol=1e-9)  # -42.8 N
        if mode == "recover":
            assert terminated and info["reward_terms"]["end"] == -1.0
            _, start = env.reset()
            event = start["lppr_event"]
            assert start["start"] == "recovered" and event["rounds"] == 1 and event["inside_after_one"]
            assert math.isclose(start["wrench"][1], 40.0**2 / force, rel_tol=1e-9)  # (f^Lmt)² / f, eq. (5)–(7)
        else:
            assert not terminated and info["reward_terms"]["end"] == 0.0
            _, _, _, _, info = env.step(np.array([0.0, 0.0, 0.0, 4000.0, 4000.0, 100.0]))
            assert info["lppr_active"] and math.isclose(info["wrench"][1], 40.0**2 / force, rel_tol=1e-9)
        env.close()


@pytest.mark.parametrize("field, value", [("sensor_bias_N", 1.0), ("stiffness_error", 0.1), ("hole_axis_deg", 1.0),
                                          ("randomize", {"friction": (0.1, 0.4)}), ("tare_sensor", True),
                                          ("compliance_center_mm", 20.0)])
def test_a_real_robot_refuses_the_simulated_cell_and_its_sensor_tare(field, value):
    """A real robot's imperfections are real, it zeroes its own sensor, and its pose is the tip's (a
    compliance centre above the tip would misplace ξ and the workspace): the simulator's fields are
    an error naming them, not a silently different task — with the learner's inputs on too (the cell preset's)."""
    from vcskill.bridge.impedance import check_real_robot_task
    from vcskill.task import ConfigError

    check_real_robot_task(TaskConfig())
    check_real_robot_task(TaskConfig(observe_tilt=True, observe_position=True))
    with pytest.raises(ConfigError, match=field):
        check_real_robot_task(TaskConfig(**{field: value}))
    with pytest.raises(ConfigError, match=field):
        ImpedanceBackend(SpringRobot(), TaskConfig(observe_tilt=True, observe_position=True, **{field: value}))


@pytest.mark.parametrize("announced", [True, False], ids=["robot-announces", "learner-asks"])
def test_a_real_robot_carries_the_learners_tilt_and_position(announced):
    """The cell preset's inputs on a real robot: an ImpedanceBackend takes a task with observe_tilt and
    observe_position (or the learner asks for them), sends (8) with info.pose and info.tip_position, and the
    learner's entries 13, 14 are the pose's w / 15° and x / 10 mm (its pose is the tip's)."""
    inputs = {"observe_tilt": True, "observe_position": True}
    robot = SpringRobot(delay_s=0.0)
    backend = ImpedanceBackend(robot, TaskConfig(**inputs) if announced else TaskConfig())
    with BridgeServer(backend, port=0) as server:
        env = RemotePegInHoleEnv(server.url, **({} if announced else {"task": TaskConfig(**inputs)}))
        assert env.observation_space.shape == (15,) and env.task == TaskConfig(**inputs)
        obs, info = env.reset(options={"angle_deg": 2.0})
        seen = []
        for _ in range(6):
            if seen:
                action = np.array([0.3e-3, -0.2e-3, -0.4e-3, 1000.0, 1000.0, 10.0])  # aside, down and turning
                obs, _, terminated, truncated, info = env.step(env.encode_action(action))
                assert not (terminated or truncated)
            seen.append(obs)
            np.testing.assert_array_equal(info["pose"], robot.pose)
            np.testing.assert_array_equal(info["tip_position"], robot.pose[:2])
            assert obs[13] == np.float32(robot.pose[2] / math.radians(15.0))
            assert obs[14] == np.float32(robot.pose[0] / 10e-3)
        assert len({float(o[13]) for o in seen}) >= 5 and len({float(o[14]) for o in seen}) >= 5  # they moved
        env.close()


def test_a_robot_that_does_not_report_the_tip_fails_the_position_input_clearly():
    """A robot server whose info has no tip_position can still serve the tilt input (from info.pose), but a
    learner with the position input gets a ProtocolError naming the missing entry, not a wrong observation."""
    from vcskill.bridge.protocol import ProtocolError

    class NoTip(ImpedanceBackend):
        def _info(self, obs, state):
            return {k: v for k, v in super()._info(obs, state).items() if k != "tip_position"}

    with BridgeServer(NoTip(SpringRobot(delay_s=0.0)), port=0) as server:
        env = RemotePegInHoleEnv(server.url, task=TaskConfig(observe_tilt=True))
        assert env.reset(options={"angle_deg": 1.0})[0][13] == np.float32(math.radians(1.0) / math.radians(15.0))
        env.close()
        env = RemotePegInHoleEnv(server.url, task=TaskConfig(observe_position=True))
        with pytest.raises(ProtocolError, match="tip_position"):
            env.reset()
        env.close()


class WedgedRobot(SpringRobot):
    """A SpringRobot whose peg wedges 3 mm into the slot: deeper than that it does not sink, and it never
    turns, whatever the rotation reference (the walls hold it upright)."""

    def command(self, reference, stiffness) -> None:
        super().command(reference, stiffness)
        self.pose = np.array([self.pose[0], max(self.pose[1], -3e-3), 0.0])


@pytest.mark.parametrize("frees_rotation", [False, True])
def test_the_impedance_backend_runs_the_tasks_stall_escape(frees_rotation):
    """A learner that turns the rotation reference 1° off the wedged peg and stops pushing stalls; after 3
    stalled steps (the turn's included) the robot side pushes in its place: −Δy^Lmt a step at
    ESCAPE_STIFFNESS, the lateral reference kept, and the rotation reference onto the pose when the task
    frees it (as PegInHoleEnv)."""
    from vcskill.safety import ESCAPE_STEPS, ESCAPE_STIFFNESS

    task = TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=frees_rotation)
    robot = WedgedRobot(task, delay_s=0.0)
    with BridgeServer(ImpedanceBackend(robot, task), port=0) as server:
        env = RemotePegInHoleEnv(server.url, normalized=False, busy_timeout=0)
        env.reset(options={"angle_deg": 0.0})
        stiffness = [1000.0, 1000.0, 10.0]
        while robot.pose[1] > -3e-3:  # down into the slot, onto the wedge
            env.step(np.array([0.0, -1e-3, 0.0, *stiffness]))
        infos = [env.step(np.array([0.0, 0.0, math.radians(1.0), *stiffness]))[4]]  # the turn: a stalled step too
        infos += [env.step(np.array([0.0, 0.0, 0.0, *stiffness]))[4] for _ in range(2 + ESCAPE_STEPS)]
        env.close()
    assert [i["stall_escape"] for i in infos] == [False] * 3 + [True] * ESCAPE_STEPS
    pushes = robot.commands[-ESCAPE_STEPS:]
    before = robot.commands[-ESCAPE_STEPS - 1][0]
    for n, (reference, k) in enumerate(pushes, start=1):
        assert reference[0] == before[0] and reference[1] == pytest.approx(before[1] - n * task.step_limit[1])
        assert reference[2] == (0.0 if frees_rotation else pytest.approx(math.radians(1.0)))
        np.testing.assert_array_equal(k, ESCAPE_STIFFNESS)
