"""What runs beside Algorithm 1's loop after each training episode, in SB3's ``EvalCallback`` style.

The loop (``Trainer.run_episode``) calls ``on_episode_end(trainer, record)`` on each callback in
order, after the episode's record is appended:

1. :class:`PeriodicEvaluation` — every ``eval_every`` episodes, deterministic episodes from the
   fixed training-range starts in an env of its own (training is not disturbed); it fills
   ``record.eval_success`` / ``eval_return`` and writes the diagnostics row;
2. :class:`ActorFreeze` — once an evaluation inserts from every start, the actor's learning rate
   goes to 0 (the critic keeps learning);
3. :class:`BestPolicy` — keeps the weights of the best evaluated policy (the latest among ties),
   selected on the training-range starts, never on Table II's; the run delivers it.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from vcskill.agents.diagnostics import DIAGNOSTICS_FILE, Diagnostics, learner_diagnostics
from vcskill.agents.evaluation import evaluate_starts
from vcskill.agents.runlog import EpisodeRecord
from vcskill.env import PegInHoleEnv
from vcskill.rollout import Step, evaluation_starts
from vcskill.task import TaskConfig

EVAL_STARTS = 10
"""Fixed starts (tilt, offset) from the training range per periodic evaluation."""


class EpisodeCallback(Protocol):
    def on_episode_end(self, trainer, record: EpisodeRecord) -> None:
        """Episode ``record.episode`` ended; ``trainer.records[-1]`` is ``record``."""


class PeriodicEvaluation:
    """Deterministic evaluation every ``every`` episodes on EVAL_STARTS fixed starts, with diagnostics.

    An actor whose weights are bit-identical to the last evaluated ones (a frozen actor) is not
    rolled out again: its episodes are those of the last evaluation (each start is a fixed,
    reseeded, fresh start, so they are the same), and only the critic's diagnostics are new. A run
    frozen early spends most of its evaluation time there (110 episodes on the round 3D cell: 233 of
    549 s)."""

    def __init__(self, every: int, task: TaskConfig, gamma: float, out_dir: Path, starts: int | None = None):
        self.every, self.task, self.gamma = int(every), task, float(gamma)
        self.starts = evaluation_starts(task, EVAL_STARTS if starts is None else starts)
        self.diagnostics = Diagnostics(Path(out_dir) / DIAGNOSTICS_FILE)
        self._env: PegInHoleEnv | None = None
        self._last: tuple[dict, tuple] | None = None
        """(the actor's weights, the evaluation of them) of the last evaluation."""

    def on_episode_end(self, trainer, record: EpisodeRecord) -> None:
        if record.episode % self.every:
            return
        started = time.perf_counter()
        actor = {k: v.detach().clone() for k, v in trainer.model.policy.actor.state_dict().items()}
        if self._last is not None and _same_weights(self._last[0], actor):
            outcomes, first_obs, discounted = self._last[1]
        else:
            outcomes, first_obs, discounted = self.evaluate(trainer.deterministic_policy)
            self._last = (actor, (outcomes, first_obs, discounted))
        trainer.eval_time_s += time.perf_counter() - started
        record.eval_success = sum(o.success for o in outcomes) / len(outcomes)
        record.eval_return = float(np.mean([o.episode_return for o in outcomes]))
        row = learner_diagnostics(trainer, np.array(first_obs), discounted)
        self.diagnostics.write(row, trainer.model.logger)

    def evaluate(self, policy):
        """(outcomes, first observations, discounted returns) of ``policy`` from the fixed starts."""
        if self._env is None:
            self._env = PegInHoleEnv(self.task, on_overload="recover")
        first_obs, returns = [], []

        def add(step: Step) -> None:  # per episode: its first observation and discounted return
            if step.t == 0:
                first_obs.append(step.obs)
                returns.append(0)
            returns[-1] += self.gamma ** step.t * step.reward

        outcomes = evaluate_starts(policy, self._env, self.starts, on_step=add)
        return outcomes, first_obs, returns


def _same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


PLATEAU_LEVEL = 0.8
"""The plateau freeze acts only once the best evaluation reached this: below it a learner is still
finding the skill (the robust preset's runs sit at 0.3–0.5 before they learn)."""


class ActorFreeze:
    """Once a periodic evaluation reaches 1.0 (every start inserted), the actor's learning rate is 0.

    1.0 was chosen over 0.9 on tuning seeds 100–109 (10/10 seeds insert from every θ ∈ −3…3°
    against 9/10; docs/agents.md). SAC's entropy coefficient keeps its own rate.

    **The plateau freeze** (``plateau_patience`` > 0; runs before :class:`BestPolicy`, whose best it
    reads): once the best evaluation is ≥ PLATEAU_LEVEL and ``plateau_patience`` evaluations in a row
    since it fell below it, the actor (and its target) get the best evaluated weights back and the
    rate goes to 0. Its state is the records and the best policy, so a resumed run does the same."""

    def __init__(self, plateau_patience: int = 0):
        self.plateau_patience = int(plateau_patience)

    def on_episode_end(self, trainer, record: EpisodeRecord) -> None:
        if record.eval_success is None or trainer.model.actor_learning_rate <= 0:
            return
        if record.eval_success >= 1.0:
            trainer.model.actor_learning_rate = 0.0
        elif self.plateau_patience and self._plateaued(trainer):
            best = trainer.best
            actor = {k: v for k, v in best["weights"].items() if k.startswith(("actor.", "actor_target."))}
            trainer.model.policy.load_state_dict(actor, strict=False)
            trainer.model.actor_learning_rate = 0.0

    def _plateaued(self, trainer) -> bool:
        best = trainer.best
        if best is None or best["eval_success"] < PLATEAU_LEVEL:
            return False
        since = [r.eval_success for r in trainer.records if r.eval_success is not None and r.episode > best["episode"]]
        return len(since) >= self.plateau_patience and all(s < best["eval_success"] for s in since)


class BestPolicy:
    """The weights of the best periodic evaluation so far (the latest among ties): ``best`` holds
    episode, eval_success and weights."""

    def __init__(self, best: dict | None = None):
        self.best = best

    def on_episode_end(self, trainer, record: EpisodeRecord) -> None:
        if record.eval_success is None or (self.best is not None and record.eval_success < self.best["eval_success"]):
            return
        weights = {k: v.detach().clone() for k, v in trainer.model.policy.state_dict().items()}
        self.best = {"episode": record.episode, "eval_success": record.eval_success, "weights": weights}
