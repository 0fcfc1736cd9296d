"""Stopping the robot server (docs/protocol.md §3.4, §6): the robot holds, the learner is told
`shutting_down`, the process exits 0 — for SIGTERM (a service manager) as for SIGINT."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from test_bridge import Raw, _reference_equals_pose, wait_until
from vcskill.bridge.server import SimServer

PUSH = {"type": "step", "action": [0.0, -1e-3, 0.0, 1000.0, 2000.0, 5.0]}


def arm_and_load(raw: Raw) -> None:
    """Reset to a tilted start and push until the spring pulls (reference ≠ pose)."""
    assert raw.request({"type": "reset", "options": {"angle_deg": 3.0, "offset_mm": 0.3}})["type"] == "reset"
    for _ in range(10):
        reply = raw.request(PUSH)
        if max(abs(f) for f in reply["info"]["wrench"][:2]) > 1.0:
            return
    raise AssertionError("no contact force")


def test_shutdown_holds_the_robot_and_tells_the_learner():
    server = SimServer(port=0).start()
    raw = Raw(server.address)
    raw.hello()
    arm_and_load(raw)
    assert not _reference_equals_pose(server)
    waiting = Raw(server.address)  # a connection that has not said hello is told too
    assert wait_until(lambda: len(server._connections) == 2, 2.0) is not None
    server.shutdown()
    assert [h["reason"] for h in server.holds] == ["shutdown"]
    np.testing.assert_array_equal(server.env.robot.reference, server.env.robot.pose)  # x_d ← x
    for conn in (raw, waiting):
        reply = conn.read()
        assert reply["code"] == "shutting_down" and reply["fatal"] and reply["id"] is None, reply
        assert conn.read() is None
        conn.close()


def _ignore_sigint():  # what `cmd &` in a non-interactive shell does to the child
    signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_serve_sim_stops_cleanly_on_sigterm_and_sigint(sig):
    proc = subprocess.Popen(
        [sys.executable, "-m", "vcskill.cli", "serve-sim", "--port", "0", "--log-level", "INFO",
         "--max-connections", "3"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_ignore_sigint,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        line = proc.stdout.readline()
        assert "tcp://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        port = int(line.split("tcp://127.0.0.1:")[1].split()[0])
        raw = Raw(("127.0.0.1", port))
        assert raw.hello()["max_connections"] == 3
        arm_and_load(raw)
        proc.send_signal(sig)
        reply = raw.read()  # old code, SIGTERM: killed, the learner sees the connection drop
        assert reply is not None and reply["code"] == "shutting_down" and reply["fatal"], reply
        assert raw.read() is None
        raw.close()
        assert proc.wait(timeout=10) == 0
        stderr = proc.stderr.read()
        assert "robot held (x_d <- x): shutdown" in stderr and f"stopped by {sig.name}" in stderr, stderr
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
