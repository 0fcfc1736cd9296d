"""Access control of the robot bridge (docs/protocol.md §3, §4.1, §5.6), over real loopback sockets:
the connection budget, the order of the hello checks, reconnecting, failed-login logs, token strength."""

from __future__ import annotations

import argparse
import logging
import socket
import threading
import time

import numpy as np
import pytest

from test_bridge import TOKEN, Raw, wait_until
from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.bridge.server import SimServer
from vcskill.cli import serve_sim as commands


def pending_connections(server) -> int:
    with server._lock:
        return sum(not (c.greeted or getattr(c, "closing", False)) for c in server._connections)


# --- the connection budget ------------------------------------------------------------------
def test_idle_connections_cannot_lock_out_the_learner():
    with SimServer(port=0, token=TOKEN) as server:
        idle = [Raw(server.address) for _ in range(2 * server.max_connections)]  # never send a byte
        assert wait_until(lambda: pending_connections(server) == server.max_connections - 1, 2.0) is not None
        t0 = time.monotonic()
        env = RemotePegInHoleEnv(server.url, token=TOKEN, connect_timeout=1.0)  # old code: busy until 1 s
        assert time.monotonic() - t0 < 1.0
        assert env.hello["max_connections"] == server.max_connections == 8
        env.reset(seed=0)
        env.step(np.zeros(6, dtype=np.float32))
        env.close()
        evicted = [raw.read() for raw in idle[: server.max_connections]]  # the oldest were evicted
        assert all(r is not None and r["code"] == "busy" and r["id"] is None and r["fatal"] for r in evicted)
        for raw in idle:
            raw.close()


def test_a_peer_reopening_idle_connections_cannot_keep_the_learner_out():
    """The issue's attack: 8 silent connections, re-opened over and over; the learner still gets in,
    again and again, each time within its hello round trip."""
    with SimServer(port=0, token=TOKEN) as server:
        stop = threading.Event()

        def attacker():
            sockets = []
            deadline = time.monotonic() + 5.0  # bounded in time and count
            while not stop.is_set() and time.monotonic() < deadline and len(sockets) < 400:
                sockets.extend(Raw(server.address) for _ in range(8))
                time.sleep(0.05)
            for raw in sockets:
                raw.close()

        thread = threading.Thread(target=attacker)
        thread.start()
        try:
            time.sleep(0.1)
            for seed in range(5):
                env = RemotePegInHoleEnv(server.url, token=TOKEN, connect_timeout=1.0)
                env.reset(seed=seed)
                env.step(np.zeros(6, dtype=np.float32))
                env.close()
            assert server.evictions >= 8
        finally:
            stop.set()
            thread.join()


def test_the_budget_evicts_the_oldest_silent_connection_never_the_learner():
    with SimServer(port=0, max_connections=2) as server:  # one slot without hello, one for the learner
        first = Raw(server.address)
        assert wait_until(lambda: pending_connections(server) == 1, 2.0) is not None
        second = Raw(server.address)
        reply = first.read()
        assert reply["code"] == "busy" and reply["id"] is None and "too many connections" in reply["message"]
        assert first.read() is None
        learner = Raw(server.address)  # evicts `second`, says hello at once
        assert learner.hello()["max_connections"] == 2
        assert second.read()["code"] == "busy"
        others = [Raw(server.address) for _ in range(3)]  # evict each other, not the learner
        assert learner.request({"type": "ping"})["type"] == "pong"
        assert wait_until(lambda: pending_connections(server) == 1, 2.0) is not None
        for raw in [first, second, learner, *others]:
            raw.close()


# --- hello -----------------------------------------------------------------------------------
def test_the_token_is_checked_before_the_version_and_the_slot():
    with SimServer(port=0, token=TOKEN) as server:
        stranger = Raw(server.address)
        reply = stranger.request({"type": "hello", "version": 2})
        assert reply["code"] == "unauthorized" and reply["fatal"]  # old code: version_mismatch
        stranger.close()
        mismatched = Raw(server.address)
        assert mismatched.request({"type": "hello", "version": 2, "token": TOKEN})["code"] == "version_mismatch"
        mismatched.close()
        learner = Raw(server.address)
        learner.hello(TOKEN)
        intruder = Raw(server.address)
        assert intruder.request({"type": "hello", "version": 1, "token": "x"})["code"] == "unauthorized"
        intruder.close()
        learner.close()


def test_reconnecting_right_after_the_learners_own_fin_is_not_busy():
    with SimServer(port=0) as server:
        original = server.env.reset

        def slow_reset(**kwargs):  # the server is busy with the learner's last request when it closes
            time.sleep(0.2)
            return original(**kwargs)

        server.env.reset = slow_reset
        old = Raw(server.address)
        old.hello()
        old.send(b'{"type":"reset","seed":0}\n')
        old.close()  # FIN right after the request
        new = Raw(server.address)
        reply = new.request({"type": "hello", "version": 1})
        assert reply["type"] == "hello", reply  # old code: busy
        new.close()
        server.env.reset = original
        for _ in range(20):  # and a plain close-and-reconnect, repeated
            raw = Raw(server.address)
            raw.hello()
            raw.close()


def test_a_busy_hello_is_refused_after_the_grace_period():
    with SimServer(port=0) as server:
        learner = Raw(server.address)
        learner.hello()
        t0 = time.monotonic()
        other = Raw(server.address)
        assert other.request({"type": "hello", "version": 1})["code"] == "busy"
        assert 0.4 < time.monotonic() - t0 < 2.0
        other.close()
        learner.close()


def test_no_episode_after_a_new_learner_describes_this_session():
    with SimServer(port=0) as server:
        first = Raw(server.address)
        first.hello()
        assert first.request({"type": "reset", "seed": 0})["type"] == "reset"
        first.close()  # held: "the learner disconnected"
        assert wait_until(lambda: not server.has_learner, 2.0) is not None
        second = Raw(server.address)
        second.hello()
        reply = second.request({"type": "step", "action": [0, 0, 0, 0, 0, 0]})
        assert reply["code"] == "no_episode" and "no reset yet in this session" in reply["message"], reply
        second.close()


def test_a_session_sent_when_the_slot_is_free_gets_a_new_session():
    with SimServer(port=0) as server:
        raw = Raw(server.address)
        reply = raw.request({"type": "hello", "version": 1, "session": "f" * 32})
        assert reply["type"] == "hello" and reply["session"] != "f" * 32
        raw.close()


def test_half_close_gets_every_reply_and_a_last_line_without_newline_is_dropped():
    with SimServer(port=0) as server:
        raw = Raw(server.address)
        raw.send(b'{"type":"hello","version":1,"id":1}\n{"type":"ping","id":2}\n{"type":"ping","id":3}')
        raw.sock.shutdown(socket.SHUT_WR)
        assert [raw.read()["id"], raw.read()["id"]] == [1, 2]
        assert raw.read() is None  # id 3 had no newline: discarded unanswered, then the server closes
        raw.close()


# --- failed logins ----------------------------------------------------------------------------
def test_failed_logins_are_logged_with_peer_and_reason_never_the_token_and_rate_limited(caplog):
    caplog.set_level(logging.WARNING, logger="vcskill.bridge")
    sent = ["guess-number-one", None, 12345] + [f"guess-{i}" for i in range(30)]
    with SimServer(port=0, token=TOKEN) as server:
        for token in sent:
            raw = Raw(server.address)
            message = {"type": "hello", "version": 1}
            if token is not None:
                message["token"] = token
            assert raw.request(message)["code"] == "unauthorized"
            raw.close()
    refused = [r.getMessage() for r in caplog.records if "refused a hello" in r.getMessage()]
    assert 1 <= len(refused) <= 5, refused  # old code: nothing at all
    assert all("127.0.0.1:" in m for m in refused)
    assert any("wrong token" in m for m in refused) and any("no token" in m for m in refused)
    summary = [r.getMessage() for r in caplog.records if "not logged" in r.getMessage()]
    assert summary and "more refused connections" in summary[-1]
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert TOKEN not in text and not any(str(t) in text for t in sent if t is not None)


# --- token strength ---------------------------------------------------------------------------
def test_blank_or_weak_tokens_are_refused_for_a_non_loopback_bind():
    for token in (" ", "\t\n", ""):
        with pytest.raises(ValueError, match="whitespace"):
            SimServer(host="0.0.0.0", port=0, token=token)
        with pytest.raises(ValueError, match="whitespace"):
            SimServer(port=0, token=token)  # a blank token is a mistake on loopback too
    with pytest.raises(ValueError, match="leading or trailing"):
        SimServer(port=0, token=TOKEN + "\n")
    for token in ("s3cret", "a" * 40, "abababababababababab"):
        with pytest.raises(ValueError, match="too weak"):
            SimServer(host="0.0.0.0", port=0, token=token)
    SimServer(port=0, token="s3cret").shutdown()  # loopback: any non-blank token
    SimServer(host="0.0.0.0", port=0, token=TOKEN).shutdown()  # not started
    parser = argparse.ArgumentParser()
    commands.add_arguments(parser)
    with pytest.raises(ValueError, match="whitespace"):
        commands.run(parser.parse_args(["--host", "0.0.0.0", "--port", "0", "--token", "   "]))
