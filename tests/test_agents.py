"""The learning agents: paper hyperparameters, Algorithm 1's MGE phase and LPPR filtering, ImR,
checkpoints and resume, the `vcskill train` / `vcskill evaluate` commands. Tiny runs only."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vcskill.agents import (
    METHODS,
    EpisodeRecord,
    ImaginationRollouts,
    TrainConfig,
    Trainer,
    episodes_to_rolling_success,
    load_config,
    load_policy,
    read_csv,
    resume,
    synthetic_reward,
    train,
)
from vcskill.agents.algorithms import load_algorithm, make_algorithm
from vcskill.agents.checkpoint import latest_checkpoint
from vcskill.agents.config import merge_changes
from vcskill.agents.mge import MPCGuide
from vcskill.cli import main
from vcskill.cli.evaluate import parse_angles
from vcskill.env import PegInHoleEnv
from vcskill.errors import UsageError
from vcskill.models import KalmanLocalModel
from vcskill.task import ConfigError, TaskConfig, denormalize_action

SHORT = TaskConfig(max_steps=12)
"""Episodes of at most 12 steps keep every run here to a second or two."""


def tiny(method: str, **changes) -> TrainConfig:
    """A short run; ``changes`` are top-level fields or whole tables (``guide={"episodes": 2}``)."""
    base = {"method": method, "episodes": 3, "seed": 0, "task": SHORT, "guide": {"episodes": 1},
            "run": {"tensorboard": False, "checkpoint_every": 2}}
    return TrainConfig.from_dict(merge_changes(base, changes))


def record_steps(env: PegInHoleEnv) -> list[dict]:
    """Wrap env.reset/step to log every transition the env executes."""
    log: list[dict] = []
    reset, step = env.reset, env.step
    current = {}

    def logged_reset(**kwargs):
        obs, info = reset(**kwargs)
        current["obs"] = obs
        log.append({"reset": True, "obs": obs.copy(), "start": info.get("start")})
        return obs, info

    def logged_step(action):
        obs = current["obs"]
        next_obs, reward, terminated, truncated, info = step(action)
        log.append({"reset": False, "obs": obs.copy(), "action": np.array(action, dtype=np.float32),
                    "next_obs": next_obs.copy(), "reward": reward, "lppr": info["lppr_active"],
                    "overload": info["overload"], "sim_error": info["sim_error"], "terminated": terminated})
        current["obs"] = next_obs
        return next_obs, reward, terminated, truncated, info

    env.reset, env.step = logged_reset, logged_step
    return log


def without_checkpoints(trainer: Trainer) -> Trainer:
    """The wrapped env of record_steps does not pickle; these tests do not resume."""
    trainer.checkpoint = lambda: None
    return trainer


def steps_of(log):
    return [e for e in log if not e["reset"]]


# --- configuration --------------------------------------------------------------------------
def test_defaults_are_the_papers_hyperparameters():
    from vcskill.planning.settings import PLANNERS

    c = TrainConfig()
    learner = c.learner
    assert (learner.actor_learning_rate, learner.critic_learning_rate) == (3e-4, 1e-4)
    assert learner.net_arch == (64, 64) and learner.buffer_size == 9000 and learner.batch_size == 100
    assert learner.noise_sigma == pytest.approx(0.1 * 2.0)  # 10 % of the normalized range [-1, 1]
    assert c.guide.episodes == 10 and all(p.model_n == 5 and p.horizon == 1 for p in PLANNERS.values())
    assert c.episodes == 110 and set(METHODS) >= {"ddpg", "mge", "imr", "td3", "sac", "mge-td3", "mge-sac"}


def test_toml_round_trip_and_typed_errors(tmp_path):
    config = TrainConfig.from_dict({"method": "imr-td3", "seed": 7, "learner": {"net_arch": [32, 16]},
                                    "imr": {"ratio": 0.25},
                                    "task": {"friction": 0.3, "reward_weights": [1.0, 0.5, 0.1]}})
    assert TrainConfig.from_toml(config.to_toml()) == config
    path = tmp_path / "c.toml"
    path.write_text(config.to_toml())
    assert load_config(path, changes={"seed": 9}) == config.replace(seed=9)

    cases = {
        'episodes = "ten"': "episodes",
        "episodez = 3": "episodez",
        'method = "ppo"': "method",
        "[imr]\nratio = 1.0": "imr.ratio",
        "[learner]\nnet_arch = 64": "learner.net_arch",
        "[learner]\nnet = 64": "learner.net",
        "[run]\neval_every = -1": "run.eval_every",
        '[guide]\neta = "sometimes"': "guide.eta",
        "[task]\nfriction = -1": "task.friction",
        "[task]\nmax_steps = 1.5": "task.max_steps",
        "[task]\nholes = 2": "task.holes",
        "episodes = = 3": "config",
    }
    for text, name in cases.items():
        with pytest.raises(ConfigError) as info:
            TrainConfig.from_toml(text)
        assert info.value.field_name == name, text
        assert str(info.value).startswith(name)


def test_a_config_of_the_flat_form_names_the_new_place_of_each_field():
    text = "bc_weight = 0.2\nmge_episodes = 4\nn_step_returns = 3\neval_every = 5\n"
    with pytest.raises(ConfigError) as info:
        TrainConfig.from_toml(text)
    message = str(info.value)
    for old, new in (("bc_weight", "cloning.weight"), ("mge_episodes", "guide.episodes"),
                     ("eval_every", "run.eval_every"), ("n_step_returns", "removed")):
        assert f"{old} -> {new}" in message, message
    with pytest.raises(ConfigError, match="planner"):
        TrainConfig.from_toml("[task]\neta = [0.9, 0.9, 0.9]")  # η is the planner's now


def test_a_policy_saved_with_the_flat_config_loads_as_the_same_recipe():
    """Policies and runs saved before issue 19 carry the flat form (tests/data: written by commit
    7a1b3b1); upgraded, each is today's preset without the plateau freeze (which came later), and a
    run without evaluations keeps neither the freeze nor the best policy (they never acted without
    evaluations)."""
    import json
    from pathlib import Path

    from vcskill.agents.config import upgrade_flat

    saved = json.loads((Path(__file__).parent / "data" / "flat-configs-7a1b3b1.json").read_text())
    upgraded = {name: TrainConfig.from_dict(upgrade_flat(values)) for name, values in saved.items()}
    assert upgraded["default-eval5"] == TrainConfig.from_dict({"run": {"plateau_patience": 0}})
    assert upgraded["paper"] == TrainConfig.from_preset("paper-learner")
    assert upgraded["full-range"] == TrainConfig.from_preset("full-range")
    assert upgraded["default"] == TrainConfig.from_dict(
        {"run": {"eval_every": 0, "freeze_actor": False, "keep_best_policy": False, "plateau_patience": 0}})


def test_a_config_saved_before_the_plateau_freeze_loads_with_it_off():
    """Runs and policies saved before run.plateau_patience existed ran without it; today's saved configs
    (complete) load unchanged."""
    from vcskill.agents.config import upgrade_saved

    old = TrainConfig().to_dict()
    del old["run"]["plateau_patience"]
    assert TrainConfig.from_dict(upgrade_saved(old)).run.plateau_patience == 0
    assert TrainConfig.from_dict(upgrade_saved(TrainConfig().to_dict())) == TrainConfig()


def test_the_config_has_at_most_34_fields_in_groups_that_reload():
    import dataclasses

    from vcskill.agents.config import GROUPS

    config = TrainConfig()
    top = [f.name for f in dataclasses.fields(config) if f.name not in GROUPS]
    nested = [f for group in GROUPS.values() for f in dataclasses.fields(group)]
    # 30 after issue 19; + guide.model (issue 23), guide.search, run.plateau_patience and
    # guide.upright_until_depth_mm (issue 20)
    assert len(top) + len(nested) <= 34
    text = config.to_toml()
    assert all(f"[{name}]" in text for name in (*GROUPS, "task")) and TrainConfig.from_toml(text) == config


def test_the_plateau_freeze_restores_the_best_actor_once_it_drifts_below_it():
    """Evaluations 0.5, 0.8, 0.7, 0.6 with patience 2: nothing happens until two evaluations in a row
    fall below the best (0.8 ≥ PLATEAU_LEVEL); then the actor and its target hold exactly the best
    evaluation's weights and no longer learn, while the critic keeps its own."""
    import types

    import torch as th

    from vcskill.agents.callbacks import ActorFreeze, BestPolicy
    from vcskill.agents.runlog import EpisodeRecord

    policy = th.nn.ModuleDict({name: th.nn.Linear(2, 2) for name in ("actor", "actor_target", "critic")})
    keeper = BestPolicy()
    trainer = types.SimpleNamespace(model=types.SimpleNamespace(policy=policy, actor_learning_rate=1e-3),
                                    records=[])
    trainer.best = None
    freeze = ActorFreeze(plateau_patience=2)
    snapshots = {}
    for episode, success in zip((5, 10, 15, 20), (0.5, 0.8, 0.7, 0.6), strict=True):
        with th.no_grad():
            for p in policy.parameters():
                p.add_(1.0)  # the learner moves every parameter between evaluations
        record = EpisodeRecord(episode=episode, episode_return=0.0, length=1, success=False, overloads=0,
                               lppr_events=0, action_source="actor", mpc_steps=0, actor_steps=1, stored=1,
                               skipped=0, synthetic=0, start="fresh", out_of_workspace=False, total_steps=episode,
                               eval_success=success)
        trainer.records.append(record)
        freeze.on_episode_end(trainer, record)
        keeper.on_episode_end(trainer, record)
        trainer.best = keeper.best
        snapshots[episode] = {k: v.clone() for k, v in policy.state_dict().items()}
        if episode < 20:
            assert trainer.model.actor_learning_rate > 0
    assert trainer.model.actor_learning_rate == 0
    state = policy.state_dict()
    for key in state:
        if key.startswith("actor"):  # actor and actor_target: the weights evaluated at 0.8 (episode 10)
            assert th.equal(state[key], snapshots[10][key])
        else:  # the critic is not touched
            assert th.equal(state[key], snapshots[20][key])
    assert keeper.best["episode"] == 10


# --- the learners -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory):
    """Every method, 3 episodes of ≤ 100 steps (≤ 300 steps), MGE for the first episode."""
    root = tmp_path_factory.mktemp("smoke")
    task = TaskConfig(max_steps=100)
    return {m: train(tiny(m, task=task, run={"checkpoint_every": 3}), root / m, plot=(m == "mge")) for m in METHODS}


def test_every_method_saves_a_policy_that_loads_and_acts(smoke_runs):
    obs, _ = PegInHoleEnv().reset(seed=3)
    for method, result in smoke_runs.items():
        assert result.completed and sum(r.length for r in result.records) <= 300
        policy = load_policy(result.out_dir)
        assert policy.config.method == method
        action = policy.act(obs)
        assert action.shape == (6,) and np.all(np.abs(action) <= 1.0)
        # the zip holds the final networks (those of the last checkpoint), not the initial ones
        final = load_algorithm(latest_checkpoint(result.out_dir) / "model.zip", result.config.algorithm)
        initial = make_algorithm(result.config, final.observation_space, final.action_space)
        weights = policy.model.policy.state_dict()
        assert all(torch.equal(t, weights[k]) for k, t in final.policy.state_dict().items()), method
        assert not torch.equal(initial.actor.state_dict()[next(iter(initial.actor.state_dict()))],
                               policy.model.actor.state_dict()[next(iter(initial.actor.state_dict()))]), method
        assert (result.out_dir / "episodes.csv").is_file() and (result.out_dir / "config.toml").is_file()
    assert (smoke_runs["mge"].out_dir / "learning_curve.png").stat().st_size > 1000


def test_ddpg_has_the_papers_networks_and_learning_rates(smoke_runs):
    model = load_policy(smoke_runs["ddpg"].out_dir).model  # after training and a save/load
    actor_lr = {g["lr"] for g in model.actor.optimizer.param_groups}
    critic_lr = {g["lr"] for g in model.critic.optimizer.param_groups}
    assert actor_lr == {3e-4} and critic_lr == {1e-4}
    layers = [m for m in model.actor.mu if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in layers] == [(13, 64), (64, 64), (64, 6)]
    q_layers = [m for m in model.critic.qf0 if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in q_layers] == [(19, 64), (64, 64), (64, 1)]
    assert model.critic.n_critics == 1 and model.policy_delay == 1 and model.target_noise_clip == 0.0
    assert model.replay_buffer is None or model.replay_buffer.buffer_size == 9000
    assert model.batch_size == 100 and model.gradient_steps == 1
    # one gradient step per env step, from the start
    records = smoke_runs["ddpg"].records
    assert model._n_updates == sum(r.stored for r in records) == records[-1].total_steps
    for method in ("td3", "sac"):
        other = load_policy(smoke_runs[method].out_dir).model
        assert {g["lr"] for g in other.critic.optimizer.param_groups} == {1e-4}
        assert {g["lr"] for g in other.actor.optimizer.param_groups} == {3e-4}


# --- MGE (Algorithm 1) ---------------------------------------------------------------------------
def test_mge_acts_with_the_mpc_for_the_first_i_episodes_then_with_the_actor(tmp_path):
    config = tiny("mge", episodes=4, guide={"episodes": 2}, learner={"noise_sigma": 0.0})
    trainer = without_checkpoints(Trainer.fresh(config, tmp_path))
    log = record_steps(trainer.env)
    planned = []
    guide = trainer.exploration.guide
    plan = guide.act
    guide.act = lambda obs: planned.append(plan(obs)) or planned[-1]
    actor_matches = []
    step = trainer.env.step

    def check_actor(action):
        if trainer.next_episode >= config.guide.episodes:  # the actor has not changed since it chose
            actor_matches.append(np.allclose(action, trainer.deterministic_policy(log[-1]["obs"] if log[-1]["reset"]
                                                                                   else log[-1]["next_obs"]),
                                             atol=1e-6))
        return step(action)

    trainer.env.step = check_actor
    result = trainer.run(plot=False)
    rows = read_csv(tmp_path / "episodes.csv")
    first = sum(r.length for r in result.records[: config.guide.episodes])
    executed = [e["action"] for e in steps_of(log)]
    assert len(planned) == first == guide.calls
    assert np.array_equal(np.array(executed[:first]), np.array(planned, dtype=np.float32))
    assert actor_matches and all(actor_matches) and len(actor_matches) == len(executed) - first
    for row in rows:
        mpc_phase = int(row["episode"]) <= config.guide.episodes
        assert row["action_source"] == ("mpc" if mpc_phase else "actor")
        assert int(row["mpc_steps"]) == (int(row["length"]) if mpc_phase else 0)
        assert int(row["actor_steps"]) == (0 if mpc_phase else int(row["length"]))
    assert trainer.model._n_updates == len(executed)  # DDPG updated every step, MPC phase included


def test_the_paper_planner_picks_no_stiffness_and_the_exploration_planner_keeps_its_floor():
    """On the clamped-spring prior (13) the predicted motion does not depend on k, so the bare cost of
    eq. (10, 11) drives k to 0; the exploration settings bound it below (docs/planning.md)."""
    from vcskill.planning.settings import EXPLORATION, PAPER

    task = TaskConfig()
    obs, _ = PegInHoleEnv(task).reset(seed=0)
    k_free = denormalize_action(MPCGuide(task, PAPER).act(obs), task)[3:]
    assert np.all(k_free < 1.0)
    explored = denormalize_action(MPCGuide(task, EXPLORATION).act(obs), task)[3:]
    assert np.all(explored >= np.array(EXPLORATION.stiffness_floor) * task.stiffness_limit - 1e-6)
    with pytest.raises(ConfigError, match="guide.planner"):
        TrainConfig.from_dict({"guide": {"planner": "bogus"}})


@pytest.mark.parametrize("model", ["klmf", "prior", "fit", "niw", "average"])
def test_every_guide_model_plugs_into_mge_and_plans_inside_the_box(model):
    """Each local model of the paper's Table I can be the guide's (issue 23): in a guided episode the
    planned actions stay inside the box of eq. (3) with the exploration floor on k, and once R_fitting
    holds n transitions the planner plans on that model, not on the stand-in prior."""
    from vcskill.agents.mge import ModelGuidedExploration, make_guide
    from vcskill.planning.settings import EXPLORATION

    task = TaskConfig()
    env = PegInHoleEnv(task)
    mge = ModelGuidedExploration(make_guide(task, model=model), episodes=1)
    mge.on_episode_start(0)
    obs, _ = env.reset(seed=1, options={"angle_deg": 2.0})
    floor = 2.0 * np.array(EXPLORATION.stiffness_floor) - 1.0
    for _ in range(EXPLORATION.model_n + 1):
        action = mge.guide.act(obs)
        assert np.all(np.isfinite(action)) and np.all(np.abs(action) <= 1.0 + 1e-9)
        assert np.all(action[3:] >= floor - 1e-9)
        next_obs, _, terminated, truncated, _ = env.step(action)
        assert not (terminated or truncated)
        mge.guide.observe(obs.astype(float), action, next_obs.astype(float))
        obs = next_obs
    assert not mge.guide.mpc.planned_on_prior
    with pytest.raises(ConfigError, match="guide.model"):
        TrainConfig.from_dict({"guide": {"model": "kalman"}})


OVERLOADING = TaskConfig(max_steps=12, force_limit_xy_N=4.0, torque_limit_Nm=0.05, start_gap_mm=0.0)
"""Low limits: the first contact overloads."""


def test_a_skipped_first_step_leaves_the_previous_episodes_terminal_transition_terminal(tmp_path):
    """A step the learner does not store (a simulation error, or LPPR) at t = 0 must not touch the
    transition before it: that one ended the previous episode and may be terminal. (The code before
    this test marked it a time-out, so SB3 bootstrapped through a terminal state: done 1 → 0.)"""
    shallow = TaskConfig(max_steps=30, success_depth_fraction=0.05)  # the guide inserts 1.8 mm at once
    config = tiny("mge", episodes=2, guide={"episodes": 2}, task=shallow)
    trainer = without_checkpoints(Trainer.fresh(config, tmp_path))
    first = trainer.run_episode()
    assert first.overloads or first.success  # the episode terminated
    buffer = trainer.model.replay_buffer
    last = (buffer.pos - 1) % buffer.buffer_size
    assert buffer.dones[last, 0] == 1.0 and buffer.timeouts[last, 0] == 0.0
    step, calls = trainer.env.step, []

    def failing_first_step(action):
        obs, reward, terminated, truncated, info = step(action)
        calls.append(1)
        return obs, reward, terminated, truncated, {**info, "sim_error": len(calls) == 1}

    trainer.env.step = failing_first_step
    assert trainer.run_episode().skipped >= 1
    assert buffer.dones[last, 0] == 1.0 and buffer.timeouts[last, 0] == 0.0  # SB3's target: r, no bootstrap


@pytest.mark.parametrize("on_overload", ["continue", "recover"])
def test_no_lppr_transition_reaches_the_replay_buffer_or_r_fitting(tmp_path, on_overload):
    # the bare paper planner drives into the low limits quickly, which is what this test needs
    config = tiny("mge", episodes=5, guide={"episodes": 5, "planner": "paper", "eta": "constant"}, task=OVERLOADING,
                  on_overload=on_overload)
    trainer = without_checkpoints(Trainer.fresh(config, tmp_path))
    log = record_steps(trainer.env)
    fitted = []
    mpc = trainer.exploration.guide.mpc
    observe = mpc.observe
    mpc.observe = lambda s, a, s2: (fitted.append((s.copy(), a.copy(), s2.copy())),
                                                        observe(s, a, s2))
    result = trainer.run(plot=False)
    steps = steps_of(log)
    learner_steps = [e for e in steps if not e["lppr"] and not e["sim_error"]]
    stored = trainer.model.replay_buffer.real_transitions()
    assert sum(e["overload"] for e in steps) >= 2
    if on_overload == "continue":
        assert sum(e["lppr"] for e in steps) >= 2
        assert sum(r.skipped for r in result.records) == sum(e["lppr"] or bool(e["sim_error"]) for e in steps)
    else:  # the recovery happens inside reset: never a step, so never a transition
        recovered = [e for e in log if e["reset"] and e["start"] == "recovered"]
        # every LPPR event is counted, a recovery that fell back to a fresh start too (here: one of 3)
        assert recovered and sum(r.lppr_events for r in result.records) == len(trainer.env.events) > len(recovered)
        terminal = {e["next_obs"].tobytes() for e in steps if e["overload"]}
        assert not any(row.tobytes() in terminal for row in stored["obs"])
    # exactly the learner's own transitions, in order, in R_DDPG and in R_fitting
    assert len(stored["obs"]) == len(learner_steps) == len(fitted)
    for i, e in enumerate(learner_steps):
        assert np.array_equal(stored["obs"][i], e["obs"]) and np.array_equal(stored["next_obs"][i], e["next_obs"])
        assert np.array_equal(stored["actions"][i], e["action"])
        assert np.array_equal(fitted[i][0], e["obs"]) and np.array_equal(fitted[i][2], e["next_obs"])


# --- ImR ---------------------------------------------------------------------------------------
def test_synthetic_reward_is_eq_10_11_the_env_reward_on_real_states():
    env = PegInHoleEnv(OVERLOADING.replace(max_steps=40))
    rng = np.random.default_rng(0)
    checked = 0
    for episode in range(4):
        env.reset(seed=episode)
        while True:
            action = np.clip(np.array([0, -0.8, 0, 0, 0, -0.5]) + rng.normal(0, 0.3, 6), -1, 1).astype(np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            if not info["out_of_workspace"]:
                r, done = synthetic_reward(obs, action, env.task)
                assert r == pytest.approx(reward, abs=1e-5)
                assert done == (info["success"] or info["overload"])
                checked += 1
            if terminated or truncated:
                break
    assert checked > 10


def test_imagination_rollouts_follow_the_model_and_score_by_eq_10_11():
    task = TaskConfig()
    env = PegInHoleEnv(task)
    obs, _ = env.reset(seed=1)
    model = KalmanLocalModel(task)
    imagination = ImaginationRollouts(task, length=4, rollouts_per_step=3, model=model,
                                      rng=np.random.default_rng(0))
    imagination.reset(obs)
    for _ in range(6):  # fill R_fitting: KLMF fuses
        action = np.array([0.0, -0.7, 0.0, 0.0, 0.0, -0.9], dtype=np.float32)
        next_obs, *_ = env.step(action)
        imagination.observe(obs, action, next_obs)
        obs = next_obs
    assert model.fusing
    made = []
    policy = lambda s: np.tanh(s[:6])  # noqa: E731 - any deterministic policy
    count = imagination.generate(policy, lambda *t: made.append(t))
    assert count == len(made) and 3 <= count <= 12
    for s, s_next, a, reward, done in made:
        assert np.allclose(a, np.clip(policy(s), -1, 1))
        assert np.array_equal(s_next, model.predict(s, a)[0])  # the model's prediction
        assert (reward, done) == synthetic_reward(s_next, a, task)


def test_imr_mixes_flagged_synthetic_transitions_at_the_ratio(smoke_runs, tmp_path):
    config = tiny("imr", episodes=2, imr={"ratio": 0.3, "rollout_length": 4})
    trainer = Trainer.fresh(config, tmp_path)
    result = trainer.run(plot=False)
    buffer = trainer.model.replay_buffer
    synthetic = buffer.synthetic_transitions()
    assert buffer.synthetic_added == sum(r.synthetic for r in result.records) > 0
    for s2, a, r in zip(synthetic["next_obs"], synthetic["actions"], synthetic["rewards"], strict=True):
        assert r == pytest.approx(synthetic_reward(s2, a, config.task)[0], abs=1e-6)
    real_rows = {row.tobytes() for row in buffer.real_transitions()["obs"]}
    syn_rows = {row.tobytes() for row in synthetic["obs"]}
    for _ in range(20):
        batch = buffer.sample(config.learner.batch_size)
        mask = buffer.last_synthetic_mask
        assert mask.sum() == round(0.3 * config.learner.batch_size)
        for row, flagged in zip(batch.observations.numpy(), mask, strict=True):
            assert row.tobytes() in (syn_rows if flagged else real_rows)
    # plain DDPG's buffer never mixes
    plain = load_policy(smoke_runs["ddpg"].out_dir).model
    assert plain.replay_buffer is None or plain.replay_buffer.synthetic_ratio == 0.0


# --- checkpoints, resume -----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["mge", "imr"])
def test_resume_gives_the_uninterrupted_run(tmp_path, monkeypatch, method):
    monkeypatch.setattr("vcskill.agents.callbacks.EVAL_STARTS", 2)
    # on a randomized cell: its per-episode draws (cells.csv) continue exactly too
    cell = SHORT.replace(randomize={"friction": (0.1, 0.25)}, sensor_bias_N=1.0)
    config = tiny(method, episodes=4, seed=3, task=cell.to_dict(), run={"checkpoint_every": 2, "eval_every": 1})
    whole = train(config, tmp_path / "whole", plot=False)
    train(config.replace(episodes=2), tmp_path / "halves", plot=False)
    halves = resume(tmp_path / "halves", episodes=4, plot=False)
    # interrupted after episode 3 (the checkpoint is at 2): episode 3 is redone identically
    train(config, tmp_path / "cut", plot=False, callback=lambda trainer, record: record.episode < 3)
    cut = resume(tmp_path / "cut", plot=False)
    for log in ("episodes.csv", "diagnostics.csv", "cells.csv"):
        logs = [(tmp_path / name / log).read_bytes() for name in ("whole", "halves", "cut")]
        assert logs[0] == logs[1] == logs[2], log
    assert len(read_csv(tmp_path / "whole" / "episodes.csv")) == 4
    cells = read_csv(tmp_path / "whole" / "cells.csv")
    frictions = [float(row["friction"]) for row in cells if row["start"] == "fresh"]
    assert len(cells) == 4 and all(0.1 <= f <= 0.25 for f in frictions) and len(set(frictions)) == len(frictions)
    assert all(abs(float(row["sensor_bias_x"])) <= 1.0 for row in cells)
    for other in (halves, cut):
        a, b = load_policy(whole.out_dir).model, load_policy(other.out_dir).model
        for name, tensor in a.policy.state_dict().items():
            assert torch.equal(tensor, b.policy.state_dict()[name]), name
        assert a.actor.optimizer.state_dict()["state"][0]["exp_avg"].equal(
            b.actor.optimizer.state_dict()["state"][0]["exp_avg"])


def test_rolling_success_metric():
    records = [EpisodeRecord(i + 1, 0.0, 10, s, 0, 0, "actor", 0, 10, 10, 0, 0, "fresh", False, 10 * (i + 1))
               for i, s in enumerate([0] * 5 + [1] * 3 + [0] + [1] * 20)]
    first = episodes_to_rolling_success(records, 0.9, 10)
    window = [r.success for r in records[first - 10: first]]
    assert sum(window) >= 9 and sum(r.success for r in records[first - 11: first - 1]) < 9
    assert episodes_to_rolling_success(records[:9], 0.9, 10) is None


# --- commands ----------------------------------------------------------------------------------
def snapshot(folder):
    return {p.relative_to(folder): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_train_command_rejects_bad_input_and_overwrites_nothing(tmp_path, capsys, smoke_runs):
    with pytest.raises(SystemExit) as info:
        main(["train", "--method", "ppo", "--out", str(tmp_path / "x")])
    assert info.value.code == 2 and "invalid choice: 'ppo'" in capsys.readouterr().err

    bad = tmp_path / "bad.toml"
    bad.write_text('method = "mge"\n[task]\nfriction = "steel"\n')
    assert main(["train", "--config", str(bad), "--out", str(tmp_path / "y")]) == 2
    assert "task.friction" in capsys.readouterr().err and not (tmp_path / "y").exists()

    not_a_run = tmp_path / "notes"
    not_a_run.mkdir()
    (not_a_run / "readme.txt").write_text("mine")
    before = snapshot(not_a_run)
    assert main(["train", "--resume", str(not_a_run)]) == 2
    assert "is not a vcskill training run" in capsys.readouterr().err and snapshot(not_a_run) == before

    run_dir = smoke_runs["ddpg"].out_dir
    before = snapshot(run_dir)
    assert main(["train", "--method", "ddpg", "--episodes", "1", "--out", str(run_dir)]) == 2
    assert "--resume" in capsys.readouterr().err
    assert main(["train", "--resume", str(run_dir), "--seed", "4"]) == 2
    assert main(["train", "--resume", str(run_dir), "--episodes", "1"]) == 2  # fewer than it has
    assert snapshot(run_dir) == before


def test_train_and_evaluate_commands(tmp_path, capsys):
    config = tmp_path / "c.toml"
    config.write_text(tiny("ddpg", episodes=2).to_toml())
    out = tmp_path / "run"
    assert main(["train", "--config", str(config), "--seed", "2", "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert str(out / "policy.zip") in printed and str(out / "episodes.csv") in printed
    assert "learning_curve.png" in printed and load_config(out / "config.toml").seed == 2
    table = tmp_path / "t.csv"
    assert main(["evaluate", str(out), "--angles", "0:2", "--trials", "2", "--csv", str(table)]) == 0
    lines = table.read_text().splitlines()
    # one row per signed angle: 0, +1, −1, +2, −2
    assert lines[0].startswith("angle_deg,trials,success_rate") and len(lines) == 6
    assert [line.split(",")[0] for line in lines[1:]] == ["0", "1", "-1", "2", "-2"]
    assert main(["evaluate", str(out), "--angles=-2:2"]) == 2  # magnitudes: both signs are always tested
    assert main(["evaluate", str(out), "--angles", "0:x"]) == 2
    assert main(["evaluate", str(out), "--angles", "20"]) == 2
    assert main(["evaluate", str(tmp_path), "--angles", "0"]) == 2
    # on another cell: the changed fields are named; an unknown field is an error naming it
    capsys.readouterr()
    assert main(["evaluate", str(out), "--angles", "0", "--trials", "1", "--task", "friction=0.6",
                 "--task", "hole_offset_range_mm=1"]) == 0
    assert "on another cell than the policy's: friction=0.6, hole_offset_range_mm=1" in capsys.readouterr().out
    assert main(["evaluate", str(out), "--angles", "0", "--task", "frictoin=0.6"]) == 2
    assert "frictoin" in capsys.readouterr().err
    assert main(["evaluate", str(out), "--angles", "0", "--cell", "friction 9"]) == 2
    assert main(["evaluate", str(out), "--angles", "1", "--directions", "8"]) == 2  # planar: one tilt axis
    assert "planar" in capsys.readouterr().err


def test_task_changes_are_read_as_toml_values():
    from vcskill.cli.evaluate import evaluation_task, parse_task_changes

    assert parse_task_changes(["friction=0.6", "start_reference=axis", "observe_tilt=true", "max_steps=50"]) == {
        "friction": 0.6, "start_reference": "axis", "observe_tilt": True, "max_steps": 50}
    task = evaluation_task(TaskConfig(), None, ["friction=0.6", "hole_width_mm=23.5"])
    assert task.friction == 0.6 and task.clearance == pytest.approx(0.5e-3)
    with pytest.raises(UsageError, match="FIELD=VALUE"):
        parse_task_changes(["friction"])
    with pytest.raises(UsageError, match="friction"):
        evaluation_task(TaskConfig(), None, ["friction=-1"])


def test_parse_angles():
    assert parse_angles("0:9") == [float(a) for a in range(10)]
    assert parse_angles("1:2:0.5") == [1.0, 1.5, 2.0]
    assert parse_angles("0,3,-6") == [0.0, 3.0, -6.0]
    for bad in ("", "9:0", "a", "0:1:0", "nan"):
        with pytest.raises(ValueError):
            parse_angles(bad)


def test_periodic_evaluation_is_logged_and_does_not_change_training(tmp_path, monkeypatch):
    """Without the freeze (which acts on it) an evaluation leaves the training episodes as they were."""
    monkeypatch.setattr("vcskill.agents.callbacks.EVAL_STARTS", 2)
    quiet = {"freeze_actor": False, "keep_best_policy": False}
    plain = train(tiny("td3", episodes=4, run={"eval_every": 0, **quiet}), tmp_path / "plain", plot=False)
    evaluated = train(tiny("td3", episodes=4, run={"eval_every": 2, **quiet}), tmp_path / "eval", plot=False)
    scores = [r.eval_success for r in evaluated.records]
    assert scores[0] is None and scores[2] is None and all(s in (0.0, 0.5, 1.0) for s in scores[1::2])
    for a, b in zip(plain.records, evaluated.records, strict=True):
        assert (a.episode_return, a.length, a.success) == (b.episode_return, b.length, b.success)
    assert math.isfinite(evaluated.records[1].eval_return)


def test_a_step_the_stall_escape_acted_in_is_not_stored_for_the_learner(tmp_path):
    """The escape's push is not the learner's action (as LPPR's u = [a, ε] is not, eq. 20): no R_DDPG."""
    config = tiny("ddpg", episodes=1, task=TaskConfig(max_steps=6))
    trainer = without_checkpoints(Trainer.fresh(config, tmp_path))
    step, flagged = trainer.env.step, []

    def escaping_every_other_step(action):
        obs, reward, terminated, truncated, info = step(action)
        flagged.append(len(flagged) % 2 == 1)
        return obs, reward, terminated, truncated, {**info, "stall_escape": flagged[-1]}

    trainer.env.step = escaping_every_other_step
    record = trainer.run_episode()
    assert record.skipped == sum(flagged) >= 1
    assert record.stored == len(flagged) - sum(flagged) == trainer.model.replay_buffer.pos


def test_a_success_the_stall_escape_pushed_in_is_not_cloned_as_the_actors_own():
    import types

    from vcskill.agents.training import DemoCollector

    class Demos:
        def __init__(self):
            self.added = []

        def add(self, obs, action, kind):
            self.added.append(kind)

    class NoGuide:
        def expert_label(self, obs):
            return None

    step = types.SimpleNamespace(obs=np.zeros(13), action=np.zeros(6))
    demos = Demos()
    collector = DemoCollector(demos, NoGuide(), self_imitation=True)
    collector.on_stored(step, "actor")
    collector.on_escape()
    collector.on_episode_end(success=True)
    assert demos.added == []
    collector.on_stored(step, "actor")  # the next episode is the actor's own again
    collector.on_episode_end(success=True)
    assert demos.added == ["self"]
