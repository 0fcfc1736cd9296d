"""Table I on training data: the tuples are exactly the stored (non-LPPR) transitions, cut at the
episode boundaries, and every model runs online within an episode and is reset between episodes."""

import numpy as np
import pytest

from vcskill.experiments.table1 import Episode, online_residuals
from vcskill.experiments.table1_training import (
    collect_training_run,
    contact_modes,
    run_table1_training,
    split_episodes,
)
from vcskill.models import ClampingEstimator
from vcskill.task import TaskConfig


def test_split_episodes_cuts_at_the_counts():
    obs = np.arange(10.0)[:, None] * np.ones(13)
    episodes = split_episodes(obs, np.zeros((10, 6)), obs + 1, [3, 0, 7], ["a", "b", "c"])
    assert [len(e.s) for e in episodes] == [3, 7] and [e.controller for e in episodes] == ["a", "c"]
    assert episodes[1].s[0, 0] == 3.0
    with pytest.raises(ValueError, match="counts"):
        split_episodes(obs, np.zeros((10, 6)), obs, [3, 3], ["a", "b"])


class Spy:
    """A model that records, at each prediction, how many transitions it has seen since its reset,
    and whether it has seen the transition it is asked about."""

    log: list = []

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen = []

    def update(self, s, a, s_next):
        self.seen.append(s_next[0])

    def predict(self, s, a):
        Spy.log.append((len(self.seen), s[0] + 0.5 in self.seen))
        return np.zeros(13), np.eye(13)


def test_models_run_online_and_reset_between_episodes():
    Spy.log = []
    episodes = [Episode(np.arange(n)[:, None] * np.ones(13) + 100 * k, np.zeros((n, 6)),
                        np.arange(n)[:, None] * np.ones(13) + 100 * k + 0.5, "x") for k, n in enumerate((4, 2, 6))]
    residuals, steps = online_residuals(episodes, {"spy": Spy})
    assert residuals.shape == (12, 1, 13)
    # before tuple t of an episode the model has seen exactly its episode's t earlier tuples, never its own
    assert [count for count, _ in Spy.log] == [0, 1, 2, 3, 0, 1, 0, 1, 2, 3, 4, 5] == list(steps)
    assert not any(own for _, own in Spy.log)


def test_contact_modes():
    s = np.zeros((3, 13))
    s_next = np.zeros((3, 13))
    s_next[1, 4] = 0.1  # 4 N vertical
    s_next[2, 12] = 0.2  # tip inside the hole
    assert list(contact_modes(s, s_next)) == ["free space", "contact", "inserted"]


def test_training_tuples_exclude_lppr_steps():
    """A short DDPG run with LPPR acting inside episodes (low force limit, 'continue' mode): every
    collected tuple is a learner's transition — the reference moved by exactly the action, so
    e' = e + Δx_d − Δx' (eq. 8) — while LPPR steps (reference pulled by eq. 5) are absent."""
    task = TaskConfig(force_limit_xy_N=2.0, torque_limit_Nm=0.25, max_steps=15)
    records = []
    overrides = {"task": task, "on_overload": "continue", "run": {"eval_every": 0}, "learner": {"noise_sigma": 1.0}}
    episodes = collect_training_run("ddpg", 3, episodes=3, overrides=overrides, on_episode=records.append)
    assert sum(r.skipped for r in records) > 0, "the test needs LPPR steps"
    assert [len(e.s) for e in episodes] == [r.length - r.skipped for r in records if r.length > r.skipped]
    s = np.concatenate([e.s for e in episodes])
    a = np.concatenate([e.a for e in episodes])
    s_next = np.concatenate([e.s_next for e in episodes])
    u, dx = ClampingEstimator.commanded_realized(task, s, a, s_next)
    np.testing.assert_allclose(s_next[:, :3] * task.obs_scale[:3], u - dx, atol=1e-6)
    # within an episode consecutive stored tuples chain (s'_t = s_t+1) except across a skipped LPPR step
    breaks = sum(int(not np.allclose(e.s_next[t], e.s[t + 1], atol=1e-6))
                 for e in episodes for t in range(len(e.s) - 1))
    assert breaks <= sum(r.skipped for r in records)


def test_run_table1_training_from_cache(tmp_path):
    rng = np.random.default_rng(0)
    obs, actions = rng.normal(0, 0.2, (30, 13)), rng.uniform(-1, 1, (30, 6))
    next_obs = rng.normal(0, 0.2, (30, 13))
    np.savez_compressed(tmp_path / "mge-seed0-ep2.npz", version=1, obs=obs, actions=actions, next_obs=next_obs,
                        counts=np.array([12, 18]), sources=np.array(["mge:mpc", "mge:actor"]))
    result = run_table1_training(tmp_path / "out", methods=("mge",), episodes=2, cache=tmp_path)
    assert result["n_tuples"] == 30 and result["episodes"] == 2
    names = [r["model"] for r in result["rows"]]
    assert "KLMF, η online" in names and "Prior, η online" in names
    assert abs(sum(r["winning_rate"] for r in result["rows"] if r["winning_rate"] is not None) - 1) < 1e-9
    assert "KLMF mean error / best other" in (tmp_path / "out" / "table1_training.md").read_text()
