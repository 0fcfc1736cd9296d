"""Cost of the robot bridge: round trip per step over loopback against the in-process step, and
the learner's round trip while unauthenticated peers flood the server.

The same seeded action sequence runs (1) in-process on PegInHoleEnv and (2) through
RemotePegInHoleEnv against `vcskill serve-sim` in a separate process on 127.0.0.1 (like a real
robot controller: no shared interpreter, no shared GIL). The server reports the time it spent in
the simulator per step (``elapsed_s``), so "bridge overhead" = round trip − simulation, per step.
Target (issue): overhead ≤ 1 ms at the median. ``--flood N`` then measures the learner's step and
ping round trips idle and while N unauthenticated connections (a separate process) send 64 KB
integer arrays without hello, reconnecting whenever the server closes them (issue 22: the
learner's p99 stays within 2× its idle value); the flooding process runs at nice 19, so that on
a small machine its own CPU use does not count as the server's. Prints figures; not a test.

    python benchmarks/bench_bridge.py [--steps 2000] [--in-thread] [--flood 6] [--flood-only]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

import numpy as np

from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.env import PegInHoleEnv

FLOODER = r"""
import socket, sys, threading, time
port, connections, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
line = b'{"type":"ping","pad":[' + b",".join(b"1234567" for _ in range(8100)) + b']}\n'  # < 64 KB
assert len(line) < 65536
deadline = time.monotonic() + seconds  # bounded in time
counts = {"connections": 0, "bytes": 0}

def flood():
    while time.monotonic() < deadline:
        try:
            sock = socket.create_connection(("127.0.0.1", port), timeout=1.0)
        except OSError:
            time.sleep(0.01)
            continue
        counts["connections"] += 1
        try:
            while time.monotonic() < deadline:
                counts["bytes"] += sock.send(line)
        except OSError:
            pass
        finally:
            sock.close()

threads = [threading.Thread(target=flood) for _ in range(connections)]
for t in threads:
    t.start()
print("flooding", flush=True)
for t in threads:
    t.join()
print(counts["connections"], counts["bytes"], flush=True)
"""


def actions(steps: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (steps, 6)).astype(np.float32)


def run(env, sequence: np.ndarray, remote: bool):
    """Per-step wall times [s], server-side sim times [s] (remote), total wall time incl. resets [s]."""
    env.reset(seed=0)
    step_s, sim_s = [], []
    t_start = time.perf_counter()
    for action in sequence:
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        step_s.append(time.perf_counter() - t0)
        if remote:
            sim_s.append(env.last_server_s)
        if terminated or truncated:
            env.reset()
    return np.array(step_s), np.array(sim_s), time.perf_counter() - t_start


def start_server(in_thread: bool):
    if in_thread:
        from vcskill.bridge.server import SimServer

        server = SimServer(port=0).start()
        return server.url, server.shutdown
    proc = subprocess.Popen(
        [sys.executable, "-m", "vcskill.cli", "serve-sim", "--port", "0", "--log-level", "ERROR"],
        stdout=subprocess.PIPE, text=True,
    )
    line = proc.stdout.readline()
    url = next(word for word in line.split() if word.startswith("tcp://"))

    def stop():
        proc.send_signal(2)
        proc.wait(timeout=10)

    return url, stop


def ms(values: np.ndarray) -> str:
    return f"{np.median(values) * 1e3:8.3f}{np.percentile(values, 99) * 1e3:8.3f}"


def flood_round_trips(env, url: str, connections: int, steps: int) -> dict:
    """The learner's step and ping round trips [s], idle and under a flood of unauthenticated peers."""
    sequence = actions(steps, seed=1)
    out = {"idle_step": run(env, sequence, remote=True)[0], "idle_ping": np.array([env.ping() for _ in range(500)])}
    port = url.rsplit(":", 1)[1]
    seconds = 60.0
    # at nice 19: on a 2-core machine the flooder's own CPU would otherwise be measured, not the server's
    # cost (a real attacker's CPU is on its own machine)
    flooder = subprocess.Popen([sys.executable, "-c", FLOODER, port, str(connections), str(seconds)],
                               stdout=subprocess.PIPE, text=True, preexec_fn=lambda: os.nice(19))
    try:
        assert flooder.stdout.readline().strip() == "flooding"
        time.sleep(0.5)
        out["flood_step"] = run(env, sequence, remote=True)[0]
        out["flood_ping"] = np.array([env.ping() for _ in range(500)])
    finally:
        flooder.kill()
        flooder.wait()
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--in-thread", action="store_true", help="run the server in this process (shares the GIL)")
    parser.add_argument("--flood", type=int, default=0, metavar="N",
                        help="also measure under N flooding unauthenticated connections")
    parser.add_argument("--flood-only", action="store_true", help="skip the in-process comparison")
    args = parser.parse_args(argv)
    sequence = actions(args.steps)
    url, stop = start_server(args.in_thread)
    try:
        env = RemotePegInHoleEnv(url)
        if not args.flood_only:
            report_overhead(env, sequence, args)
        if args.flood:
            report_flood(flood_round_trips(env, url, args.flood, args.steps), args.flood)
        env.close()
    finally:
        stop()


def report_overhead(env, sequence: np.ndarray, args) -> None:
    local_step, _, local_total = run(PegInHoleEnv(), sequence, remote=False)
    remote_step, remote_sim, remote_total = run(env, sequence, remote=True)
    pings = np.array([env.ping() for _ in range(1000)])
    overhead = remote_step - remote_sim
    where = "in-thread server" if args.in_thread else "server in a separate process"
    print(f"robot bridge over loopback ({where}), {args.steps} random steps, same seed both ways")
    print(f"{'per step (ms)':<40}{'median':>8}{'p99':>8}")
    print(f"{'in-process step (simulation)':<40}{ms(local_step)}")
    print(f"{'bridge: round trip of a step':<40}{ms(remote_step)}")
    print(f"{'bridge: simulation inside the server':<40}{ms(remote_sim)}")
    print(f"{'bridge: overhead (round trip - sim)':<40}{ms(overhead)}")
    print(f"{'bridge: ping round trip (no sim)':<40}{ms(pings)}")
    print(f"steps/s incl. resets: in-process {args.steps / local_total:7.0f}, "
          f"through the bridge {args.steps / remote_total:7.0f} ({remote_total / local_total:.2f}x the time)")
    verdict = "meets" if np.median(overhead) <= 1e-3 else "MISSES"
    print(f"target: overhead <= 1 ms at the median -> {verdict} ({np.median(overhead) * 1e3:.3f} ms)")


def report_flood(times: dict, connections: int) -> None:
    print(f"learner round trips, idle and with {connections} unauthenticated connections flooding 64 KB lines")
    print(f"{'round trip (ms)':<40}{'median':>8}{'p99':>8}")
    for key in ("idle_step", "flood_step", "idle_ping", "flood_ping"):
        print(f"{key.replace('_', ' '):<40}{ms(times[key])}")
    ratio = np.percentile(times["flood_step"], 99) / np.percentile(times["idle_step"], 99)
    print(f"target: flooded step p99 <= 2x idle -> {'meets' if ratio <= 2 else 'MISSES'} ({ratio:.2f}x)")


if __name__ == "__main__":
    main()
