"""The robot bridge over real loopback sockets: fidelity, robustness, watchdog, access control."""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import socket
import threading
import time

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tests.conftest import serve_sim_process

import vcskill  # noqa: F401  (registers the env)
from vcskill.agents.config import TrainConfig
from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.bridge.protocol import (
    ERRORS,
    MAX_MESSAGE_BYTES,
    ConnectionClosed,
    LineReader,
    ProtocolError,
    RemoteError,
    RemoteValueError,
    RobotAuthError,
    RobotBusyError,
    RobotConnectionError,
    RobotTimeoutError,
    decode,
    encode,
    is_loopback,
    parse_robot_url,
)
from vcskill.bridge.server import SimServer
from vcskill.cli import serve_sim as commands
from vcskill.env import PegInHoleEnv
from vcskill.task import ConfigError, TaskConfig, denormalize_action

TOKEN = "correct-horse-battery-staple"


# --- helpers ------------------------------------------------------------------------------
class Raw:
    """A bare protocol client: bytes in, parsed reply lines out (None = connection closed)."""

    def __init__(self, address, timeout: float = 5.0):
        self.sock = socket.create_connection(address, timeout=timeout)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.reader = LineReader(self.sock, 1 << 22)
        self.timeout = timeout

    def send(self, data: bytes) -> bool:
        try:
            self.sock.sendall(data)
            return True
        except OSError:
            return False

    def read(self):
        try:
            line = self.reader.read_line(time.monotonic() + self.timeout)
        except (ConnectionClosed, ConnectionResetError, BrokenPipeError):
            return None
        return json.loads(line)

    def request(self, message: dict):
        return self.read() if self.send(encode(message)) else None

    def hello(self, token=None):
        message = {"type": "hello", "version": 1, "id": 0}
        if token is not None:
            message["token"] = token
        reply = self.request(message)
        assert reply is not None and reply["type"] == "hello", reply
        return reply

    def close(self):
        self.sock.close()


def wait_until(predicate, timeout: float, period: float = 0.005) -> float | None:
    """Seconds until ``predicate()`` became true, or None after ``timeout``."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return time.monotonic() - t0
        time.sleep(period)
    return None


@pytest.fixture
def server():
    with SimServer(port=0) as s:
        yield s


def push_into_contact(env, steps: int = 10):
    """Step a remote env (physical or normalized) down toward a tilted start until the spring pulls."""
    info = {}
    for _ in range(steps):
        action = env.encode_action(np.array([0.0, -1e-3, 0.0, 1000.0, 2000.0, 5.0]))
        _, _, terminated, truncated, info = env.step(action)
        assert not (terminated or truncated), info
        if np.max(np.abs(info["wrench"][:2])) > 1.0:
            return info
    raise AssertionError(f"no contact force after {steps} steps: {info.get('wrench')}")


# --- fidelity -----------------------------------------------------------------------------
def _policy_actions(n: int, seed: int) -> list[np.ndarray]:
    """Normalized actions: random (some out of range: clipping) and stiff downward pushes (overloads)."""
    rng = np.random.default_rng(seed)
    actions = []
    for i in range(n):
        if (i // 15) % 2 == 0:
            actions.append(np.array([0.0, -1.0, 0.0, 1.0, 1.0, 1.0]) + rng.normal(0, 0.05, 6))
        else:
            actions.append(rng.uniform(-1.3, 1.3, 6))
    return [a.astype(np.float32) for a in actions]


@pytest.mark.parametrize("normalized,on_overload", [(True, "recover"), (False, "continue")])
def test_same_seed_identical_in_process_and_through_the_bridge(normalized, on_overload):
    task = TaskConfig(max_steps=30)
    with SimServer(port=0, task=task, on_overload=on_overload) as server:
        remote = gym.make("vcskill/PegInHole2D-v0", robot=server.url, normalized=normalized)
        local = PegInHoleEnv(task, normalized=normalized, on_overload=on_overload)
        assert remote.action_space == local.action_space
        assert remote.observation_space == local.observation_space
        r_obs, r_info = remote.reset(seed=11)
        l_obs, l_info = local.reset(seed=11)
        np.testing.assert_array_equal(r_obs, l_obs)
        counts = {"episodes": 1, "overload": 0, "clipped": 0, "recovered": 0, "lppr": 0}
        for action in _policy_actions(200, seed=5):
            if not normalized:
                action = (denormalize_action(np.clip(action, -1, 1), task) * 1.2).astype(np.float32)
            r = remote.step(action)
            l_ = local.step(action)
            assert r[0].dtype == l_[0].dtype == np.float32
            np.testing.assert_array_equal(r[0], l_[0])
            assert r[1] == l_[1] and r[2] == l_[2] and r[3] == l_[3]
            for key in ("success", "overload", "out_of_workspace", "lppr_active", "clipped", "sim_error",
                        "depth_mm", "reward_terms"):
                assert r[4][key] == l_[4][key], key
            for key in ("pose", "reference", "stiffness", "wrench", "peak_wrench"):
                np.testing.assert_array_equal(r[4][key], l_[4][key])
            counts["overload"] += l_[4]["overload"]
            counts["clipped"] += l_[4]["clipped"]
            counts["lppr"] += l_[4]["lppr_active"]
            if r[2] or r[3]:
                r_obs, r_info = remote.reset()
                l_obs, l_info = local.reset()
                np.testing.assert_array_equal(r_obs, l_obs)
                assert r_info["start"] == l_info["start"]
                counts["episodes"] += 1
                counts["recovered"] += l_info["start"] == "recovered"
        remote.close()
    # the sequence exercised the paths that matter
    assert counts["episodes"] >= 4 and counts["overload"] >= 2 and counts["clipped"] >= 20, counts
    if on_overload == "recover":
        assert counts["recovered"] >= 1, counts
    else:
        assert counts["lppr"] >= 1, counts


CELL_INPUTS = {"observe_tilt": True, "observe_position": True}  # the cell preset's learner inputs


@pytest.mark.parametrize("case", ["planar", "planar-off-centre", "spatial"])
def test_the_learner_inputs_are_identical_in_process_and_through_the_bridge(case):
    """The measured tilt and lateral tip position (observe_tilt, observe_position: the cell preset's inputs)
    are the learner's: the robot sends (8) and ``info.pose``, ``info.tip_position``; the client appends them
    with the local env's function. Same seed and actions give the same floats, bit for bit, through resets,
    overloads and LPPR recoveries. "planar": the learner asks for the inputs of a robot that does not announce
    them; "planar-off-centre": the robot announces them (a compliance centre 20 mm above the tip, where the
    tip is not the pose's x) and the learner passes no task, physical units; "spatial": the two tilt entries."""
    spatial = case == "spatial"
    if spatial:
        robot_task = TaskConfig(dofs="spatial", max_steps=8)
        learner_task, kwargs = robot_task.replace(observe_tilt=True), {"task": robot_task.replace(observe_tilt=True)}
    elif case == "planar":
        robot_task = TaskConfig(max_steps=30)
        learner_task, kwargs = robot_task.replace(**CELL_INPUTS), {"task": robot_task.replace(**CELL_INPUTS)}
    else:
        robot_task = learner_task = TaskConfig(max_steps=30, compliance_center_mm=20.0, **CELL_INPUTS)
        kwargs = {"normalized": False}
    normalized = kwargs.get("normalized", True)
    n_steps = 20 if spatial else 200
    with SimServer(port=0, task=robot_task) as server:
        remote = RemotePegInHoleEnv(server.url, **kwargs)
        local = PegInHoleEnv(learner_task, normalized=normalized)
        assert remote.task == learner_task and remote.observation_space == local.observation_space
        assert remote.observation_space.shape == (learner_task.state_dim + 2,)  # 13 + 2 planar, 25 + 2 spatial
        r_obs, _ = remote.reset(seed=11)
        l_obs, l_info = local.reset(seed=11)
        counts = {"episodes": 1, "overload": 0, "recovered": 0, "off_centre": 0}
        rng, actions = np.random.default_rng(3), _policy_actions(n_steps, seed=5)
        for i in range(n_steps + 1):
            np.testing.assert_array_equal(r_obs, l_obs)
            assert r_obs.dtype == np.float32
            # what the appended entries are: forward kinematics of the robot's pose, as the local robot has it
            pose, tip = local.robot.pose, local.robot.tip_position
            n = learner_task.state_dim
            if spatial:
                from vcskill.sim.robot3d import tilt_vector

                np.testing.assert_array_equal(r_obs[n:], (tilt_vector(pose[3:]) / learner_task.tilt_scale)
                                              .astype(np.float32))
            else:
                scale = (learner_task.tilt_scale, learner_task.position_scale) if normalized else (1.0, 1.0)
                assert r_obs[n] == np.float32(pose[2] / scale[0]) and r_obs[n + 1] == np.float32(tip[0] / scale[1])
                counts["off_centre"] += bool(abs(tip[0] - pose[0]) > 1e-6)
            if i == n_steps:
                break
            if spatial:
                action = rng.uniform(-1, 1, 12).astype(np.float32)
            else:
                action = actions[i]
                if not normalized:
                    action = (denormalize_action(np.clip(action, -1, 1), learner_task) * 1.2).astype(np.float32)
            r, l_ = remote.step(action), local.step(action)
            assert r[1] == l_[1] and r[2] == l_[2] and r[3] == l_[3]
            np.testing.assert_array_equal(r[4]["tip_position"], l_[4]["tip_position"])
            r_obs, l_obs = r[0], l_[0]
            counts["overload"] += l_[4]["overload"]
            if r[2] or r[3]:
                (r_obs, _), (l_obs, l_info) = remote.reset(), local.reset()
                counts["episodes"] += 1
                counts["recovered"] += l_info["start"] == "recovered"
        remote.close()
    if not spatial:  # the sequence went through the paths that matter
        assert counts["episodes"] >= 4 and counts["overload"] >= 2 and counts["recovered"] >= 1, counts
    if case == "planar-off-centre":  # there the tip is not the pose's x: the wire's tip_position is needed
        assert counts["off_centre"] >= 50, counts


def test_the_learners_inputs_need_a_robot_that_can_give_them():
    """The lateral position is planar only: a learner asking for it refuses a six-DOF robot, and keeps no slot."""
    with SimServer(port=0, task=TaskConfig(dofs="spatial")) as server:
        with pytest.raises(ValueError, match="observe_position"):
            RemotePegInHoleEnv(server.url, task=TaskConfig(observe_position=True))
        assert wait_until(lambda: not server.has_learner, 2.0) is not None


@pytest.mark.filterwarnings("ignore:.*Box observation space:UserWarning")
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning")
def test_remote_env_passes_the_gymnasium_checker(server):
    from gymnasium.utils.env_checker import check_env

    env = RemotePegInHoleEnv(server.url)
    check_env(env, skip_render_check=True)
    env.close()


# --- robustness: fuzzing ------------------------------------------------------------------
VALID_TYPES = ("hello", "reset", "step", "ping", "bye")
GOOD_STEP = {"type": "step", "action": [0.0, -0.001, 0.0, 1000.0, 2000.0, 5.0], "id": 3}
SPECIAL_FLOATS = [math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324, 1e-300]


def _finite(value) -> bool:
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _dump(value) -> bytes:
    return json.dumps(value, allow_nan=True).encode() + b"\n"  # NaN/Infinity tokens on purpose


def _rand_text(rng: random.Random, blob: bytes, max_len: int = 12) -> str:
    """Unicode from the hypothesis blob plus random code points (lone surrogates included)."""
    text = blob[: rng.randrange(0, max_len + 1)].decode("utf-8", errors="replace")
    extra = "".join(chr(rng.choice([rng.randrange(32, 127), rng.randrange(0, 0x110000)]))
                    for _ in range(rng.randrange(0, 4)))
    return text + extra


def _rand_scalar(rng: random.Random, blob: bytes):
    return rng.choice([
        lambda: None, lambda: rng.random() < 0.5, lambda: rng.randrange(-(2**70), 2**70),
        lambda: 10 ** rng.randrange(300, 1500), lambda: rng.choice(SPECIAL_FLOATS),
        lambda: rng.uniform(-1e9, 1e9), lambda: _rand_text(rng, blob),
    ])()


def _rand_json(rng: random.Random, blob: bytes, depth: int = 0):
    roll = rng.random()
    if depth >= 3 or roll < 0.55:
        return _rand_scalar(rng, blob)
    if roll < 0.8:
        return [_rand_json(rng, blob, depth + 1) for _ in range(rng.randrange(0, 5))]
    return {_rand_text(rng, blob, 6): _rand_json(rng, blob, depth + 1) for _ in range(rng.randrange(0, 5))}


def _not_a_number(rng: random.Random, blob: bytes):
    return rng.choice([None, True, False, _rand_text(rng, blob, 6), [1], {"a": 1}, [], {}])


def _bad_action(rng: random.Random, blob: bytes):
    kind = rng.choice(["length", "type", "nonfinite", "overflow", "bigint", "notalist"])
    if kind == "length":
        return [rng.uniform(-1, 1) for _ in range(rng.choice([0, 1, 2, 3, 4, 5, 7, 8, 13]))]
    if kind == "notalist":
        return rng.choice([_not_a_number(rng, blob), rng.uniform(-1, 1), {"action": [0] * 6}])
    action = [rng.uniform(-1e4, 1e4) for _ in range(6)]
    action[rng.randrange(6)] = {"type": lambda: _not_a_number(rng, blob),
                                "nonfinite": lambda: rng.choice(SPECIAL_FLOATS[:3]),
                                "overflow": lambda: "__1e999__",
                                "bigint": lambda: 10 ** rng.randrange(309, 2000)}[kind]()
    return action


def _bad_reset(rng: random.Random, blob: bytes) -> dict:
    which = rng.choice(["seed", "options", "option_value", "option_key"])
    if which == "seed":
        return {"type": "reset", "seed": rng.choice([-1, -(2**40), 2**64, 2**80, 1.5, 0.0, True, "7", [1], {}])}
    if which == "options":
        return {"type": "reset", "options": rng.choice([[], [1], "x", 3, 1.5, True])}
    if which == "option_value":
        key = rng.choice(["angle_deg", "offset_mm", "fresh"])
        bad = rng.choice(["1", [1], {}, math.nan, math.inf]) if key != "fresh" else rng.choice([1, 0, "yes", None, []])
        return {"type": "reset", "options": {key: bad}}
    key = _rand_text(rng, blob, 8)
    return {"type": "reset", "options": {(key if key not in ("angle_deg", "offset_mm", "fresh") else key + "!"): 1.0}}


FUZZ_KINDS = ("binary", "nonobject", "badtype", "badhello", "badstep", "badreset", "badid", "prefix", "oversized",
              "eof_truncated", "empty", "duplicate", "out_of_order")


def build_malformed(mode: str, kind: str, seed: int, blob: bytes) -> tuple[bytes, bool]:
    """One line the server must refuse, with the connection in ``mode``: (bytes, half-close after it?).

    Hypothesis draws (kind, seed, blob); the structure below is derived from them (drawing it
    element by element through hypothesis costs ~3 ms a message, too slow for 10 000).
    """
    rng = random.Random(seed)
    if kind == "out_of_order" and mode == "episode":
        kind = "badstep"  # in an episode a well-formed step is no longer out of order
    if kind == "binary":
        return (blob + rng.randbytes(rng.randrange(0, 200))).replace(b"\n", b"") + b"\n", False
    if kind == "nonobject":
        value = _rand_json(rng, blob)
        return _dump(value if not isinstance(value, dict) else [value]), False
    if kind == "badtype":
        message = _rand_json(rng, blob, depth=2) if rng.random() < 0.3 else {}
        message = message if isinstance(message, dict) else {}
        message.pop("type", None)
        if rng.random() < 0.8:
            kind_value = _rand_json(rng, blob)
            message["type"] = kind_value if kind_value not in VALID_TYPES else kind_value + "?"
        return _dump(message), False
    if kind == "badhello":
        if rng.random() < 0.5:
            version = _rand_json(rng, blob)
            version = version if (version != 1 or isinstance(version, bool)) else 2
            return _dump({"type": "hello", "version": version, "token": TOKEN}), False
        token = rng.choice([_rand_text(rng, blob, 40), _not_a_number(rng, blob)])
        session = rng.choice([None, _rand_text(rng, blob, 70), 5])
        return _dump({"type": "hello", "version": 1, "token": token, "session": session}), False
    if kind == "badstep":
        line = _dump({"type": "step", "action": _bad_action(rng, blob), "id": rng.randrange(100)})
        return line.replace(b'"__1e999__"', b"1e999"), False
    if kind == "badreset":
        return _dump(_bad_reset(rng, blob)), False
    if kind == "badid":
        bad_id = rng.choice([1.5, True, [1], {}, "x" * rng.randrange(65, 90), 2**63 + rng.randrange(1000)])
        return _dump({"type": "ping", "id": bad_id}), False
    if kind == "prefix":
        full = encode(GOOD_STEP).rstrip(b"\n")
        return full[: rng.randrange(len(full))] + b"\n", False
    if kind == "oversized":
        return b'{"type":"ping","pad":"' + b"x" * rng.randrange(MAX_MESSAGE_BYTES, MAX_MESSAGE_BYTES + 5000), False
    if kind == "eof_truncated":
        full = encode({"type": "ping", "id": 1})
        return full[: rng.randrange(1, len(full) - 1)], True
    if kind == "empty":
        return rng.choice([b"\n", b"\r\n", b"   \n", b"\t\n"]), False
    if kind == "duplicate":
        return b'{"type":"ping","type":"step","action":[0,0,0,0,0,0]}\n', False
    # out of order: well-formed requests in a state that does not allow them
    if mode == "fresh":
        message = rng.choice([GOOD_STEP, {"type": "reset", "seed": 1}, {"type": "ping"}, {"type": "reset"}])
    else:  # greeted, no episode
        message = rng.choice([GOOD_STEP, {"type": "hello", "version": 1, "token": TOKEN}])
    return encode(message), False


MODES = ("fresh", "greeted", "episode")
recipes = st.tuples(st.sampled_from(FUZZ_KINDS), st.integers(0, 2**32 - 1), st.binary(max_size=64))
batches = st.tuples(st.sampled_from(MODES), st.lists(recipes, min_size=100, max_size=100))



def test_fuzz_10000_malformed_messages_get_typed_errors_and_the_server_survives():
    # the fuzzer overruns the budget before hello from loopback on purpose: it must not be refused on arrival
    server = SimServer(port=0, token=TOKEN, message_timeout=2.0, max_failed_per_s=10**6).start()
    stats = {"messages": 0, "errors": 0, "closed": 0}
    codes: set[str] = set()

    def connect(mode: str) -> Raw:
        for _ in range(200):  # the previous learner's slot is freed before its socket closes; be safe anyway
            raw = Raw(server.address)
            if mode == "fresh":
                return raw
            reply = raw.request({"type": "hello", "version": 1, "token": TOKEN})
            if reply and reply["type"] == "hello":
                if mode == "episode":
                    assert raw.request({"type": "reset", "seed": 0})["type"] == "reset"
                return raw
            raw.close()
            time.sleep(0.01)
        raise AssertionError("could not become the learner again")

    @settings(max_examples=100, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.large_base_example])
    @given(batches)
    def run(batch):
        mode, lines = batch
        raw = connect(mode)
        try:
            for recipe in lines:
                line, eof_after = build_malformed(mode, *recipe)
                stats["messages"] += 1
                sent = raw.send(line)
                if eof_after:
                    raw.sock.shutdown(socket.SHUT_WR)
                reply = raw.read() if sent else None
                if reply is None:
                    stats["closed"] += 1
                else:
                    assert reply["type"] == "error", (line[:200], reply)
                    assert reply["code"] in ERRORS and reply["fatal"] == ERRORS[reply["code"]][0], reply
                    assert isinstance(reply["message"], str) and reply["message"]
                    codes.add(reply["code"])
                    stats["errors"] += 1
                    if reply["fatal"]:
                        assert raw.read() is None  # and then the server closes
                        stats["closed"] += 1
                if reply is None or reply["fatal"] or eof_after:
                    raw.close()
                    raw = connect(mode)
        finally:
            raw.close()
            wait_until(lambda: not server.has_learner, 2.0)

    try:
        run()
        assert stats["messages"] >= 10_000, stats
        assert "robot_error" not in codes and "robot_error" not in server.error_counts, server.error_counts
        assert {"bad_json", "bad_request", "too_large", "handshake_required", "no_episode", "bad_action",
                "bad_options", "unauthorized", "version_mismatch"} <= codes, codes
        # the server is still up and serves the next client, end to end
        env = RemotePegInHoleEnv(server.url, token=TOKEN)
        obs, _ = env.reset(seed=0)
        obs, reward, *_ = env.step(np.zeros(6, dtype=np.float32))
        assert obs.shape == (13,) and math.isfinite(reward)
        env.close()
    finally:
        server.shutdown()


def test_nonfinite_and_out_of_range_actions_never_reach_the_simulator_unclipped():
    server = SimServer(port=0).start()
    task = server.env.task
    seen: list[np.ndarray] = []
    original_step = server.env.step

    def spy(action):
        seen.append(np.array(action, dtype=float))
        return original_step(action)

    server.env.step = spy
    raw = Raw(server.address)
    raw.hello()
    assert raw.request({"type": "reset", "seed": 0})["type"] == "reset"
    state = {"steps": 0}

    @settings(max_examples=300, deadline=None, derandomize=True, database=None)
    @given(st.lists(st.one_of(st.floats(), st.floats(-1e6, 1e6), st.integers(-(10**400), 10**400)),
                    min_size=6, max_size=6))
    def run(action):
        line = _dump({"type": "step", "action": action})
        reply = raw.read() if raw.send(line) else None
        finite_action = all(_finite(v) for v in action)
        if not finite_action:
            assert reply["type"] == "error" and reply["code"] in ("bad_json", "bad_action"), reply
            return
        if reply["type"] == "error":
            # no episode: the last one ended, or the watchdog held the robot between two examples (a
            # slow moment of the machine); a learner resets, so does this one
            assert reply["code"] == "no_episode", reply
            assert raw.request({"type": "reset"})["type"] == "reset"
            return
        else:
            state["steps"] += 1
            physical = np.array(action, dtype=float)
            expect_clipped = bool(np.any(physical < task.action_low) or np.any(physical > task.action_high))
            assert reply["info"]["clipped"] == expect_clipped
            if not (reply["terminated"] or reply["truncated"]):
                return
        assert raw.request({"type": "reset"})["type"] == "reset"

    try:
        run()
        # the client refuses non-finite actions before anything is sent
        raw.close()
        assert wait_until(lambda: not server.has_learner, 2.0) is not None
        env = RemotePegInHoleEnv(server.url, normalized=False)
        env.reset(seed=1)
        count = len(seen)
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(ValueError, match="k_x"):
                env.step(np.array([0, 0, 0, bad, 0, 0]))
        assert len(seen) == count
        env.close()
    finally:
        server.shutdown()
    assert state["steps"] >= 50
    assert seen, "no step reached the simulator"
    for action in seen:
        assert np.all(np.isfinite(action))
        assert np.all(action >= task.action_low) and np.all(action <= task.action_high), action


@pytest.mark.parametrize("case", ["malformed_json", "nan_token", "inf_token", "overflow", "duplicate_key", "not_utf8"])
def test_strict_decoding(case):
    line = {
        "malformed_json": b'{"type": "step", ',
        "nan_token": b'{"type":"step","action":[NaN,0,0,0,0,0]}',
        "inf_token": b'{"type":"step","action":[-Infinity,0,0,0,0,0]}',
        "overflow": b'{"type":"step","action":[1e999,0,0,0,0,0]}',
        "duplicate_key": b'{"type":"ping","type":"step"}',
        "not_utf8": b'{"type":"\xff"}',
    }[case]
    with pytest.raises(ProtocolError) as info:
        decode(line)
    assert info.value.code == "bad_json"
    assert decode(b' {"type":"ping","x":[1.5e-300, -0.0]} \r') == {"type": "ping", "x": [1.5e-300, -0.0]}
    with pytest.raises(ValueError):
        encode({"x": math.nan})


def test_floats_round_trip_exactly():
    values = np.random.default_rng(0).normal(0, 1e-3, 1000).tolist() + [5e-324, 1.7976931348623157e308, -0.0]
    assert decode(encode({"v": values}).rstrip(b"\n"))["v"] == values


def test_size_limit_is_exact_and_each_line_gets_one_reply_in_order(server):
    raw = Raw(server.address)
    raw.hello()
    base = b'{"type":"ping","id":1,"pad":""}\n'
    fits = base.replace(b'"pad":""', b'"pad":"' + b"x" * (MAX_MESSAGE_BYTES - len(base)) + b'"')
    assert len(fits) == MAX_MESSAGE_BYTES
    raw.send(fits + b'{"type":"ping","id":2}\n{"id":3}\n' + b'{"type":"ping","id":4}\n')  # pipelined
    replies = [raw.read() for _ in range(4)]
    assert [r["type"] for r in replies] == ["pong", "pong", "error", "pong"]
    assert [r["id"] for r in replies] == [1, 2, 3, 4]
    assert replies[2]["code"] == "bad_request"
    too_big = fits.replace(b'"pad":"', b'"pad":"x')
    raw.send(too_big)
    reply = raw.read()
    assert reply["code"] == "too_large" and reply["fatal"]
    assert raw.read() is None
    raw.close()


def test_stalled_partial_message_and_silent_connection_time_out():
    with SimServer(port=0, message_timeout=0.3, handshake_timeout=0.3) as server:
        silent = Raw(server.address)
        partial = Raw(server.address)
        partial.send(b'{"type":"hel')
        for raw in (silent, partial):
            reply = raw.read()
            assert reply["code"] == "timeout" and reply["fatal"] and reply["id"] is None
            assert raw.read() is None
            raw.close()


# --- watchdog -----------------------------------------------------------------------------
def _reference_equals_pose(server) -> bool:
    with server._lock:
        return np.array_equal(server.env.robot.reference, server.env.robot.pose)


def test_watchdog_holds_a_stalled_learner_within_the_timeout():
    timeout = 0.3
    with SimServer(port=0, timeout=timeout) as server:
        env = RemotePegInHoleEnv(server.url, normalized=False)
        env.reset(options={"angle_deg": 3.0, "offset_mm": 0.3})
        # negative control: a learner that keeps stepping (slower than real time) is never held
        for _ in range(6):
            time.sleep(timeout / 3)
            env.step(np.array([0.0, 0.0, 0.0, 1000.0, 2000.0, 5.0]))
        assert server.holds == []
        push_into_contact(env)
        robot = server.env.robot
        assert np.max(np.abs(robot.reference - robot.pose)) > 1e-5  # the spring pulls: reference ≠ pose
        t_stall = time.monotonic()
        held_after = wait_until(lambda: server.holds, timeout + 1.0)
        assert held_after is not None, "the watchdog never held the robot"
        elapsed = server.holds[0]["time"] - t_stall
        assert timeout * 0.95 <= elapsed <= timeout + 0.15, elapsed  # at the deadline; margin: thread scheduling
        assert server.holds[0]["reason"] == "watchdog"
        assert _reference_equals_pose(server)  # x_d ← x
        np.testing.assert_array_equal(robot.sensed_wrench(), 0.0)
        with pytest.raises(RemoteError, match="watchdog") as info:
            env.step(np.zeros(6))
        assert info.value.code == "no_episode"
        _, info_reset = env.reset()
        assert info_reset["start"] == "fresh"
        env.step(np.array([0.0, -5e-4, 0.0, 1000.0, 2000.0, 5.0]))
        env.close()


def test_learner_disconnecting_mid_episode_is_held_at_once():
    timeout = 1.0
    with SimServer(port=0, timeout=timeout) as server:
        raw = Raw(server.address)
        raw.hello()
        assert raw.request({"type": "reset", "options": {"angle_deg": 3.0, "offset_mm": 0.3}})["type"] == "reset"
        for _ in range(10):
            reply = raw.request({"type": "step", "action": [0.0, -1e-3, 0.0, 1000.0, 2000.0, 5.0]})
            if max(abs(f) for f in reply["info"]["wrench"][:2]) > 1.0:
                break
        assert not _reference_equals_pose(server)
        t0 = time.monotonic()
        raw.sock.close()  # abrupt: no bye
        assert wait_until(lambda: server.holds, timeout) is not None
        assert server.holds[0]["time"] - t0 < timeout
        assert server.holds[0]["reason"] == "disconnect"
        assert _reference_equals_pose(server)
        # the slot is free: the next learner is served
        env = RemotePegInHoleEnv(server.url)
        env.reset(seed=0)
        env.close()


# --- access ---------------------------------------------------------------------------------
def test_second_learner_is_refused_while_one_is_active(server):
    first = RemotePegInHoleEnv(server.url)
    first.reset(seed=0)
    t0 = time.monotonic()
    with pytest.raises(RobotBusyError, match="another learner"):
        RemotePegInHoleEnv(server.url, busy_timeout=0)
    assert time.monotonic() - t0 < 2.0  # refused after the 0.5 s busy grace, not retried (busy_timeout=0)
    raw = Raw(server.address)
    reply = raw.request({"type": "hello", "version": 1})
    assert reply["code"] == "busy" and reply["fatal"]
    assert raw.read() is None
    raw.close()
    first.step(first.action_space.sample() * 0)  # the first learner is undisturbed
    first.close()
    second = RemotePegInHoleEnv(server.url)
    second.reset(seed=0)
    second.close()


def test_token_is_required_and_checked():
    with SimServer(port=0, token=TOKEN) as server:
        for token in (None, "wrong", TOKEN + "x", "ünïcödé"):
            with pytest.raises(RobotAuthError, match="token"):
                RemotePegInHoleEnv(server.url, token=token, connect_timeout=1.0)
        raw = Raw(server.address)
        reply = raw.request({"type": "hello", "version": 1, "token": "nope"})
        assert reply["code"] == "unauthorized" and reply["fatal"]
        assert raw.read() is None
        env = gym.make("vcskill/PegInHole2D-v0", robot=server.url, token=TOKEN, timeout=5.0)
        env.reset(seed=0)
        env.close()
        os.environ["VCSKILL_ROBOT_TOKEN"] = TOKEN
        try:
            env = RemotePegInHoleEnv(server.url)
            env.close()
        finally:
            del os.environ["VCSKILL_ROBOT_TOKEN"]


def test_non_loopback_binding_requires_a_token():
    with pytest.raises(ValueError, match="without a token"):
        SimServer(host="0.0.0.0", port=0)
    SimServer(host="0.0.0.0", port=0, token=TOKEN).shutdown()  # allowed with a token (not started)
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    env_token = os.environ.pop("VCSKILL_ROBOT_TOKEN", None)
    try:
        with pytest.raises(ValueError, match="--token"):
            commands.run(parser.parse_args(["--host", "0.0.0.0", "--port", "0"]))
    finally:
        if env_token is not None:
            os.environ["VCSKILL_ROBOT_TOKEN"] = env_token
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("") and not is_loopback("192.168.1.10")


def test_serve_sim_runs_the_stall_escape_its_task_or_flag_says(tmp_path):
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    served = lambda *argv: commands.served_task(parser.parse_args(list(argv))).stall_escape_after  # noqa: E731
    cell, escaping = tmp_path / "cell.toml", tmp_path / "escaping.toml"
    cell.write_text("friction = 0.6\n")
    escaping.write_text("[task]\nstall_escape_after = 4\n")
    assert served() == served("--task", str(cell)) == TrainConfig.from_preset("default").task.stall_escape_after == 0
    assert served("--task", str(escaping)) == 4 and served("--task", str(escaping), "--stall-escape-after", "0") == 0
    assert served("--stall-escape-after", "3") == TrainConfig.from_preset("cell").task.stall_escape_after == 3
    square, round_peg = ("--env", "vcskill/PegInHole3D-v0"), ("--env", "vcskill/RoundPegInHole3D-v0")
    assert served(*square) == 3 and served(*round_peg) == 0  # the square cell's escape (registration.ENV_IDS)
    assert served(*square, "--task", str(cell)) == 0 and served(*square, "--stall-escape-after", "0") == 0
    with pytest.raises(ConfigError, match="stall_escape_after"):
        served("--stall-escape-after", "-1")


def test_version_mismatch_is_refused(server):
    raw = Raw(server.address)
    reply = raw.request({"type": "hello", "version": 2})
    assert reply["code"] == "version_mismatch" and reply["fatal"] and "version 1" in reply["message"]
    raw.close()


def test_session_takeover_after_a_half_open_connection(server):
    old = Raw(server.address)
    session = old.hello()["session"]
    stranger = Raw(server.address)
    assert stranger.request({"type": "hello", "version": 1, "session": "0" * 32})["code"] == "busy"
    new = Raw(server.address)
    reply = new.request({"type": "hello", "version": 1, "session": session})
    assert reply["type"] == "hello" and reply["session"] != session  # every hello issues a new session
    kicked = old.read()  # the stale connection is told why, then closed by the server
    assert kicked["code"] == "busy" and kicked["fatal"] and kicked["id"] is None and "taken over" in kicked["message"]
    assert old.read() is None
    assert new.request({"type": "ping"})["type"] == "pong"
    for raw in (old, stranger, new):
        raw.close()


# --- client behaviour ---------------------------------------------------------------------
def test_client_connects_with_back_off_when_the_server_comes_up_late():
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    holder = {}

    def start_late():
        time.sleep(0.4)
        holder["server"] = SimServer(port=port).start()

    thread = threading.Thread(target=start_late)
    thread.start()
    try:
        env = RemotePegInHoleEnv(f"tcp://127.0.0.1:{port}", connect_timeout=10.0)
        env.reset(seed=0)
        env.close()
    finally:
        thread.join()
        holder["server"].shutdown()
    with pytest.raises(RobotConnectionError, match="serve-sim"):
        RemotePegInHoleEnv(f"tcp://127.0.0.1:{port}", connect_timeout=0.3)


def test_client_timeout_and_lost_connection_mid_episode(server):
    env = RemotePegInHoleEnv(server.url, timeout=0.3)
    env.reset(seed=0)
    original = server.env.step

    def slow(action):
        time.sleep(0.6)
        return original(action)

    server.env.step = slow
    with pytest.raises(RobotTimeoutError, match="did not answer 'step'"):
        env.step(np.zeros(6))
    server.env.step = original
    with pytest.raises(RobotConnectionError, match="lost during the episode"):
        env.step(np.zeros(6))
    assert wait_until(lambda: not server.has_learner, 2.0) is not None
    obs, _ = env.reset(seed=0)  # reconnects
    env.step(np.zeros(6))
    # the server drops the connection between episodes: reset reconnects transparently
    with server._lock:
        learner = server._learner
    learner.sock.shutdown(socket.SHUT_RDWR)
    assert wait_until(lambda: not server.has_learner, 2.0) is not None
    env.reset(seed=0)
    env.close()


def test_client_argument_errors(server):
    for url in ("127.0.0.1:5555", "http://127.0.0.1:5555", "tcp://127.0.0.1", "tcp://h:1/x", "tcp://h:1?token=a"):
        with pytest.raises(ValueError):
            parse_robot_url(url)
    assert parse_robot_url("tcp://[::1]:7000") == ("::1", 7000)
    with pytest.raises(ValueError, match="max_steps"):
        RemotePegInHoleEnv(server.url, task=TaskConfig(max_steps=7))
    assert not server.has_learner  # a refused construction does not keep the robot's learner slot
    env = RemotePegInHoleEnv(server.url, task=TaskConfig(observe_tilt=True))  # the learner's own input
    assert env.observation_space.shape == (14,) and env.task.observe_tilt and not server.env.task.observe_tilt
    assert env.reset(seed=0)[0].shape == (14,)
    env.close()
    assert wait_until(lambda: not server.has_learner, 2.0) is not None
    with pytest.raises(ValueError, match="continue"):
        RemotePegInHoleEnv(server.url, on_overload="continue")
    assert not server.has_learner
    env = RemotePegInHoleEnv(server.url, task=TaskConfig(), on_overload="recover")
    with pytest.raises(RemoteValueError, match="angle_deg"):
        env.reset(options={"angle_deg": 45.0})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(5))
    env.close()


def test_serve_sim_command_end_to_end():
    with serve_sim_process() as (proc, url):
        env = gym.make("vcskill/PegInHole2D-v0", robot=url)
        env.reset(seed=0)
        env.step(np.zeros(6, dtype=np.float32))
        env.close()
        proc.send_signal(2)  # SIGINT: clean shutdown
        assert proc.wait(timeout=10) == 0


def test_vcskill_train_runs_end_to_end_through_the_bridge(tmp_path):
    """`vcskill train --robot` learns over a real socket; the remote run's log equals an in-process run's."""
    import csv

    from vcskill.cli import main

    with SimServer(port=0) as server:
        url = f"tcp://{server.address[0]}:{server.address[1]}"
        args = ["train", "--method", "ddpg", "--episodes", "3", "--seed", "4", "--no-tensorboard", "--quiet"]
        assert main([*args, "--robot", url, "--out", str(tmp_path / "remote")]) == 0
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    remote = list(csv.DictReader((tmp_path / "remote" / "episodes.csv").open()))
    local = list(csv.DictReader((tmp_path / "local" / "episodes.csv").open()))
    assert len(remote) == 3 and (tmp_path / "remote" / "policy.zip").exists()
    keys = ("episode_return", "length", "success", "overloads")
    assert [[r[k] for k in keys] for r in remote] == [[r[k] for k in keys] for r in local]


def test_the_client_warns_when_the_robot_runs_another_stall_escape_than_the_learner_expects():
    """The robot's own task decides the escape (its hello announces it): the client names both values when
    they differ, and is silent when they agree."""
    import warnings

    for robot in (0, 3):
        with SimServer(port=0, task=TaskConfig(stall_escape_after=robot)) as server:
            learner = 3 - robot
            with pytest.warns(UserWarning, match=rf"stall_escape_after = {learner}, the robot at .* runs {robot}"):
                RemotePegInHoleEnv(server.url, task=TaskConfig(stall_escape_after=learner)).close()
            with warnings.catch_warnings():
                warnings.filterwarnings("error", message=".*stall_escape_after", category=UserWarning)
                RemotePegInHoleEnv(server.url, task=TaskConfig(stall_escape_after=robot)).close()
    with SimServer(port=0, task=TaskConfig(stall_escape_after=3)) as server:
        with pytest.warns(UserWarning, match=r"stall_escape_frees_rotation = True, the robot at .* runs False"):
            freed = TaskConfig(stall_escape_after=3, stall_escape_frees_rotation=True)
            RemotePegInHoleEnv(server.url, task=freed).close()


def test_vcskill_train_with_the_cell_preset_runs_through_the_bridge(tmp_path):
    """`vcskill train --preset cell --robot` (issue 20: the skill for the user's cell): its tilt and position
    inputs cross the bridge; the run equals an in-process one — log and actor weights. The simulated robot
    tares its sensor and runs the stall escape (the rotation freed) as the preset's cell does (a real robot
    zeroes its own sensor; ImpedanceBackend refuses the tare)."""
    import csv
    import zipfile

    from vcskill.cli import main

    args = ["train", "--method", "mge", "--preset", "cell", "--episodes", "2", "--seed", "4", "--no-tensorboard",
            "--quiet"]
    cell = TaskConfig(tare_sensor=True, stall_escape_after=3, stall_escape_frees_rotation=True)
    with SimServer(port=0, task=cell) as server:
        assert main([*args, "--robot", server.url, "--out", str(tmp_path / "remote")]) == 0
    assert main([*args, "--out", str(tmp_path / "local")]) == 0
    remote, local = (list(csv.DictReader((tmp_path / run / "episodes.csv").open())) for run in ("remote", "local"))
    keys = ("episode_return", "length", "success", "overloads", "action_source")
    assert len(remote) == 2 and [[r[k] for k in keys] for r in remote] == [[r[k] for k in keys] for r in local]
    weights = [zipfile.ZipFile(tmp_path / run / "policy.zip").read("policy.pth") for run in ("remote", "local")]
    assert weights[0] == weights[1]
