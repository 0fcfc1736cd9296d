import contextlib
import subprocess
import sys

import numpy as np
import pytest

from vcskill.env import PegInHoleEnv
from vcskill.task import TaskConfig


@pytest.fixture
def task():
    return TaskConfig()


@pytest.fixture
def env():
    e = PegInHoleEnv()
    yield e
    e.close()


@pytest.fixture
def physical_env():
    e = PegInHoleEnv(normalized=False)
    yield e
    e.close()


def physical_step(env, dx=0.0, dy=0.0, dw=0.0, k=(1000.0, 2000.0, 5.0)):
    """Step an env with a physical action, whatever its action space."""
    return env.step(env.unwrapped.encode_action(np.array([dx, dy, dw, *k])))


@contextlib.contextmanager
def serve_sim_process(log_level: str = "WARNING"):
    """`vcskill serve-sim` in a subprocess on a free loopback port: (process, url); killed if still up."""
    proc = subprocess.Popen([sys.executable, "-m", "vcskill.cli", "serve-sim", "--port", "0", "--log-level", log_level],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert "tcp://127.0.0.1:" in line, (line, proc.stderr.read() if proc.poll() is not None else "")
        yield proc, line.split()[line.split().index("on") + 1]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
