"""Cost of the robot bridge: round trip per step over loopback against the in-process step.

The same seeded action sequence runs (1) in-process on PegInHoleEnv and (2) through
RemotePegInHoleEnv against `vcskill serve-sim` in a separate process on 127.0.0.1 (like a real
robot controller: no shared interpreter, no shared GIL). The server reports the time it spent in
the simulator per step (``elapsed_s``), so "bridge overhead" = round trip − simulation, per step.
Target (issue): overhead ≤ 1 ms at the median. Prints figures; not a test.

    python benchmarks/bench_bridge.py [--steps 2000] [--in-thread]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from vcskill.bridge.client import RemotePegInHoleEnv
from vcskill.env import PegInHoleEnv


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
        [sys.executable, "-m", "vcskill.cli", "serve-sim", "--port", "0", "--log-level", "WARNING"],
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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--in-thread", action="store_true", help="run the server in this process (shares the GIL)")
    args = parser.parse_args(argv)
    sequence = actions(args.steps)

    local_step, _, local_total = run(PegInHoleEnv(), sequence, remote=False)
    url, stop = start_server(args.in_thread)
    try:
        env = RemotePegInHoleEnv(url)
        remote_step, remote_sim, remote_total = run(env, sequence, remote=True)
        pings = np.array([env.ping() for _ in range(1000)])
        env.close()
    finally:
        stop()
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


if __name__ == "__main__":
    main()
