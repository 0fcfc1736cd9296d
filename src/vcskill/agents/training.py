"""The training loop: Algorithm 1 (DDPG with MGE and LPPR) and its baselines on SB3 learners.

:meth:`Trainer.run_episode` is Algorithm 1's episode, to be read beside the paper. Per episode:
the exploration mechanism starts its episode (MGE: R_fitting ← ∅); the env resets (after an
overload in ``on_overload="recover"`` mode its reset performs the LPPR recovery — not a learner
transition); then per step:

1. a_t from the mechanism: π^MPC(s_t) + noise for the first I episodes of an MGE method, else
   the learner's policy + N(0, σ²) (SAC: its own sample), clipped to [−1, 1];
2. execute; if LPPR did not act in this step (``info["lppr_active"]`` False; also not when the
   simulation failed), store (s_t, a_t, r_t, s_{t+1}) in R_DDPG and hand it to the mechanism
   (MGE: R_fitting, refit once full; ImR: imagined rollouts);
3. one SB3 gradient step (``model.train``) — from the first stored transition on.

Beyond the paper (the default preset; ``--preset paper`` turns each off, docs/agents.md): the
MPC's stored transitions are demonstrations for a behaviour-cloning term in the actor loss
(``vcskill.agents.cloning``), and so are the stored actor steps of every successful episode
(self-imitation); the actor is mirror-symmetric (``vcskill.agents.symmetry``) and explores with
σ = actor_noise_scale · noise_sigma.

Why our own loop instead of SB3's ``learn`` with ``_sample_action``/``_store_transition``
overrides: ``learn`` runs through a VecEnv that resets inside ``step`` (the LPPR recovery would
hide in the step that overloaded), its callbacks can only stop a run *before* the last
transition is stored, and a checkpoint taken inside it cannot capture the env between episodes.
Here episodes are explicit (``vcskill.rollout.rollout``), which makes Algorithm 1's episode logic
literal and resume exact. The SB3 pieces — networks, ``train``, replay buffer, save/load,
logger — are used unchanged.
"""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch as th

from vcskill.agents import checkpoint as ckpt
from vcskill.agents.algorithms import load_algorithm, make_algorithm, policy_actions
from vcskill.agents.cloning import DemoBuffer
from vcskill.agents.config import TrainConfig
from vcskill.agents.diagnostics import DIAGNOSTICS_FILE, Diagnostics, learner_diagnostics
from vcskill.agents.evaluation import evaluate_starts
from vcskill.agents.exploration import ActorExploration, ExplorationMechanism
from vcskill.agents.imr import ImaginationExploration, ImaginationRollouts
from vcskill.agents.mge import ModelGuidedExploration, exploration_model
from vcskill.agents.policy import POLICY_FILE
from vcskill.agents.runlog import (
    EpisodeRecord,
    episodes_to_eval_success,
    episodes_to_rolling_success,
    plot_learning_curve,
    rolling_success,
    write_csv,
)
from vcskill.env import LPPREventLog, PegInHoleEnv
from vcskill.errors import UsageError
from vcskill.files import atomic_write_text, atomic_write_with
from vcskill.registration import make_env
from vcskill.rollout import Start, Step, evaluation_starts, rollout

LOG_FILE = "episodes.csv"
CURVE_FILE = "learning_curve.png"
SUMMARY_FILE = "summary.json"
FINAL_POLICY_FILE = "final_policy.zip"
LPPR_FILE = "lppr_events.json"
TENSORBOARD_DIR = "tensorboard"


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
    """Steps by who chose the action: 'mpc' or 'actor'."""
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
        """Who chose the latest action: 'mpc' or 'actor'."""

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray:
        action, self.source = self.mechanism.act(obs, self.learner)
        self.stats.acted[self.source] += 1
        return action.astype(np.float32)


def make_exploration(config: TrainConfig, rng: np.random.Generator) -> ExplorationMechanism:
    """The exploration mechanism of ``config.method``: plain actor, MGE or ImR."""
    if config.mechanism == "mge":
        return ModelGuidedExploration(config.task, episodes=config.mge_episodes, model_n=config.model_n,
                                      horizon=config.mpc_horizon, min_stiffness=config.mpc_min_stiffness,
                                      settings=config.mpc_settings, eta_online=config.model_eta_online,
                                      upright_above_deg=config.mge_upright_above_deg,
                                      eta_optimistic=config.model_eta_optimistic, mpc_labels=config.mge_mpc_labels)
    if config.mechanism == "imr":
        return ImaginationExploration(ImaginationRollouts(
            config.task, length=config.imr_rollout_length, rollouts_per_step=config.imr_rollouts_per_step,
            start_window=config.imr_start_window, model_n=config.model_n, rng=rng,
            model=exploration_model(config.task, config.model_n) if config.imr_model == "exploration" else None,
        ))
    return ActorExploration()


class Trainer:
    """One run of Algorithm 1 (or a baseline), resumable at episode boundaries.

    Build with :meth:`fresh` or :meth:`from_checkpoint`; :meth:`run` trains to
    ``config.episodes``. Attributes: ``env`` (PegInHoleEnv inside an LPPREventLog), ``model``
    (the SB3 learner, its ``replay_buffer`` a MixedReplayBuffer), ``exploration`` (the
    mechanism: ActorExploration, ModelGuidedExploration or ImaginationExploration), ``records``.
    The trainer is the mechanisms' :class:`~vcskill.agents.exploration.Learner`.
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
        self._eval_env: PegInHoleEnv | None = None
        self._eval_starts = evaluation_starts(config.task, config.eval_starts)
        self.model.vcskill_config = config.to_dict()
        self.guide_starts: list[Start] = state.get("guide_starts", [])
        """Failed evaluation starts waiting to be run as guided episodes (mge_guide_failures)."""
        self.best: dict | None = state.get("best")
        """The best periodic evaluation so far: episode, eval_success and the policy's weights."""
        self.demos: DemoBuffer | None = state.get("demos")
        """Demonstrations for the actor's cloning term (None without it); the learner samples them."""
        self.model.demo_buffer = self.demos
        self.diagnostics = Diagnostics(out_dir / DIAGNOSTICS_FILE)

    # --- construction ---------------------------------------------------------------------
    @classmethod
    def fresh(cls, config: TrainConfig, out_dir: Path) -> Trainer:
        th.set_num_threads(1)
        env = LPPREventLog(make_env(config.robot or None, task=config.task, on_overload=config.on_overload))
        model = make_algorithm(config, env.observation_space, env.action_space,
                               _make_logger(out_dir, config.tensorboard))  # seeds numpy, random, torch
        seeds = np.random.SeedSequence(config.seed).spawn(3)  # children 0 and 1 as with spawn(2)
        state = dict(env=env, exploration=make_exploration(config, np.random.default_rng(seeds[1])),
                     noise_rng=np.random.default_rng(seeds[0]), records=[], next_episode=0, total_steps=0)
        if config.uses_cloning:
            state["demos"] = DemoBuffer(config.demo_buffer_size, env.observation_space.shape[0],
                                        env.action_space.shape[0], np.random.default_rng(seeds[2]))
        return cls(config, out_dir, model, state)

    @classmethod
    def from_checkpoint(cls, config: TrainConfig, out_dir: Path) -> Trainer:
        th.set_num_threads(1)
        folder = ckpt.latest_checkpoint(out_dir)
        if folder is None:
            raise RunDirError(f"{out_dir} has no complete checkpoint to resume from")
        model = load_algorithm(folder / "model.zip", config.algorithm, _make_logger(out_dir, config.tensorboard))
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
        sigma = self.config.noise_sigma if sigma is None else sigma
        if sigma > 0:
            action = action + (rng or self.noise_rng).normal(0.0, sigma, size=action.shape)
        return np.clip(action, -1.0, 1.0)

    def explore(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The learner's exploration action: μ(s) + noise (DDPG, TD3), or a SAC sample."""
        action = policy_actions(self.model, np.asarray(obs, dtype=np.float32)[None], deterministic=False)[0]
        if self.config.algorithm == "sac":
            return action
        return self.noisy(action, rng, self.config.actor_noise_scale * self.config.noise_sigma)

    def store_synthetic(self, obs, next_obs, action, reward, done) -> None:
        self.model.replay_buffer.add_synthetic(obs, next_obs, action, reward, done)

    def deterministic_policy(self, obs: np.ndarray) -> np.ndarray:
        """The noise-free policy (SAC: its mean action)."""
        return policy_actions(self.model, np.asarray(obs, dtype=np.float32)[None], deterministic=True)[0]

    # --- one episode of Algorithm 1 -----------------------------------------------------------
    def run_episode(self) -> EpisodeRecord:
        config, model = self.config, self.model
        buffer = model.replay_buffer
        episode = self.next_episode
        # a failed evaluation start waits while an LPPR recovery is due (the reset performs it)
        recovering = getattr(self.env.unwrapped, "recovery_pending", False)
        start = self.guide_starts.pop(0) if self.guide_starts and not recovering else None
        if start is None:
            self.exploration.on_episode_start(episode)  # MGE: R_fitting ← ∅
        else:
            self.exploration.on_episode_start(episode, guide=True)  # a failed evaluation start, guided
        if config.mechanism == "mge" and episode == config.mge_episodes and config.mge_warmup_steps:
            # the actor takes over: warm start it on the MPC's experience first
            model.train(gradient_steps=config.mge_warmup_steps, batch_size=config.batch_size)
        stats = EpisodeStats()
        behaviour = _Behaviour(self.exploration, self, stats)
        own_steps = []  # the actor's stored (s, a) of this episode: demonstrations if it succeeds

        def learn(step: Step) -> None:
            info = step.info
            stats.overloads += int(info["overload"])
            if info["lppr_active"] or info["sim_error"]:
                # u = [a, ε] was not the learner's action (eq. 20): no R_DDPG, no R_fitting
                stats.skipped += 1
                stats.lppr_events += int(info["lppr_active"])
                if buffer.size():  # the stored sequence breaks here (n-step returns stop at it)
                    buffer.timeouts[(buffer.pos - 1) % buffer.buffer_size] = True
            else:
                # an episode end without termination is a time-out (one-step targets: no change)
                buffer.add(step.obs[None], step.next_obs[None], step.action[None],
                           np.array([step.reward], dtype=np.float32), np.array([step.terminated]),
                           [{"TimeLimit.truncated": step.truncated and not step.terminated}])  # R_DDPG ∪ (s, a, r, s')
                stats.stored += 1
                if self.demos is not None and behaviour.source == "mpc":
                    self.demos.add(step.obs, step.action, "mpc")  # a stored MPC step is a demonstration
                elif self.demos is not None:
                    if config.bc_self_imitation:
                        own_steps.append((step.obs, step.action))
                    label = self.exploration.expert_label(step.obs) if config.mge_guide_labels else None
                    if label is not None:
                        self.demos.add(step.obs, label, "guide")  # the guide's answer to where the actor went
                    elif config.mge_mpc_labels:
                        self.demos.add(step.obs, self.exploration.plan(step.obs), "mpc")  # the MPC's answer
                stats.synthetic += self.exploration.on_stored(step.obs, step.action, step.next_obs, self)
            if buffer.size() >= config.train_starts:
                model.train(gradient_steps=config.gradient_steps, batch_size=config.batch_size)  # critic, actor
            model.num_timesteps += 1
            self.total_steps += 1

        outcome = rollout(self.env, behaviour, start, seed=config.seed if episode == 0 else None, on_step=learn)
        stats.lppr_events += int("lppr_event" in outcome.reset_info)  # the recovery at this reset
        model._episode_num += 1
        if outcome.success:
            for s, a in own_steps:  # self-imitation: the actor's own success joins the demonstrations
                self.demos.add(s, a, "self")
        record = EpisodeRecord(
            episode=episode + 1, episode_return=outcome.episode_return, length=outcome.steps,
            success=outcome.success, overloads=stats.overloads, lppr_events=stats.lppr_events,
            action_source="mpc" if stats.acted["mpc"] else "actor", mpc_steps=stats.acted["mpc"],
            actor_steps=stats.acted["actor"],
            stored=stats.stored, skipped=stats.skipped, synthetic=stats.synthetic, start=outcome.start_kind,
            out_of_workspace=bool(outcome.final_info["out_of_workspace"]), total_steps=self.total_steps,
        )
        if config.eval_every and (episode + 1) % config.eval_every == 0:
            started = time.perf_counter()
            outcomes, first_obs, discounted = self.evaluate()
            self.eval_time_s += time.perf_counter() - started
            record.eval_success = sum(o.success for o in outcomes) / len(outcomes)
            record.eval_return = float(np.mean([o.episode_return for o in outcomes]))
            row = learner_diagnostics(self, record, np.array(first_obs), discounted)
            self.diagnostics.write(row, self.model.logger)
            consolidated = model.actor_learning_rate != config.actor_learning_rate  # cut once already
            if config.consolidate_lr_factor < 1 and not consolidated and self._learned(record):
                model.actor_learning_rate *= config.consolidate_lr_factor  # learned: move the actor slower
            if config.mge_guide_failures and episode + 1 >= config.mge_episodes:
                failed = [start for start, o in zip(self._eval_starts, outcomes, strict=True) if not o.success]
                self.guide_starts = failed[:config.mge_guide_failures]  # demonstrated where the actor fails
            if config.keep_best_policy and (self.best is None or record.eval_success >= self.best["eval_success"]):
                # selected on the training-range starts (never on Table II's); the latest among ties
                weights = {k: v.detach().clone() for k, v in model.policy.state_dict().items()}
                self.best = {"episode": record.episode, "eval_success": record.eval_success, "weights": weights}
        self.next_episode += 1
        self.records.append(record)
        self._log(record)
        return record

    def _learned(self, record: EpisodeRecord) -> bool:
        """The last consolidate_after periodic evaluations (this one included) all reached the threshold."""
        evals = [r.eval_success for r in self.records if r.eval_success is not None] + [record.eval_success]
        recent = evals[-self.config.consolidate_after:]
        return len(recent) == self.config.consolidate_after and min(recent) >= self.config.consolidate_threshold

    def evaluate(self):
        """Deterministic episodes on the fixed starts (own env: training is not disturbed):
        (outcomes, first observations, discounted returns), the last two for the Q diagnostics."""
        if self._eval_env is None:
            self._eval_env = PegInHoleEnv(self.config.task, on_overload="recover")
        gamma = self.config.gamma
        first_obs, returns = [], []

        def add(step: Step) -> None:  # per episode: its first observation and discounted return
            if step.t == 0:
                first_obs.append(step.obs)
                returns.append(0)
            returns[-1] += gamma ** step.t * step.reward

        outcomes = evaluate_starts(self.deterministic_policy, self._eval_env, self._eval_starts, on_step=add)
        return outcomes, first_obs, returns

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
        return dict(version=2, config=self.config.to_dict(), env=self.env, exploration=self.exploration,
                    noise_rng=self.noise_rng, records=self.records,
                    next_episode=self.next_episode, total_steps=self.total_steps, wall_time_s=self.wall_time_s,
                    eval_time_s=self.eval_time_s, demos=self.demos, best=self.best, guide_starts=self.guide_starts)

    def checkpoint(self) -> Path:
        return ckpt.save_checkpoint(self.out_dir, self.next_episode, self.model, self.state())

    def save_policy(self) -> Path:
        path = self.out_dir / POLICY_FILE
        atomic_write_with(path, lambda tmp: self.model.save(tmp), suffix=".zip")
        return path

    # --- the run ----------------------------------------------------------------------------
    def run(self, *, progress: bool = False, callback=None, plot: bool = True) -> RunResult:
        """Train to ``config.episodes``; ``callback(trainer, record)`` after each episode may
        return False to stop early (as an interruption would, after the latest checkpoint)."""
        from tqdm import tqdm

        config = self.config
        write_csv(self.out_dir / LOG_FILE, self.records)  # a resumed run drops rows past its checkpoint
        self.diagnostics.keep_until(self.next_episode)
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
                write_csv(self.out_dir / LOG_FILE, self.records)
                if self.next_episode % config.checkpoint_every == 0 or self.next_episode == config.episodes:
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
                                mge_episodes=config.mge_episodes if config.mechanism == "mge" else 0)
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
    return TrainConfig.from_toml(path.read_text(), source=str(path))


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
