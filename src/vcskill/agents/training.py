"""The training loop: Algorithm 1 (DDPG with MGE and LPPR) and its baselines on SB3 learners.

:meth:`Trainer.run_episode` is Algorithm 1's episode, to be read beside the paper. Per episode:
the exploration mechanism starts its episode (MGE: R_fitting ← ∅); the env resets (after an
overload in ``on_overload="recover"`` mode its reset performs the LPPR recovery — not a learner
transition); then per step (:meth:`Trainer._learn`):

1. a_t from the mechanism: the guide's action + noise for the first I episodes of an MGE method,
   else the learner's policy + N(0, σ²) (SAC: its own sample), clipped to [−1, 1];
2. execute; if LPPR did not act in this step (``info["lppr_active"]`` False; also not when the
   simulation failed), store (s_t, a_t, r_t, s_{t+1}) in R_DDPG and hand it to the mechanism
   (MGE: R_fitting, refit once full; ImR: imagined rollouts);
3. one gradient step (``model.train``) — from the first stored transition on.

After the episode the callbacks run (``vcskill.agents.callbacks``): the periodic evaluation with
its diagnostics, the actor freeze, the best policy. Beyond the paper (the default preset; docs/agents.md):
the guide's stored transitions are demonstrations for a behaviour-cloning term in the actor loss
(``vcskill.agents.cloning``), and so are the stored actor steps of every successful episode
(self-imitation) and the upright guide's labels of the actor's states (DAgger); the actor is
mirror-symmetric (``vcskill.agents.symmetry``) and explores with σ = actor_noise_scale · noise_sigma.

Why our own loop instead of SB3's ``learn`` with ``_sample_action``/``_store_transition``
overrides: ``learn`` runs through a VecEnv that resets inside ``step`` (the LPPR recovery would
hide in the step that overloaded), its callbacks can only stop a run *before* the last
transition is stored, and a checkpoint taken inside it cannot capture the env between episodes.
Here episodes are explicit (``vcskill.rollout.rollout``), which makes Algorithm 1's episode logic
literal and resume exact. The SB3 pieces — networks, replay buffer, save/load, logger — are used
unchanged.
"""

from __future__ import annotations

import json
import shutil
import time
import tomllib
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch as th

from vcskill.agents import checkpoint as ckpt
from vcskill.agents.algorithms import load_algorithm, make_algorithm, policy_actions
from vcskill.agents.callbacks import ActorFreeze, BestPolicy, EpisodeCallback, PeriodicEvaluation
from vcskill.agents.cloning import DemoBuffer
from vcskill.agents.config import FLAT_KEYS, ConfigError, TrainConfig, upgrade_saved
from vcskill.agents.exploration import ActorExploration, ExplorationMechanism
from vcskill.agents.imr import ImaginationExploration, ImaginationRollouts
from vcskill.agents.mge import ModelGuidedExploration, make_guide
from vcskill.agents.policy import POLICY_FILE
from vcskill.agents.runlog import (
    EpisodeRecord,
    cells_to_csv,
    episodes_to_eval_success,
    episodes_to_rolling_success,
    plot_learning_curve,
    rolling_success,
    write_csv,
)
from vcskill.env import LPPREventLog
from vcskill.errors import UsageError
from vcskill.files import atomic_write_text, atomic_write_with
from vcskill.registration import make_env
from vcskill.rollout import Step, rollout
from vcskill.safety import overridden

LOG_FILE = "episodes.csv"
CELLS_FILE = "cells.csv"
"""Per episode: the start and the cell its reset drew (runlog.cells_to_csv)."""
CURVE_FILE = "learning_curve.png"
SUMMARY_FILE = "summary.json"
FINAL_POLICY_FILE = "final_policy.zip"
LPPR_FILE = "lppr_events.json"
TENSORBOARD_DIR = "tensorboard"
DEMO_BUFFER_SIZE = 20000
"""Capacity of the FIFO demo buffer: more than the 11 000 steps of a 110-episode run."""


class RunDirError(UsageError):
    """The output or resume folder cannot be used (it holds another run, or is not a run)."""


@dataclass
class RunResult:
    """What a call to ``train`` / ``resume`` produced."""

    out_dir: Path
    config: TrainConfig
    records: list[EpisodeRecord]
    completed: bool
    """All ``config.episodes`` episodes ran (False: stopped by the callback)."""
    wall_time_s: float
    """Wall time of the training loop in this process (setup and final outputs excluded)."""
    eval_time_s: float = 0.0
    """Part of ``wall_time_s`` spent in periodic deterministic evaluations."""
    policy_path: Path | None = None
    log_path: Path | None = None
    curve_path: Path | None = None
    episodes_to_90_rolling: int | None = None
    """First episode whose 10-episode window of training success reached 90 %."""
    episodes_to_90_eval: int | None = None
    """First episode after which the deterministic evaluation reached 90 % (needs eval_every)."""
    extra: dict = field(default_factory=dict)


def _make_logger(out_dir: Path, tensorboard: bool):
    from stable_baselines3.common.logger import Logger, configure

    if not tensorboard:
        return Logger(folder=None, output_formats=[])
    return configure(str(out_dir / TENSORBOARD_DIR), ["tensorboard"])


@dataclass
class EpisodeStats:
    """The bookkeeping of one training episode (what the per-episode CSV row reports)."""

    acted: Counter = field(default_factory=Counter)
    """Steps by who chose the action: 'mpc' (the guide) or 'actor'."""
    stored: int = 0
    skipped: int = 0
    synthetic: int = 0
    overloads: int = 0
    lppr_events: int = 0


class _Behaviour:
    """The controller of a training episode: whatever the exploration mechanism chooses, counted."""

    def __init__(self, mechanism: ExplorationMechanism, learner: Trainer, stats: EpisodeStats):
        self.mechanism, self.learner, self.stats = mechanism, learner, stats
        self.source = ""
        """Who chose the latest action: 'mpc' (the guide) or 'actor'."""

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        action, self.source = self.mechanism.act(obs, self.learner)
        self.stats.acted[self.source] += 1
        return action.astype(np.float32)


class DemoCollector:
    """What counts as a demonstration for the cloning term: a stored step the guide acted in; the
    guide's DAgger label of a stored actor state; with self-imitation, the stored actor steps of a
    successful episode (added when it ends)."""

    def __init__(self, demos: DemoBuffer, exploration: ExplorationMechanism, self_imitation: bool):
        self.demos, self.exploration, self.self_imitation = demos, exploration, self_imitation
        self.own_steps: list = []
        self.escaped = False
        """The stall escape acted in this episode: a success is then not the actor's own."""

    def on_stored(self, step: Step, source: str) -> None:
        if source == "mpc":
            self.demos.add(step.obs, step.action, "mpc")
            return
        if self.self_imitation:
            self.own_steps.append((step.obs, step.action))
        label = self.exploration.expert_label(step.obs)
        if label is not None:
            self.demos.add(step.obs, label, "guide")  # the guide's answer to where the actor went

    def on_escape(self) -> None:
        """The stall escape pushed in place of the learner in this episode."""
        self.escaped = True

    def on_episode_end(self, success: bool) -> None:
        if success and not self.escaped:  # self-imitation: the actor's own success joins the demonstrations
            for s, a in self.own_steps:
                self.demos.add(s, a, "self")
        self.own_steps, self.escaped = [], False


def make_exploration(config: TrainConfig, rng: np.random.Generator) -> ExplorationMechanism:
    """The exploration mechanism of ``config.method``: plain actor, MGE or ImR."""
    if config.mechanism == "mge":
        guide = make_guide(config.task, config.guide.planner, config.guide.eta, config.guide.upright_above_deg,
                           search=config.guide.search, model=config.guide.model,
                           upright_until_depth_mm=config.guide.upright_until_depth_mm)
        return ModelGuidedExploration(guide, episodes=config.guide.episodes)
    if config.mechanism == "imr":
        return ImaginationExploration(ImaginationRollouts(config.task, length=config.imr.rollout_length, rng=rng))
    return ActorExploration()


def make_callbacks(config: TrainConfig, out_dir: Path, next_episode: int = 0, best: dict | None = None
                   ) -> list[EpisodeCallback]:
    """The callbacks of ``config.run``, in the order they run (a resumed run: from ``next_episode``)."""
    if not config.run.eval_every:
        return []
    run = config.run
    evaluation = PeriodicEvaluation(run.eval_every, config.task, config.learner.gamma, out_dir)
    evaluation.diagnostics.keep_until(next_episode)  # a resumed run drops rows past its checkpoint
    callbacks: list[EpisodeCallback] = [evaluation]
    if run.freeze_actor:
        callbacks.append(ActorFreeze(run.plateau_patience))
    if run.keep_best_policy:
        callbacks.append(BestPolicy(best))
    return callbacks


class Trainer:
    """One run of Algorithm 1 (or a baseline), resumable at episode boundaries.

    Build with :meth:`fresh` or :meth:`from_checkpoint`; :meth:`run` trains to
    ``config.episodes``. Attributes: ``env`` (PegInHoleEnv inside an LPPREventLog), ``model``
    (the SB3 learner, its ``replay_buffer`` a MixedReplayBuffer), ``exploration`` (the
    mechanism: ActorExploration, ModelGuidedExploration or ImaginationExploration), ``callbacks``,
    ``records``. The trainer is the mechanisms' :class:`~vcskill.agents.exploration.Learner`.
    """

    def __init__(self, config: TrainConfig, out_dir: Path, model, state: dict):
        self.config = config
        self.out_dir = out_dir
        self.model = model
        self.env: LPPREventLog = state["env"]
        self.exploration: ExplorationMechanism = state["exploration"]
        self.noise_rng: np.random.Generator = state["noise_rng"]
        self.records: list[EpisodeRecord] = state["records"]
        self.next_episode: int = state["next_episode"]
        self.total_steps: int = state["total_steps"]
        self.wall_time_s: float = state.get("wall_time_s", 0.0)
        self.eval_time_s: float = state.get("eval_time_s", 0.0)
        self.model.vcskill_config = config.to_dict()
        self.callbacks = make_callbacks(config, out_dir, self.next_episode, state.get("best"))
        self.demos: DemoBuffer | None = state.get("demos")
        """Demonstrations for the actor's cloning term (None without it); the learner samples them."""
        self.model.demo_buffer = self.demos
        self.demo_collector = (DemoCollector(self.demos, self.exploration, config.cloning.self_imitation)
                               if self.demos is not None else None)

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def fresh(cls, config: TrainConfig, out_dir: Path) -> Trainer:
        th.set_num_threads(1)
        env = LPPREventLog(make_env(config.robot or None, task=config.task, on_overload=config.on_overload))
        model = make_algorithm(config, env.observation_space, env.action_space,
                               _make_logger(out_dir, config.run.tensorboard))  # seeds numpy, random, torch
        seeds = np.random.SeedSequence(config.seed).spawn(3)  # children 0 and 1 as with spawn(2)
        state = dict(env=env, exploration=make_exploration(config, np.random.default_rng(seeds[1])),
                     noise_rng=np.random.default_rng(seeds[0]), records=[], next_episode=0, total_steps=0)
        if config.uses_cloning:
            state["demos"] = DemoBuffer(DEMO_BUFFER_SIZE, env.observation_space.shape[0],
                                        env.action_space.shape[0], np.random.default_rng(seeds[2]))
        return cls(config, out_dir, model, state)

    @classmethod
    def from_checkpoint(cls, config: TrainConfig, out_dir: Path) -> Trainer:
        th.set_num_threads(1)
        folder = ckpt.latest_checkpoint(out_dir)
        if folder is None:
            raise RunDirError(f"{out_dir} has no complete checkpoint to resume from")
        model = load_algorithm(folder / "model.zip", config.algorithm, _make_logger(out_dir, config.run.tensorboard))
        model.load_replay_buffer(folder / "replay_buffer.pkl")
        state = ckpt.load_state(folder)
        saved = TrainConfig.from_dict(state["config"])
        if saved.replace(episodes=config.episodes) != config:
            raise RunDirError(f"{out_dir}/{ckpt.CONFIG_FILE} does not match the config of its checkpoint")
        trainer = cls(config, out_dir, model, state)
        ckpt.restore_rng(state["rng"])  # last: loading the SB3 zip reseeded the global RNGs
        return trainer

    # --- the Learner the mechanisms act through ---------------------------------------------
    def noisy(self, action: np.ndarray, rng: np.random.Generator | None = None, sigma: float | None = None
              ) -> np.ndarray:
        sigma = self.config.learner.noise_sigma if sigma is None else sigma
        if sigma > 0:
            action = action + (rng or self.noise_rng).normal(0.0, sigma, size=action.shape)
        return np.clip(action, -1.0, 1.0)

    def explore(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The learner's exploration action: μ(s) + noise (DDPG, TD3), or a SAC sample."""
        action = policy_actions(self.model, np.asarray(obs, dtype=np.float32)[None], deterministic=False)[0]
        if self.config.algorithm == "sac":
            return action
        learner = self.config.learner
        return self.noisy(action, rng, learner.actor_noise_scale * learner.noise_sigma)

    def store_synthetic(self, obs, next_obs, action, reward, done) -> None:
        self.model.replay_buffer.add_synthetic(obs, next_obs, action, reward, done)

    def deterministic_policy(self, obs: np.ndarray) -> np.ndarray:
        """The noise-free policy (SAC: its mean action)."""
        return policy_actions(self.model, np.asarray(obs, dtype=np.float32)[None], deterministic=True)[0]

    # --- one episode of Algorithm 1 -----------------------------------------------------------
    def run_episode(self) -> EpisodeRecord:
        """One training episode (act → step → store → update per step), then the callbacks."""
        episode = self.next_episode
        self.exploration.on_episode_start(episode)  # MGE: R_fitting ← ∅
        stats = EpisodeStats()
        behaviour = _Behaviour(self.exploration, self, stats)
        outcome = rollout(self.env, behaviour, None, seed=self.config.seed if episode == 0 else None,
                          on_step=lambda step: self._learn(step, behaviour.source, stats))
        stats.lppr_events += int("lppr_event" in outcome.reset_info)  # the recovery at this reset
        if self.demo_collector is not None:
            self.demo_collector.on_episode_end(outcome.success)
        record = EpisodeRecord(
            episode=episode + 1, episode_return=outcome.episode_return, length=outcome.steps,
            success=outcome.success, overloads=stats.overloads, lppr_events=stats.lppr_events,
            action_source="mpc" if stats.acted["mpc"] else "actor", mpc_steps=stats.acted["mpc"],
            actor_steps=stats.acted["actor"], stored=stats.stored, skipped=stats.skipped,
            synthetic=stats.synthetic, start=outcome.start_kind,
            out_of_workspace=bool(outcome.final_info["out_of_workspace"]), total_steps=self.total_steps,
            cell={"angle_deg": outcome.angle_deg, **outcome.reset_info.get("cell", {})},
        )
        self.next_episode += 1
        self.records.append(record)
        for callback in self.callbacks:  # evaluation and diagnostics, the freeze, the best policy
            callback.on_episode_end(self, record)
        self._log(record)
        return record

    def _learn(self, step: Step, source: str, stats: EpisodeStats) -> None:
        """Algorithm 1 after executing a_t: store the transition unless LPPR or the stall escape acted, then
        one update."""
        stats.overloads += int(step.info["overload"])
        if overridden(step.info) or step.info["sim_error"]:  # not the learner's action: no R_DDPG, no R_fitting
            stats.skipped += 1
            stats.lppr_events += int(step.info["lppr_active"])
            if step.info.get("stall_escape", False) and self.demo_collector is not None:
                self.demo_collector.on_escape()
        else:
            # an episode end without termination is a time-out: SB3 bootstraps through it
            self.model.replay_buffer.add(
                step.obs[None], step.next_obs[None], step.action[None], np.array([step.reward], dtype=np.float32),
                np.array([step.terminated]), [{"TimeLimit.truncated": step.truncated and not step.terminated}])
            stats.stored += 1
            if self.demo_collector is not None:
                self.demo_collector.on_stored(step, source)
            stats.synthetic += self.exploration.on_stored(step.obs, step.action, step.next_obs, self)
        if self.model.replay_buffer.size():
            self.model.train(gradient_steps=1, batch_size=self.config.learner.batch_size)  # critic, actor
        self.total_steps += 1

    @property
    def best(self) -> dict | None:
        """The best periodic evaluation so far (episode, eval_success, the policy's weights), or None."""
        keeper = next((c for c in self.callbacks if isinstance(c, BestPolicy)), None)
        return keeper.best if keeper is not None else None

    def _log(self, record: EpisodeRecord) -> None:
        logger = self.model.logger
        logger.record("episode/return", record.episode_return)
        logger.record("episode/length", record.length)
        logger.record("episode/success", float(record.success))
        logger.record("episode/overloads", record.overloads)
        logger.record("episode/lppr_events", record.lppr_events)
        logger.record("episode/mpc_steps", record.mpc_steps)
        logger.record("rollout/success_rate_10", float(rolling_success(self.records)[-1]))
        if record.eval_success is not None:
            logger.record("eval/success_rate", record.eval_success)
            logger.record("eval/mean_return", record.eval_return)
        logger.dump(step=self.total_steps)

    # --- persistence ------------------------------------------------------------------------
    def state(self) -> dict:
        return dict(version=3, config=self.config.to_dict(), env=self.env, exploration=self.exploration,
                    noise_rng=self.noise_rng, records=self.records,
                    next_episode=self.next_episode, total_steps=self.total_steps, wall_time_s=self.wall_time_s,
                    eval_time_s=self.eval_time_s, demos=self.demos, best=self.best)

    def checkpoint(self) -> Path:
        return ckpt.save_checkpoint(self.out_dir, self.next_episode, self.model, self.state())

    def save_policy(self) -> Path:
        path = self.out_dir / POLICY_FILE
        atomic_write_with(path, lambda tmp: self.model.save(tmp), suffix=".zip")
        return path

    def _write_logs(self) -> None:
        write_csv(self.out_dir / LOG_FILE, self.records)
        atomic_write_text(self.out_dir / CELLS_FILE, cells_to_csv(self.records))

    # --- the run ----------------------------------------------------------------------------
    def run(self, *, progress: bool = False, callback=None, plot: bool = True) -> RunResult:
        """Train to ``config.episodes``; ``callback(trainer, record)`` after each episode may
        return False to stop early (as an interruption would, after the latest checkpoint)."""
        from tqdm import tqdm

        config = self.config
        self._write_logs()  # a resumed run drops rows past its checkpoint
        bar = tqdm(total=config.episodes, initial=self.next_episode, desc=config.method, unit="ep",
                   disable=not progress, dynamic_ncols=True)
        completed = True
        started = time.perf_counter()
        segment_start = self.wall_time_s
        eval_before = self.eval_time_s
        try:
            while self.next_episode < config.episodes:
                record = self.run_episode()
                self.wall_time_s = segment_start + time.perf_counter() - started
                self._write_logs()
                if self.next_episode % config.run.checkpoint_every == 0 or self.next_episode == config.episodes:
                    self.checkpoint()
                bar.update(1)
                bar.set_postfix(OrderedDict(
                    ret=f"{record.episode_return:.2f}", success=int(record.success),
                    rolling=f"{rolling_success(self.records)[-1]:.0%}",
                    overloads=sum(r.overloads for r in self.records)))
                if callback is not None and callback(self, record) is False:
                    completed = False
                    break
        finally:
            bar.close()
            self.model.logger.close()
        loop_time = time.perf_counter() - started
        result = RunResult(out_dir=self.out_dir, config=config, records=list(self.records), completed=completed,
                           wall_time_s=loop_time, eval_time_s=self.eval_time_s - eval_before,
                           log_path=self.out_dir / LOG_FILE,
                           episodes_to_90_rolling=episodes_to_rolling_success(self.records),
                           episodes_to_90_eval=episodes_to_eval_success(self.records))
        if completed:
            self._finish(result, plot)
        return result

    def _finish(self, result: RunResult, plot: bool) -> None:
        config = self.config
        if self.best is not None:
            # the last policy stays available; the run delivers its best-evaluated one
            atomic_write_with(self.out_dir / FINAL_POLICY_FILE, lambda tmp: self.model.save(tmp), suffix=".zip")
            self.model.policy.load_state_dict(self.best["weights"])
            result.extra["policy_episode"] = self.best["episode"]
            result.extra["policy_eval_success"] = self.best["eval_success"]
        result.policy_path = self.save_policy()
        if plot:
            result.curve_path = self.out_dir / CURVE_FILE
            plot_learning_curve(result.curve_path, self.records, f"{config.method}, seed {config.seed}",
                                mge_episodes=config.guide.episodes if config.mechanism == "mge" else 0)
        events = [dict(e) for e in self.env.events]  # a remote robot keeps its own
        atomic_write_text(self.out_dir / LPPR_FILE, json.dumps(events))
        summary = {
            "method": config.method, "seed": config.seed, "episodes": len(self.records),
            "total_steps": self.total_steps, "wall_time_s": self.wall_time_s, "eval_time_s": self.eval_time_s,
            "successes": sum(r.success for r in self.records),
            "overloads": sum(r.overloads for r in self.records),
            "lppr_events": sum(r.lppr_events for r in self.records),
            "episodes_to_90_rolling": result.episodes_to_90_rolling,
            "episodes_to_90_eval": result.episodes_to_90_eval,
            "policy": POLICY_FILE, "log": LOG_FILE, "curve": CURVE_FILE if plot else None,
            "policy_episode": self.best["episode"] if self.best else len(self.records),
            "policy_eval_success": self.best["eval_success"] if self.best else None,
        }
        atomic_write_text(self.out_dir / SUMMARY_FILE, json.dumps(summary, indent=2) + "\n")


# --- entry points -----------------------------------------------------------------------------
def _check_new_out_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise RunDirError(f"--out {out_dir} exists and is not a folder")
    if out_dir.is_dir() and any(out_dir.iterdir()):
        hint = f"; continue it with --resume {out_dir}" if ckpt.is_run_dir(out_dir) else ""
        raise RunDirError(f"{out_dir} is not empty (it would be overwritten){hint}")


def train(config: TrainConfig, out_dir: str | Path, *, progress: bool = False, callback=None,
          plot: bool = True) -> RunResult:
    """Train from scratch into ``out_dir`` (must be absent or empty). See :class:`Trainer`.run."""
    if not isinstance(config, TrainConfig):
        raise TypeError(f"config must be a TrainConfig, got {type(config).__name__}")
    out_dir = Path(out_dir)
    _check_new_out_dir(out_dir)
    existed = out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        trainer = Trainer.fresh(config, out_dir)
        atomic_write_text(out_dir / ckpt.CONFIG_FILE, config.to_toml())
    except BaseException:
        # nothing was trained: leave the folder as we found it (absent or empty)
        shutil.rmtree(out_dir, ignore_errors=True)
        if existed:
            out_dir.mkdir(parents=True, exist_ok=True)
        raise
    return trainer.run(progress=progress, callback=callback, plot=plot)


def read_run_config(run_dir: str | Path) -> TrainConfig:
    """The config of a run folder (its config.toml)."""
    run_dir = Path(run_dir)
    if (run_dir / ckpt.CONFIG_FILE).is_file() and (run_dir / LOG_FILE).is_file() and not ckpt.is_run_dir(run_dir):
        raise RunDirError(f"{run_dir} has no complete checkpoint yet (stopped before the first one); "
                          "start it again in a new folder")
    if not ckpt.is_run_dir(run_dir):
        raise RunDirError(f"{run_dir} is not a vcskill training run (it needs {ckpt.CONFIG_FILE} and a "
                          f"complete checkpoint under {ckpt.CHECKPOINTS}/)")
    path = run_dir / ckpt.CONFIG_FILE
    try:
        document = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("config", f"{path} is not valid TOML: {exc}") from None
    if any(key in FLAT_KEYS for key in document):
        raise RunDirError(f"{run_dir} was written by a vcskill before the grouped config (issue 19): its "
                          "checkpoints cannot be resumed; its policy.zip still loads (vcskill evaluate)")
    return TrainConfig.from_dict(upgrade_saved(document))


def resume(run_dir: str | Path, *, episodes: int | None = None, progress: bool = False, callback=None,
           plot: bool = True) -> RunResult:
    """Continue a run from its latest checkpoint, to its own ``episodes`` or to ``episodes``.

    With the same seed the result equals the uninterrupted run's: the replay buffer, optimizer
    states, RNG states, env and model buffers are restored from the checkpoint.
    """
    run_dir = Path(run_dir)
    config = read_run_config(run_dir)
    done = ckpt.load_state(ckpt.latest_checkpoint(run_dir))["next_episode"]
    if episodes is not None:
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < done:
            raise RunDirError(f"episodes: the run has {done} episodes already; got {episodes!r}")
        config = config.replace(episodes=episodes)
    trainer = Trainer.from_checkpoint(config, run_dir)
    if episodes is not None:
        atomic_write_text(run_dir / ckpt.CONFIG_FILE, config.to_toml())
    return trainer.run(progress=progress, callback=callback, plot=plot)
