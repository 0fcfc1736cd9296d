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
