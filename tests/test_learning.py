"""Issue 11 learning mechanisms: mirror symmetry, symmetric actor, BC demo buffer, presets."""

import csv
import math

import numpy as np
import pytest
import torch as th

from vcskill.agents import TrainConfig
from vcskill.agents.config import PRESETS, GuideConfig
from vcskill.agents.symmetry import ACT_SIGN, OBS_SIGN, mirror_action, mirror_error, mirror_obs


@pytest.mark.parametrize("angle, offset, seed", [(2.0, 0.3, 0), (-1.5, 0.1, 1), (0.5, -0.4, 2)])
def test_mirror_map_is_an_exact_symmetry_of_the_env(angle, offset, seed):
    assert mirror_error(angle_deg=angle, offset_mm=offset, seed=seed, steps=40) < 1e-9


def test_a_wrong_mirror_map_is_detected(monkeypatch):
    sign = OBS_SIGN.copy()
    sign[1] = -1.0
    monkeypatch.setattr("vcskill.agents.symmetry.OBS_SIGN", sign)
    assert mirror_error() > 1e-3


def test_symmetric_actor_is_equivariant():
    from vcskill.agents.algorithms import make_algorithm
    from vcskill.env import PegInHoleEnv

    env = PegInHoleEnv()
    model = make_algorithm(TrainConfig(seed=3), env.observation_space, env.action_space)  # symmetric by default
    obs = th.as_tensor(np.random.default_rng(0).normal(size=(64, 13)).astype(np.float32))
    with th.no_grad():
        direct, mirrored = model.actor(obs), model.actor(mirror_obs(obs))
        target = model.actor_target(mirror_obs(obs))
    assert th.allclose(mirrored, mirror_action(direct), atol=1e-6)
    assert th.allclose(target, mirror_action(model.actor_target(obs)), atol=1e-6)
    assert list(np.flatnonzero(ACT_SIGN < 0)) == [0, 2]


@pytest.mark.parametrize("on_overload", ["recover", "continue"])
def test_demo_buffer_holds_exactly_the_stored_mpc_steps(tmp_path, on_overload):
    from vcskill.agents.training import Trainer
    from vcskill.task import TaskConfig

    task = TaskConfig(max_steps=12, force_limit_xy_N=4.0, torque_limit_Nm=0.05, start_gap_mm=0.0)  # overloads
    config = TrainConfig.from_dict({"method": "mge", "episodes": 4, "seed": 5, "task": task, "on_overload": on_overload,
                                    "guide": {"episodes": 2}, "cloning": {"weight": 0.4},
                                    "run": {"tensorboard": False}})
    trainer = Trainer.fresh(config, tmp_path)
    records = [trainer.run_episode() for _ in range(4)]
    assert sum(r.overloads for r in records) > 0
    if on_overload == "continue":
        assert sum(r.skipped for r in records[:2]) > 0  # LPPR steps happened during the MPC episodes
    demos = trainer.demos
    mpc_stored = sum(r.stored for r in records if r.action_source == "mpc")
    assert demos.added == {"mpc": mpc_stored, "self": 0} and demos.size() == mpc_stored
    real = trainer.model.replay_buffer.real_transitions()
    stored_rows = zip(real["obs"][:mpc_stored], real["actions"][:mpc_stored], strict=True)
    rows = {(o.tobytes(), a.tobytes()) for o, a in stored_rows}
    demo_rows = zip(demos.obs[:mpc_stored], demos.actions[:mpc_stored], strict=True)
    assert all((o.tobytes(), a.tobytes()) in rows for o, a in demo_rows)


def test_robust_preset_is_the_cell_preset_on_drawn_cells_with_the_slower_learner():
    """The robust preset shares the cell preset's inputs, guides and escape; it differs in the task's ranges
    and in the learner of session 12 it keeps (docs/search.md, "Not in the robust preset")."""
    cell, robust = TrainConfig.from_preset("cell"), TrainConfig.from_preset("robust")
    assert (cell.guide.episodes, cell.learner.actor_learning_rate, cell.cloning.weight) == (5, 1e-3, 2.0)
    assert (robust.guide.episodes, robust.learner.actor_learning_rate, robust.cloning.weight) == (20, 3e-4, 1.0)
    assert (cell.run.plateau_patience, robust.run.plateau_patience) == (4, 2)
    assert (cell.learner.critic_learning_rate, robust.learner.critic_learning_rate) == (3e-4, 1e-4)
    slower = cell.updated({"learner": {"actor_learning_rate": 3e-4, "critic_learning_rate": 1e-4},
                           "guide": {"episodes": 20}, "cloning": {"weight": 1.0}, "run": {"plateau_patience": 2}})
    assert robust.replace(task=slower.task) == slower
    assert robust.task.randomize and not cell.task.randomize


def test_paper_preset_turns_every_new_mechanism_off():
    paper = TrainConfig.from_preset("paper")
    assert paper.cloning.weight == 0 and not paper.learner.symmetric_actor and not paper.cloning.self_imitation
    assert paper.learner.actor_noise_scale == 1.0 and paper.learner.noise_sigma == 0.2
    assert paper.guide.planner == "paper" and paper.guide.eta == "constant" and paper.guide.episodes == 10
    assert not paper.run.freeze_actor and not paper.run.keep_best_policy
    default = TrainConfig()
    assert default.cloning.weight == 0.4 and default.learner.symmetric_actor and default.cloning.self_imitation
    assert default.learner.actor_noise_scale * default.learner.noise_sigma == pytest.approx(0.1)
    assert TrainConfig.from_preset("paper-learner") == paper.replace(guide=GuideConfig(eta="constant"))
    for name in PRESETS:  # every preset is a valid config that reloads from its TOML
        config = TrainConfig.from_preset(name)
        assert TrainConfig.from_toml(config.to_toml()) == config, name


@pytest.mark.parametrize("method", ["mge", "ddpg"])
def test_paper_preset_reproduces_the_log_of_the_code_before_the_recipe(tmp_path, monkeypatch, method):
    """tests/data/paper-*-seed0-10ep.csv were written by the code before issue 11 (commit 7f55e77,
    `vcskill train --method M --episodes 10 --seed 0 --eval-every 5`). The paper preset writes the same
    bytes in every training column — with the settling refinement and the retry turned off, the physics
    changes since that
    alter these runs (docs/task.md; without the retry off, a failing step of the MGE run differs). The
    preset was called 'paper' then; it is 'paper-learner' now ('paper' plans with the bare planner)."""
    import functools
    from pathlib import Path

    from vcskill.agents import train
    from vcskill.sim import PhysicsConfig

    old_physics = functools.partial(PhysicsConfig, settle_refine_after=10**9, settle_retry_factor=1)
    monkeypatch.setattr("vcskill.sim.robot.physics_for", lambda task: old_physics())
    config = TrainConfig.from_preset("paper-learner", {"method": method, "episodes": 10, "seed": 0,
                                                        "run": {"eval_every": 5, "tensorboard": False}})
    train(config, tmp_path / "run", plot=False)
    golden = Path(__file__).parent / "data" / f"paper-{method}-seed0-10ep.csv"
    paths = (tmp_path / "run" / "episodes.csv", golden)
    ours, theirs = (list(csv.DictReader(open(path, newline=""))) for path in paths)
    assert len(ours) == len(theirs) and list(ours[0]) == list(theirs[0])
    for a, b in zip(ours, theirs, strict=True):
        for column in a:
            if column in PROCESSOR_DEPENDENT and a[column]:
                assert float(a[column]) == pytest.approx(float(b[column]), rel=1e-6), column
            else:
                assert a[column] == b[column], column


PROCESSOR_DEPENDENT = ("episode_return", "eval_return")
"""The float columns of an episodes.csv that differ across processors in the last float32 bits of the
actor's outputs (torch's CPU kernels): measured on an AMD EPYC, episode 1 of the DDPG file returns
−2.263475910427326 against −2.2634759779046787 in the golden file, from the code that wrote the file
as well as from today's; every integer column (lengths, successes, step counts) is the same."""


def test_the_run_delivers_its_best_evaluated_policy(tmp_path, monkeypatch):
    """keep_best_policy: policy.zip is the policy of the best periodic evaluation (latest among ties),
    and evaluating it again on the same fixed starts gives that evaluation's success exactly."""
    import json

    from vcskill.agents import load_policy, train
    from vcskill.agents.evaluation import evaluate_starts
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import evaluation_starts

    monkeypatch.setattr("vcskill.agents.callbacks.EVAL_STARTS", 4)
    config = TrainConfig.from_dict({"method": "mge", "episodes": 6, "seed": 1, "guide": {"episodes": 2},
                                    "run": {"eval_every": 1, "tensorboard": False}})
    result = train(config, tmp_path / "run", plot=False)
    scores = [r.eval_success for r in result.records]
    best = max(range(len(scores)), key=lambda i: (scores[i], i)) + 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["policy_episode"] == best and summary["policy_eval_success"] == scores[best - 1]
    env, starts = PegInHoleEnv(config.task), evaluation_starts(config.task, 4)
    for name, expected in (("policy.zip", scores[best - 1]), ("final_policy.zip", scores[-1])):
        policy = load_policy(tmp_path / "run" / name)
        assert np.mean([o.success for o in evaluate_starts(policy.act, env, starts)]) == expected, name


@pytest.mark.parametrize("verdicts, cut_at", [("TSSS", 2), ("TTST", 3), ("TTTT", 5)])
def test_the_freeze_sets_the_actor_rate_to_zero_once_every_start_inserts(tmp_path, monkeypatch, verdicts, cut_at):
    """run.freeze_actor: the first periodic evaluation at 1.0 sets the actor's rate to 0 for good; the
    critic keeps its rate. Verdicts per evaluation: S = every start inserted, T = a time-out."""
    import dataclasses

    from vcskill.agents.callbacks import PeriodicEvaluation
    from vcskill.agents.training import Trainer
    from vcskill.rollout import Ending
    from vcskill.task import TaskConfig

    monkeypatch.setattr("vcskill.agents.callbacks.EVAL_STARTS", 1)
    config = TrainConfig.from_dict({"method": "ddpg", "episodes": 4, "task": TaskConfig(max_steps=5),
                                    "run": {"eval_every": 1, "tensorboard": False}})
    trainer = Trainer.fresh(config, tmp_path)
    endings = {"S": Ending.SUCCESS, "T": Ending.TIME_OUT}
    evaluation = next(c for c in trainer.callbacks if isinstance(c, PeriodicEvaluation))
    real, verdicts = evaluation.evaluate, iter([endings[v] for v in verdicts])

    def evaluate(policy):
        outcomes, first, returns = real(policy)
        ending = next(verdicts)
        return [dataclasses.replace(o, ending=ending) for o in outcomes], first, returns

    evaluation.evaluate = evaluate
    rates = []
    for _ in range(4):
        trainer.run_episode()
        rates.append(trainer.model.actor_learning_rate)
    assert rates == [3e-4] * (cut_at - 1) + [0.0] * (5 - cut_at)
    trainer.model.train(gradient_steps=1, batch_size=4)
    expected_actor = 0.0 if cut_at <= 4 else 3e-4
    assert trainer.model.actor.optimizer.param_groups[0]["lr"] == expected_actor
    assert trainer.model.critic.optimizer.param_groups[0]["lr"] == 1e-4


def test_a_frozen_actor_is_not_rolled_out_again_and_its_evaluation_is_the_same(tmp_path, monkeypatch):
    """Evaluations of bit-identical actor weights reuse the last episodes: rolled out again, the frozen
    actor gives exactly the reused return; a learning actor is rolled out at every evaluation."""
    from vcskill.agents.callbacks import PeriodicEvaluation
    from vcskill.agents.training import Trainer
    from vcskill.task import TaskConfig

    monkeypatch.setattr("vcskill.agents.callbacks.EVAL_STARTS", 2)
    config = TrainConfig.from_dict({"method": "ddpg", "episodes": 6, "task": TaskConfig(max_steps=5),
                                    "run": {"eval_every": 1, "tensorboard": False}})
    trainer = Trainer.fresh(config, tmp_path)
    evaluation = next(c for c in trainer.callbacks if isinstance(c, PeriodicEvaluation))
    real, calls = evaluation.evaluate, []
    evaluation.evaluate = lambda policy: calls.append(1) or real(policy)
    for _ in range(2):
        trainer.run_episode()
    assert len(calls) == 2  # learning: rolled out each time
    trainer.model.actor_learning_rate = 0.0  # frozen from here
    for _ in range(3):
        trainer.run_episode()
    assert len(calls) == 2  # the weights of the last evaluation, frozen: reused
    outcomes, _, _ = real(trainer.deterministic_policy)
    assert trainer.records[-1].eval_return == float(np.mean([o.episode_return for o in outcomes]))
    assert trainer.records[-1].eval_return == trainer.records[-2].eval_return


def test_no_evaluations_with_the_freeze_or_best_policy_is_a_clear_error():
    """eval_every = 0 would silently drop the freeze and best-policy delivery of the recipe."""
    from vcskill.agents.config import ConfigError

    with pytest.raises(ConfigError, match="run.freeze_actor and run.keep_best_policy"):
        TrainConfig.from_dict({"run": {"eval_every": 0}})
    plain = TrainConfig.from_dict({"run": {"eval_every": 0, "freeze_actor": False, "keep_best_policy": False}})
    assert plain.run.eval_every == 0 and TrainConfig().run.eval_every == 5


def test_full_range_preset_and_its_guards():
    from vcskill.agents.config import ConfigError
    from vcskill.task import TaskConfig

    full = TrainConfig.from_preset("full-range", {"method": "mge"})
    assert full.task.train_angle_range_deg == 9.0 and full.task.observe_tilt and full.guide.upright_above_deg == 3.0
    assert full.cloning.guide_share == 0.25 and not full.cloning.self_imitation
    assert full.cloning.weight == 0.6  # cloning weight tuned for the full range
    assert full.guide.eta == "optimistic"  # η online, capped at η0 (tuning seeds 166–207)
    assert TrainConfig.from_toml(full.to_toml()) == full
    with pytest.raises(ConfigError, match="observe_tilt"):
        TrainConfig.from_dict({"guide": {"upright_above_deg": 3.0}})  # the guide needs the measured tilt
    with pytest.raises(ConfigError, match="ImR"):
        TrainConfig(method="imr", task=TaskConfig(observe_tilt=True))


def test_observe_tilt_appends_the_measured_tilt_and_changes_nothing_else():
    """TaskConfig.observe_tilt: entry 13 is the peg's tilt from forward kinematics (normalized by the
    workspace angle); entries 0–12 are observation (8) exactly as without it."""
    from vcskill.env import PegInHoleEnv
    from vcskill.task import TaskConfig

    plain, tilted = PegInHoleEnv(TaskConfig()), PegInHoleEnv(TaskConfig(observe_tilt=True))
    assert tilted.observation_space.shape == (14,) and plain.observation_space.shape == (13,)
    options = {"angle_deg": 6.0, "offset_mm": 0.2}
    a, _ = plain.reset(seed=0, options=options)
    b, _ = tilted.reset(seed=0, options=options)
    rng = np.random.default_rng(0)
    for _ in range(8):
        assert np.array_equal(a, b[:13])
        assert b[13] == pytest.approx(tilted.robot.pose[2] / math.radians(15.0), abs=1e-6)
        action = rng.uniform(-1, 1, 6).astype(np.float32)
        a, *_ = plain.step(action)
        b, *_ = tilted.step(action)
    assert mirror_error(task=TaskConfig(observe_tilt=True), angle_deg=6.0) < 1e-9  # the tilt flips with w


class _Exact:  # the guide's own action, no exploration noise
    def noisy(self, action):
        return action


class _Guided:
    """MGE's guide (its MPC, and the upright guide if upright_above_deg > 0) as a rollout controller."""

    def __init__(self, task, upright_above_deg=0.0, **options):
        from vcskill.agents.mge import ModelGuidedExploration, make_guide

        self.mge = ModelGuidedExploration(make_guide(task, upright_above_deg=upright_above_deg, **options))
        self.tilts = []

    def reset(self):
        self.mge.on_episode_start(0)
        self.last = None

    def act(self, obs, info):
        if self.last is not None and not info.get("lppr_active", False):
            self.mge.on_stored(*self.last, obs, _Exact())
        action, source = self.mge.act(obs, _Exact())
        self.tilts.append(abs(math.degrees(info["pose"][2])))
        self.last = (obs, action)
        return action.astype(np.float32)


def test_upright_guide_inserts_a_peg_that_bridges_the_mouth():
    """From a tilt beyond acos(d/D) = 3.38° the peg's chord exceeds the hole: MGE's MPC alone
    cannot enter at 7°, the upright guide (rotate onto the axis in free space, then the MPC) does,
    from both signs; the rotation takes ⌈(7 − 3)/2⌉ ≥ 2 steps of at most Δw^Lmt = 2°."""
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import Start, rollout
    from vcskill.task import TaskConfig

    task = TaskConfig(observe_tilt=True)
    env = PegInHoleEnv(task)
    for start in (Start(7.0, 0.2), Start(-7.0, -0.2)):
        guided = _Guided(task, 3.0)
        assert rollout(env, guided, start, seed=0).success
        assert guided.tilts[2] > 3.0 and guided.tilts[4] < 3.0
        assert not rollout(env, _Guided(task, 0.0), start, seed=0).success


def test_optimistic_eta_keeps_the_planner_pushing_through_a_jam():
    """A peg that jams 3 mm into the hole: with η estimated online the window sees little motion in y,
    η̂_y rises, the planner predicts that a push barely moves the peg and lifts its reference — it
    inserts, but slowly (87 steps here). Capped at η0 (guide.eta = 'optimistic'), as with the
    constant η, it pushes through (37 steps). Both signs. (Before KLMF's residuals were recomputed
    against the current η̂, the online guide stalled here to the time-out below 10 mm.)"""
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import Start, rollout
    from vcskill.task import TaskConfig

    env = PegInHoleEnv(TaskConfig())
    for start in (Start(1.0, 0.0), Start(-1.0, 0.0)):
        steps = {}
        for eta in ("online", "optimistic", "constant"):
            outcome = rollout(env, _Guided(env.task, eta=eta), start, seed=0)
            assert outcome.success, (eta, start)
            steps[eta] = outcome.steps
        assert steps["optimistic"] < 0.6 * steps["online"] and steps["constant"] < 0.6 * steps["online"], steps


def test_guide_labels_are_the_upright_step_for_every_visited_bridged_state(tmp_path):
    """The upright guide's DAgger labels: each stored actor state whose measured tilt exceeds the guide's
    threshold joins the cloning set labelled with upright_action; no other state does."""
    from vcskill.agents.cloning import SOURCES
    from vcskill.agents.mge import upright_action
    from vcskill.agents.training import Trainer
    from vcskill.task import TaskConfig

    task = TaskConfig(observe_tilt=True, train_angle_range_deg=9.0, max_steps=8)
    config = TrainConfig.from_dict({"method": "mge", "episodes": 4, "seed": 2, "task": task,
                                    "guide": {"episodes": 1, "upright_above_deg": 3.0}, "run": {"tensorboard": False}})
    trainer = Trainer.fresh(config, tmp_path)
    records = [trainer.run_episode() for _ in range(4)]
    demos, real = trainer.demos, trainer.model.replay_buffer.real_transitions()
    actor_obs = real["obs"][records[0].stored:]  # the stored steps of the actor's episodes
    bridged = np.abs(actor_obs[:, 13]) * 15.0 > 3.0
    assert bridged.any() and not bridged.all()
    guide = demos.source[:demos.size()] == SOURCES["guide"]
    assert guide.sum() == bridged.sum() == demos.added["guide"]
    np.testing.assert_array_equal(demos.obs[:demos.size()][guide], actor_obs[bridged])
    expected = np.array([upright_action(o, task) for o in actor_obs[bridged]], dtype=np.float32)
    np.testing.assert_allclose(demos.actions[:demos.size()][guide], expected, atol=1e-6)


def test_guide_share_draws_that_share_of_each_cloning_minibatch_from_the_labels():
    from vcskill.agents.cloning import DemoBuffer

    demos = DemoBuffer(100, 14, 6, np.random.default_rng(0))
    for i in range(30):  # 20 executed demonstrations, 10 guide labels, told apart by their action
        demos.add(np.zeros(14), np.full(6, 1.0 if i % 3 == 0 else 0.0), "guide" if i % 3 == 0 else "mpc")
    _, actions = demos.sample(64, guide_share=0.25)
    assert int((actions[:, 0] == 1.0).sum()) == 16  # round(0.25 · 64), not ≈ 1/3 of 64
    _, actions = demos.sample(3000)
    assert abs(float((actions[:, 0] == 1.0).float().mean()) - 1 / 3) < 0.03  # uniform without a share
