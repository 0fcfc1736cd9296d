"""Issue 11 learning mechanisms: mirror symmetry, symmetric actor, BC demo buffer, presets."""

import math

import numpy as np
import pytest
import torch as th

from vcskill.agents import TrainConfig
from vcskill.agents.config import PRESETS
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
    model = make_algorithm(TrainConfig(symmetric_actor=True, seed=3), env.observation_space, env.action_space)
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
    config = TrainConfig(method="mge", episodes=4, mge_episodes=2, seed=5, tensorboard=False, bc_weight=0.4,
                         task=task, on_overload=on_overload)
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


def test_paper_preset_turns_every_new_mechanism_off():
    paper = TrainConfig.from_preset("paper")
    assert paper.bc_weight == 0 and not paper.symmetric_actor and not paper.bc_self_imitation
    assert paper.actor_noise_scale == 1.0 and paper.noise_sigma == 0.2 and paper.n_step_returns == 1
    assert set(PRESETS["paper"]) <= set(TrainConfig.__dataclass_fields__)
    default = TrainConfig()
    assert default.bc_weight == 0.4 and default.symmetric_actor and default.bc_self_imitation
    assert default.actor_noise_scale * default.noise_sigma == pytest.approx(0.1)
    differing = {k for k in TrainConfig.__dataclass_fields__ if getattr(paper, k) != getattr(default, k)}
    assert differing == {k for k, v in PRESETS["paper"].items() if getattr(default, k) != v}


@pytest.mark.parametrize("method", ["mge", "ddpg"])
def test_paper_preset_reproduces_the_log_of_the_code_before_the_recipe(tmp_path, monkeypatch, method):
    """tests/data/paper-*-seed0-10ep.csv were written by the code before issue 11 (commit 7f55e77,
    `vcskill train --method M --episodes 10 --seed 0 --eval-every 5`). The paper preset writes the same
    bytes — with the settling refinement and the retry turned off, the physics changes since that
    alter these runs (docs/task.md; without the retry off, a failing step of the MGE run differs)."""
    import functools
    from pathlib import Path

    from vcskill.agents import train
    from vcskill.sim import PhysicsConfig

    monkeypatch.setattr("vcskill.sim.robot.PhysicsConfig", functools.partial(PhysicsConfig, settle_refine_after=10**9,
                                                                           settle_retry_factor=1))
    config = TrainConfig.from_preset("paper", method=method, episodes=10, seed=0, eval_every=5, tensorboard=False)
    train(config, tmp_path / "run", plot=False)
    golden = Path(__file__).parent / "data" / f"paper-{method}-seed0-10ep.csv"
    assert (tmp_path / "run" / "episodes.csv").read_bytes() == golden.read_bytes()


def test_the_run_delivers_its_best_evaluated_policy(tmp_path):
    """keep_best_policy: policy.zip is the policy of the best periodic evaluation (latest among ties),
    and evaluating it again on the same fixed starts gives that evaluation's success exactly."""
    import json

    from vcskill.agents import load_policy, train
    from vcskill.agents.evaluation import evaluate_starts
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import evaluation_starts

    config = TrainConfig(method="mge", episodes=6, mge_episodes=2, seed=1, eval_every=1, eval_starts=4,
                         tensorboard=False)
    result = train(config, tmp_path / "run", plot=False)
    scores = [r.eval_success for r in result.records]
    best = max(range(len(scores)), key=lambda i: (scores[i], i)) + 1
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["policy_episode"] == best and summary["policy_eval_success"] == scores[best - 1]
    env, starts = PegInHoleEnv(config.task), evaluation_starts(config.task, 4)
    for name, expected in (("policy.zip", scores[best - 1]), ("final_policy.zip", scores[-1])):
        policy = load_policy(tmp_path / "run" / name)
        assert np.mean([o.success for o in evaluate_starts(policy.act, env, starts)]) == expected, name


@pytest.mark.parametrize("after, verdicts, cut_at", [
    (1, "TSSS", 1),  # the first evaluation at ≥ 0.9 cuts
    (2, "STSS", 3),  # two in a row: the lone success at 0 does not
])
def test_consolidation_cuts_the_actor_rate_once_when_learned(tmp_path, after, verdicts, cut_at):
    """consolidate_lr_factor: once consolidate_after evaluations in a row reach the threshold, the
    actor's rate is multiplied, once."""
    import dataclasses

    from vcskill.agents.training import Trainer
    from vcskill.rollout import Ending
    from vcskill.task import TaskConfig

    config = TrainConfig(method="ddpg", episodes=4, eval_every=1, eval_starts=1, consolidate_lr_factor=0.1,
                         consolidate_after=after, tensorboard=False, task=TaskConfig(max_steps=5))
    trainer = Trainer.fresh(config, tmp_path)
    endings = {"S": Ending.SUCCESS, "T": Ending.TIME_OUT}
    real, verdicts = trainer.evaluate, iter([endings[v] for v in verdicts])

    def evaluate():
        outcomes, first, returns = real()
        ending = next(verdicts)
        return [dataclasses.replace(o, ending=ending) for o in outcomes], first, returns

    trainer.evaluate = evaluate
    rates = []
    for _ in range(4):
        trainer.run_episode()
        rates.append(trainer.model.actor_learning_rate)
    assert rates == pytest.approx([3e-4] * cut_at + [3e-5] * (4 - cut_at))
    group = trainer.model.actor.optimizer.param_groups[0]
    trainer.model.train(gradient_steps=1, batch_size=4)
    assert group["lr"] == pytest.approx(3e-5) and trainer.model.critic.optimizer.param_groups[0]["lr"] == 1e-4


def test_failed_evaluation_starts_are_run_again_guided(tmp_path):
    """mge_guide_failures: once the I guided episodes are over, the next episodes after an evaluation
    start from the starts it failed (at most that many, in their order), the MPC acts in them and
    their stored steps are demonstrations; an evaluation within the first I episodes queues nothing."""
    import dataclasses

    from vcskill.agents.config import ConfigError
    from vcskill.agents.training import Trainer
    from vcskill.rollout import Ending
    from vcskill.task import TaskConfig

    config = TrainConfig(method="mge", episodes=9, mge_episodes=4, eval_every=3, eval_starts=3, mge_guide_failures=2,
                         tensorboard=False, task=TaskConfig(max_steps=4))
    trainer = Trainer.fresh(config, tmp_path)
    starts = trainer._eval_starts
    real, verdicts = trainer.evaluate, iter(["FFF", "FFF", "SSS"])

    def evaluate():  # the verdicts per start, in order; the physics of the episodes is untouched
        outcomes, first, returns = real()
        endings = [{"S": Ending.SUCCESS, "F": Ending.TIME_OUT}[v] for v in next(verdicts)]
        return [dataclasses.replace(o, ending=e) for o, e in zip(outcomes, endings, strict=True)], first, returns

    trainer.evaluate = evaluate
    resets = []
    reset = trainer.env.reset
    trainer.env.reset = lambda **kw: resets.append(kw.get("options")) or reset(**kw)
    records = [trainer.run_episode() for _ in range(9)]
    assert [r.action_source for r in records] == ["mpc"] * 4 + ["actor"] * 2 + ["mpc"] * 2 + ["actor"]
    assert resets[:6] == [None] * 6 and resets[8] is None  # episode 3's failures were in the MPC phase
    assert resets[6] == starts[0].options() and resets[7] == starts[1].options()  # two of three, in order
    assert trainer.demos.added["mpc"] == sum(r.stored for r in records if r.action_source == "mpc")
    with pytest.raises(ConfigError, match="mge_guide_failures"):
        TrainConfig(method="ddpg", eval_every=5, mge_guide_failures=1)
    with pytest.raises(ConfigError, match="mge_guide_failures"):
        TrainConfig(method="mge", eval_every=0, mge_guide_failures=1)
    with pytest.raises(ConfigError, match="mge_guide_failures"):
        TrainConfig(method="mge", eval_every=2, mge_guide_failures=2)  # the actor would never act


def test_mpc_labels_every_stored_actor_state_with_the_planners_action(tmp_path):
    """mge_mpc_labels (DAgger with the planner): each stored actor step adds one demonstration, the
    MPC's action at that state — inside the planner's box (k ≥ its stiffness floor), not the actor's."""
    from vcskill.agents.mge import EXPLORATION_STIFFNESS_FLOOR
    from vcskill.agents.training import Trainer
    from vcskill.task import TaskConfig

    config = TrainConfig(method="mge", episodes=3, mge_episodes=1, seed=2, mge_mpc_labels=True, tensorboard=False,
                         bc_self_imitation=False, task=TaskConfig(max_steps=8))
    trainer = Trainer.fresh(config, tmp_path)
    records = [trainer.run_episode() for _ in range(3)]
    demos, n_mpc = trainer.demos, records[0].stored
    assert records[0].action_source == "mpc" and {r.action_source for r in records[1:]} == {"actor"}
    assert demos.size() == sum(r.stored for r in records) and demos.added["mpc"] == demos.size()
    labels = demos.actions[n_mpc:demos.size()]
    actor = trainer.model.replay_buffer.real_transitions()["actions"][n_mpc:demos.size()]
    assert np.all(labels[:, 3:] >= 2 * np.array(EXPLORATION_STIFFNESS_FLOOR) - 1 - 1e-6)
    assert not np.allclose(labels, actor)
    assert trainer.exploration.calls >= demos.size()  # one plan per MPC step and per label


def test_full_range_preset_and_its_guards():
    from vcskill.agents.config import ConfigError
    from vcskill.task import TaskConfig

    full = TrainConfig.from_preset("full-range", method="mge")
    assert full.task.train_angle_range_deg == 9.0 and full.task.observe_tilt and full.mge_upright_above_deg == 3.0
    assert full.mge_guide_labels and full.bc_guide_share == 0.25 and not full.bc_self_imitation
    assert full.bc_weight == 0.6 and full.model_eta_online  # cloning weight tuned for the full range; η as the default
    assert full.model_eta_optimistic  # … capped at η0 (tuning seeds 166–207)
    assert TrainConfig.from_toml(full.to_toml()) == full
    with pytest.raises(ConfigError, match="observe_tilt"):
        TrainConfig(mge_upright_above_deg=3.0)  # the guide needs the measured tilt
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
        from vcskill.agents.mge import ModelGuidedExploration

        self.mge = ModelGuidedExploration(task, upright_above_deg=upright_above_deg, **options)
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


def test_optimistic_eta_keeps_the_planner_from_stalling_on_a_jam():
    """A peg that jams 3 mm into the hole: with η estimated online the window sees no motion in y,
    η̂_y reaches 1 within 12 steps, the planner predicts that no push moves the peg and lifts its
    reference instead — it stalls to the time-out. Capped at η0 (model_eta_optimistic), as with the
    constant η, it pushes through and inserts. Both signs."""
    from vcskill.env import PegInHoleEnv
    from vcskill.rollout import Ending, Start, rollout
    from vcskill.task import TaskConfig

    env = PegInHoleEnv(TaskConfig())
    for start in (Start(1.0, 0.0), Start(-1.0, 0.0)):
        stalled = rollout(env, _Guided(env.task, eta_online=True), start, seed=0)
        assert stalled.ending is Ending.TIME_OUT and stalled.depth_mm < 10.0
        assert rollout(env, _Guided(env.task, eta_online=True, eta_optimistic=True), start, seed=0).success
        assert rollout(env, _Guided(env.task), start, seed=0).success


def test_guide_labels_are_the_upright_step_for_every_visited_bridged_state(tmp_path):
    """mge_guide_labels (DAgger): each stored actor state whose measured tilt exceeds the guide's
    threshold joins the cloning set labelled with upright_action; no other state does."""
    from vcskill.agents.cloning import SOURCES
    from vcskill.agents.mge import upright_action
    from vcskill.agents.training import Trainer
    from vcskill.task import TaskConfig

    task = TaskConfig(observe_tilt=True, train_angle_range_deg=9.0, max_steps=8)
    config = TrainConfig(method="mge", episodes=4, mge_episodes=1, seed=2, tensorboard=False, task=task,
                         mge_upright_above_deg=3.0)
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
