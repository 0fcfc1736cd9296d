"""Cost of update + predict per control step for every local model (target for KLMF: ≤ 200 µs).

Runs the models online over transitions collected from the simulator, as Table I does.
"""

from __future__ import annotations

import time

import numpy as np

from vcskill.experiments.table1 import collect_episodes, model_factories
from vcskill.task import TaskConfig


def main(n_tuples: int = 1000) -> None:
    task = TaskConfig()
    episodes = collect_episodes(task, n_tuples, seed=0)
    print(f"update + predict per step (µs), {n_tuples} transitions, one process")
    print(f"{'model':<20}{'median':>8}{'p99':>8}{'linearize median':>18}")
    for name, make in model_factories(task).items():
        model = make()
        step_times, lin_times = [], []
        for episode in episodes:
            model.reset()
            for s, a, s_next in zip(episode.s, episode.a, episode.s_next, strict=True):
                t0 = time.perf_counter()
                model.predict(s, a)
                model.update(s, a, s_next)
                t1 = time.perf_counter()
                model.linearize(s, a)
                t2 = time.perf_counter()
                step_times.append(t1 - t0)
                lin_times.append(t2 - t1)
        us, lin = np.array(step_times) * 1e6, np.array(lin_times) * 1e6
        print(f"{name:<20}{np.median(us):8.0f}{np.percentile(us, 99):8.0f}{np.median(lin):18.0f}")


if __name__ == "__main__":
    main()
