"""Diagnostics of a stuck learner, written at every periodic evaluation (issue 11).

A learner that plateaus usually shows it here before it shows in the success rate:

- **actor saturation**: the share of the actor's outputs beyond |0.95|, per action dimension, on
  the replay's most recent states. An actor stuck in a corner of the box (all six beyond 0.95)
  gets no gradient out of it through the tanh;
- **Q at the start state beside the Monte-Carlo return**: mean Q(s₀, μ(s₀)) over the evaluation
  starts against the mean discounted return γ^t r_t of the same deterministic episodes; a critic
  far below the return has not learned what a success is worth;
- **the replay's composition**: how many of its transitions the MPC chose (MGE's first I episodes)
  and, with cloning, how many demonstrations are the MPC's and how many the actor's own successes.

``diagnostics.csv`` gets a row per evaluation; TensorBoard gets the same under ``diagnostics/``.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import torch as th

from vcskill.files import atomic_write_text

DIAGNOSTICS_FILE = "diagnostics.csv"
SATURATION = 0.95
RECENT_STATES = 1000
"""Replay states the saturation is measured on (the most recent)."""


def actor_saturation(model, obs: np.ndarray, threshold: float = SATURATION) -> np.ndarray:
    """Share of the deterministic actor's outputs beyond |threshold|, per action dimension (6,),
    on observations (N, 13)."""
    from vcskill.agents.algorithms import policy_actions

    actions = policy_actions(model, np.asarray(obs, dtype=np.float32), deterministic=True)
    return np.mean(np.abs(actions) > threshold, axis=0)


def q_at(model, obs: np.ndarray) -> np.ndarray:
    """Q₁(s, μ(s)) of the learner's (first) critic at the deterministic action, for (N, 13) observations."""
    from vcskill.agents.algorithms import policy_actions

    actions = policy_actions(model, np.asarray(obs, dtype=np.float32), deterministic=True)
    with th.no_grad():
        q = model.critic.q1_forward(th.as_tensor(np.asarray(obs, dtype=np.float32)),
                                    th.as_tensor(actions, dtype=th.float32))
    return q.numpy()[:, 0]


def recent_states(buffer, count: int = RECENT_STATES) -> np.ndarray:
    """The last ``count`` observations stored in an SB3 replay buffer (N, 13)."""
    n = buffer.size()
    index = (buffer.pos - 1 - np.arange(min(count, n))) % buffer.buffer_size
    return buffer.observations[index, 0]


def learner_diagnostics(trainer, first_obs: np.ndarray, discounted_returns) -> dict:
    """The diagnostics row of ``trainer`` after the evaluation of its latest episode (``trainer.records[-1]``)."""
    model, records = trainer.model, trainer.records
    record = records[-1]
    buffer = model.replay_buffer
    left, replay_mpc = buffer.size(), 0
    for r in reversed(records):  # the replay keeps the most recent transitions
        kept = min(left, r.stored)
        replay_mpc += kept if r.action_source == "mpc" else 0
        left -= kept
    row = {"episode": record.episode, "total_steps": record.total_steps, "eval_success": record.eval_success,
           "q_start": float(np.mean(q_at(model, first_obs))), "mc_return": float(np.mean(discounted_returns))}
    names = trainer.config.task.action_names
    saturation = actor_saturation(model, recent_states(buffer)) if buffer.size() else np.full(len(names), np.nan)
    row |= {f"saturated_{name}": float(v) for name, v in zip(names, saturation, strict=True)}
    row |= {"replay_size": buffer.size(), "replay_mpc": replay_mpc}
    demos = trainer.demos
    row |= {f"demos_{source}": demos.count(source) if demos else 0 for source in ("mpc", "self", "guide")}
    return row


class Diagnostics:
    """The run's ``diagnostics.csv`` (rewritten atomically with every row) and its TensorBoard scalars."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: list[dict] = []
        if self.path.is_file():  # a resumed run keeps the rows up to its checkpoint (trimmed by the trainer)
            with open(self.path, newline="") as f:
                self.rows = list(csv.DictReader(f))

    def keep_until(self, episode: int) -> None:
        """Drop rows after ``episode`` (a run resumed from an earlier checkpoint)."""
        self.rows = [r for r in self.rows if int(r["episode"]) <= episode]

    def write(self, row: dict, logger=None) -> None:
        self.rows.append(row)
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=list(row), lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(self.path, out.getvalue())
        if logger is not None:
            for key, value in row.items():
                if key != "episode":
                    logger.record(f"diagnostics/{key}", value)
