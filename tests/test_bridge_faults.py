"""The robot bridge under faults (issue 22), over real loopback sockets: a robot whose hold, step
or reset raises, a robot that changed between two connections, a learner that froze, a stop with
a peer that does not read, and the small items (connect_timeout, lost-connection wording, the
spec's Δw limit)."""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from tests.conftest import serve_sim_process

from test_bridge import Raw, _reference_equals_pose, wait_until
from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.bridge.protocol import RemoteError, RobotChangedError, RobotConnectionError
from vcskill.bridge.server import BridgeServer, SimServer
from vcskill.task import TaskConfig

PUSH = [0.0, -1e-3, 0.0, 1000.0, 2000.0, 5.0]
DOCS = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


@pytest.fixture
def server():
    with SimServer(port=0) as s:
        yield s


class Failing:
    """Wraps a bound method: raises ``RuntimeError(message)`` on the next ``times`` calls, then calls
    through. Counts the calls."""

    def __init__(self, method, times: int, message: str):
        self.method, self.times, self.message, self.calls = method, times, message, 0

    def __call__(self, *args, **kwargs):
        self.calls += 1
        if self.times > 0:
            self.times -= 1
            raise RuntimeError(self.message)
        return self.method(*args, **kwargs)


def loaded_episode(raw: Raw) -> None:
    """Reset to a tilted start and push until the spring pulls (reference ≠ pose)."""
    assert raw.request({"type": "reset", "options": {"angle_deg": 3.0, "offset_mm": 0.3}})["type"] == "reset"
    for _ in range(10):
        reply = raw.request({"type": "step", "action": PUSH})
        if max(abs(f) for f in reply["info"]["wrench"][:2]) > 1.0:
            return
    raise AssertionError("no contact force")


def trains(url: str) -> None:
    """A new learner gets the slot and runs an episode's first steps."""
    env = RemotePegInHoleEnv(url, busy_timeout=0)
    env.reset(seed=1)
    for _ in range(3):
        env.step(env.action_space.sample())
    env.close()


# --- 1. a backend that raises --------------------------------------------------------------------
def test_watchdog_survives_a_hold_that_raises_once(caplog):
    """Old code: the exception kills the watchdog thread; the robot stays armed and the next
    episode has no watchdog."""
    with SimServer(port=0, timeout=0.3) as server:
        robot = server.env.robot
        robot.hold = Failing(robot.hold, 1, "fieldbus lost")
        raw = Raw(server.address)
        raw.hello()
        with caplog.at_level(logging.WARNING, logger="vcskill.bridge"):
            loaded_episode(raw)
            assert wait_until(lambda: _reference_equals_pose(server), 2.0) is not None  # held all the same
        assert robot.hold.calls == 2  # the failed attempt, then the retry
        assert "fieldbus lost" in caplog.text  # logged with the backend's message
        assert not server.armed
        # the watchdog is alive: the next episode is watched too
        loaded_episode(raw)
        assert not _reference_equals_pose(server)
        assert wait_until(lambda: _reference_equals_pose(server), 2.0) is not None
        assert [h["reason"] for h in server.holds][-1] == "watchdog"
        raw.close()


def test_a_hold_that_keeps_failing_refuses_commands_until_a_reset_succeeds(caplog):
    with SimServer(port=0, timeout=0.3) as server:
        robot = server.env.robot
        raw = Raw(server.address)
        raw.hello()
        loaded_episode(raw)
        robot.hold = Failing(robot.hold, 10**6, "e-stop pressed")  # fails until the test lets it work
        with caplog.at_level(logging.WARNING, logger="vcskill.bridge"):
            assert wait_until(lambda: robot.hold.calls >= 4, 2.0) is not None  # 3 attempts, then retries
            pong = raw.request({"type": "ping"})
            assert "e-stop pressed" in pong.get("robot_error", ""), pong
            reply = raw.request({"type": "step", "action": PUSH})
            assert reply["code"] == "robot_error" and "could not be held" in reply["message"], reply
            assert not _reference_equals_pose(server)
            robot.hold.times = 0  # the controller is back: the watchdog's next retry holds
            assert wait_until(lambda: _reference_equals_pose(server), 3.0) is not None
        assert "ROBOT NOT HELD" in caplog.text
        assert server.holds[-1]["reason"] == "retry" and server.holds[-1]["ok"]
        assert raw.request({"type": "reset", "seed": 0})["type"] == "reset"  # a reset clears the fault
        assert raw.request({"type": "step", "action": PUSH})["type"] == "step"
        raw.close()


def test_a_hold_that_raises_on_disconnect_frees_the_slot():
    """Old code: the exception escapes the slot release; every later hello gets busy and the
    connection object leaks."""
    with SimServer(port=0, timeout=5.0) as server:
        robot = server.env.robot
        raw = Raw(server.address)
        raw.hello()
        loaded_episode(raw)
        robot.hold = Failing(robot.hold, 1, "controller busy")
        raw.sock.close()  # abrupt: the server holds on the disconnect
        assert wait_until(lambda: not server.has_learner and not server._connections, 2.0) is not None
        assert _reference_equals_pose(server)
        trains(server.url)


@pytest.mark.parametrize("method", ["step", "reset"])
def test_a_step_or_reset_that_raises_holds_reports_and_the_next_learner_trains(method, caplog):
    with SimServer(port=0) as server:
        env = RemotePegInHoleEnv(server.url, normalized=False, busy_timeout=0)
        env.reset(options={"angle_deg": 3.0, "offset_mm": 0.3})
        for _ in range(4):
            env.step(np.array(PUSH))
        setattr(server.env, method, Failing(getattr(server.env, method), 1, f"{method}: servo fault"))
        robot = server.env.robot
        robot.hold = Failing(robot.hold, 1, "hold: servo fault")  # and the hold after it fails once too
        with caplog.at_level(logging.ERROR, logger="vcskill.bridge"), pytest.raises(RemoteError) as info:
            env.step(np.array(PUSH)) if method == "step" else env.reset()
        assert info.value.code == "robot_error" and f"{method}: servo fault" in info.value.message
        assert f"{method}: servo fault" in caplog.text and "hold: servo fault" in caplog.text
        assert _reference_equals_pose(server) and not server.armed
        env.reset(seed=0)  # the same learner goes on
        env.step(np.array(PUSH))
        env.close()
        trains(server.url)  # and the slot was freed for the next one


# --- 2. a robot that changed ---------------------------------------------------------------------
def test_a_restarted_robot_with_other_limits_is_refused_naming_each_difference():
    with SimServer(port=0) as first:
        port = first.address[1]
        env = RemotePegInHoleEnv(first.url)
        env.reset(seed=0)
        env.step(np.ones(6, dtype=np.float32))
        env.close()
        adopting = RemotePegInHoleEnv(first.url, accept_changed_robot=True)
        adopting.reset(seed=0)
        adopting.close()
    other = TaskConfig(max_step_xy_mm=0.5, force_limit_xy_N=20.0)
    with SimServer(port=port, task=other, on_overload="continue"):
        with pytest.raises(RobotChangedError) as info:
            env.reset(seed=0)  # old code: accepted silently, every full-scale action clipped
        message = str(info.value)
        for name in ("max_step_xy_mm: 1.0 -> 0.5", "force_limit_xy_N: 40.0 -> 20.0",
                     "on_overload: 'recover' -> 'continue'"):
            assert name in message, message
        assert len(info.value.differences) == 3, info.value.differences
        assert env.task.max_step_xy_mm == 1.0  # nothing adopted
        # the explicit option adopts the new robot: its limits normalize the actions from now on
        adopting.reset(seed=0)
        assert adopting.task.max_step_xy_mm == 0.5 and adopting.on_overload == "continue"
        _, _, _, _, info_step = adopting.step(np.array([0, -1, 0, 1, 1, 1], dtype=np.float32))
        assert not info_step["clipped"]
        adopting.close()


# --- 3. a learner that froze ---------------------------------------------------------------------
FROZEN_LEARNER = r"""
import json, socket, sys, time
sock = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
f = sock.makefile("rwb")
for message in ({"type": "hello", "version": 1}, {"type": "reset", "seed": 0},
                {"type": "step", "action": [0.0, -0.001, 0.0, 1000.0, 2000.0, 5.0]}):
    f.write(json.dumps(message).encode() + b"\n"); f.flush()
    json.loads(f.readline())
print("ready", flush=True)
time.sleep(60)
"""


def test_a_sigstopped_learner_loses_its_slot_after_the_grace():
    grace = 1.0
    with SimServer(port=0, timeout=0.3, slot_grace=grace) as server:
        learner = subprocess.Popen([sys.executable, "-c", FROZEN_LEARNER, str(server.address[1])],
                                   stdout=subprocess.PIPE, text=True)
        try:
            assert learner.stdout.readline().strip() == "ready"
            learner.send_signal(19)  # SIGSTOP: no FIN, the socket stays open
            t_frozen = time.monotonic()
            env = RemotePegInHoleEnv(server.url, busy_timeout=grace + 3.0)  # old code: busy for 300 s
            waited = time.monotonic() - t_frozen
            assert env.hello["slot_grace_s"] == grace
            assert waited <= grace + 0.5, waited
            assert [h["reason"] for h in server.holds] == ["watchdog"]  # held at 0.3 s, slot freed at the grace
            env.reset(seed=0)
            env.step(np.zeros(6, dtype=np.float32))
            env.close()
        finally:
            learner.kill()
            learner.wait()


def test_the_client_retries_busy_for_a_bounded_time():
    with SimServer(port=0) as server:
        first = RemotePegInHoleEnv(server.url)
        first.reset(seed=0)
        t0 = time.monotonic()
        threading.Timer(0.8, first.close).start()
        second = RemotePegInHoleEnv(server.url, busy_timeout=5.0)  # gets the slot once the first leaves
        assert 0.8 <= time.monotonic() - t0 < 2.5
        second.reset(seed=0)
        t0 = time.monotonic()
        with pytest.raises(RemoteError, match="another learner"):
            RemotePegInHoleEnv(server.url, busy_timeout=1.0)
        assert 1.0 <= time.monotonic() - t0 < 2.0
        second.close()


# --- 4. stopping with a peer that does not read ------------------------------------------------
def stuck_peer(address) -> socket.socket:
    """A learner that pipelines requests and never reads: a tiny receive window (set before
    connecting), a reset and 99 steps at a time."""
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    sock.connect(address)
    sock.sendall(b'{"type":"hello","version":1}\n')
    return sock


def flood_without_reading(sock: socket.socket, seconds: float) -> None:
    block = b'{"type":"reset","seed":0}\n' + b'{"type":"step","action":[0,0,0,1000,2000,5]}\n' * 99
    sock.setblocking(False)
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            sock.send(block)
        except BlockingIOError:
            time.sleep(0.01)


def check_stream(sock: socket.socket) -> None:
    """What the stuck peer gets: whole replies, then — where its socket took it — shutting_down,
    or one cut line (never a mixed-up one)."""
    sock.setblocking(True)
    sock.settimeout(2.0)
    data = b""
    try:
        while chunk := sock.recv(1 << 20):
            data += chunk
    except ConnectionResetError:
        pass
    *lines, last = data.split(b"\n")
    replies = [json.loads(line) for line in lines]  # every complete line is a whole reply
    assert replies[0]["type"] == "hello"
    if replies[-1].get("code") == "shutting_down":
        assert last == b"" and replies[-1]["id"] is None
        replies.pop()
    assert all(r["type"] in ("reset", "step") or r["code"] == "no_episode" for r in replies[1:])
    assert b"shutting_down" not in last


def test_shutdown_with_a_learner_that_stopped_reading_is_bounded():
    """Old code: the stuck reply ran into the 5 s message timeout before the server could stop."""
    server = SimServer(port=0).start()
    sock = stuck_peer(server.address)
    assert wait_until(lambda: server.has_learner, 2.0) is not None
    with server._lock:  # a small send buffer, so that the replies back up within milliseconds
        server._learner.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)
    flood_without_reading(sock, 0.5)  # the server is now blocked sending
    watcher = Raw(server.address)  # a connection that reads
    assert wait_until(lambda: len(server._connections) == 2, 2.0) is not None
    arrived = []
    reader = threading.Thread(target=lambda: arrived.append((watcher.read(), time.monotonic())))
    reader.start()
    t0 = time.monotonic()
    server.shutdown()
    stopped = time.monotonic() - t0
    reader.join(2.0)
    assert stopped < 1.0, stopped
    (reply, when), = arrived
    assert reply["code"] == "shutting_down" and when - t0 < 0.3, (reply, when - t0)
    assert [h["reason"] for h in server.holds][-1] == "shutdown"
    check_stream(sock)
    sock.close()
    watcher.close()


def test_sigterm_with_a_peer_that_does_not_read_exits_within_the_bound():
    with serve_sim_process("INFO") as (proc, url):
        port = int(url.rsplit(":", 1)[1])
        sock = stuck_peer(("127.0.0.1", port))
        flood_without_reading(sock, 0.3)  # the server's buffer is not full yet: the blocked case is tested above
        watcher = Raw(("127.0.0.1", port))
        t0 = time.monotonic()
        proc.terminate()
        reply = watcher.read()
        assert reply is not None and reply["code"] == "shutting_down", reply
        assert time.monotonic() - t0 < 0.3
        assert proc.wait(timeout=10) == 0
        assert time.monotonic() - t0 < 1.5
        assert "robot held (x_d <- x): shutdown" in proc.stderr.read()
        check_stream(sock)
        watcher.close()
        sock.close()


# --- 6. the small items --------------------------------------------------------------------------
def test_connect_timeout_is_a_hard_limit_against_a_frozen_server():
    frozen = socket.create_server(("127.0.0.1", 0))  # the kernel accepts; nobody ever answers
    try:
        url = f"tcp://127.0.0.1:{frozen.getsockname()[1]}"
        t0 = time.monotonic()
        with pytest.raises(RobotConnectionError) as info:
            RemotePegInHoleEnv(url, connect_timeout=0.5, timeout=5.0)
        elapsed = time.monotonic() - t0
        assert elapsed < 0.7, elapsed  # old code: the hello waited the full reply timeout
        assert "connect_timeout 0.5 s" in str(info.value)
    finally:
        frozen.close()


def test_a_lost_connection_does_not_claim_the_robot_held(server):
    env = RemotePegInHoleEnv(server.url)
    env.reset(seed=0)
    with server._lock:
        server._learner.sock.shutdown(socket.SHUT_RDWR)  # as if the server process died: no message
    with pytest.raises(RobotConnectionError) as lost:
        env.step(np.zeros(6, dtype=np.float32))
    with pytest.raises(RobotConnectionError) as again:
        env.step(np.zeros(6, dtype=np.float32))
    for error in (lost.value, again.value):
        assert "cannot have" in str(error), error  # old code: "the robot holds (x_d <- x)", unconditionally
    env.close()


def test_the_spec_step_limit_of_w_is_the_announced_one(server):
    spec = re.search(r"\|Δw_d\| ≤ 2° = ([0-9.]+) rad", DOCS.read_text()).group(1)
    raw = Raw(server.address)
    hello = raw.hello()
    assert float(spec) == hello["limits"]["step"][2] == math.radians(2.0)
    raw.request({"type": "reset", "seed": 0})
    reply = raw.request({"type": "step", "action": [0.0, 0.0, float(spec), 1000.0, 2000.0, 5.0]})
    assert reply["info"]["clipped"] is False  # old spec: one ulp above, clipped
    raw.close()


# --- 5. parse cost of unauthenticated peers ------------------------------------------------------
def test_unauthenticated_64kb_floods_do_not_slow_the_learner():
    """Six peers without hello send 64 KB integer arrays and reconnect whenever they are closed
    (old code: the learner's p50 went from 0.55 to 32 ms). Idle and flooded phases alternate
    (the flooder stopped and continued), so that the shared machine's load drifts out."""
    from test_bridge_backend import spring_backend

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_bridge import FLOODER

    with BridgeServer(spring_backend(delay_s=0.001)[0], port=0) as server:
        env = RemotePegInHoleEnv(server.url, busy_timeout=0)
        flooder = subprocess.Popen([sys.executable, "-c", FLOODER, str(server.address[1]), "6", "20"],
                                   stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19))
        times = {"idle": [], "flood": []}
        try:
            assert flooder.stdout.readline().strip() == "flooding"
            action = np.zeros(6, dtype=np.float32)
            for phase in ("flood", "idle") * 4:
                flooder.send_signal(signal.SIGCONT if phase == "flood" else signal.SIGSTOP)
                time.sleep(0.1)
                env.reset()
                for _ in range(100):
                    t0 = time.perf_counter()
                    env.step(action)
                    times[phase].append(time.perf_counter() - t0)
        finally:
            flooder.kill()
            flooder.wait()
        env.close()
        assert server.refused_connections > 0  # the flood was there, and was refused on arrival
        # Medians plus 2 ms: the regression this guards is 0.55 -> 32 ms at the median, while a p99
        # on a shared 2-core CI machine is one scheduler hiccup (1.6 -> 3.3 ms failed a CI run).
        idle, flood = (np.median(times[k]) for k in ("idle", "flood"))
        assert flood <= 2 * idle + 2e-3, (idle * 1e3, flood * 1e3)
