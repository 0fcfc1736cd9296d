"""Issue 11 learning mechanisms: mirror symmetry, symmetric actor, BC demo buffer, presets."""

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
    bytes — with the settling refinement turned off, the one physics change since (docs/task.md)."""
    import functools
    from pathlib import Path

    from vcskill.agents import train
    from vcskill.sim import PhysicsConfig

    monkeypatch.setattr("vcskill.sim.robot.PhysicsConfig", functools.partial(PhysicsConfig, settle_refine_after=10**9))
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


def test_consolidation_cuts_the_actor_rate_once_when_learned(tmp_path):
    """consolidate_lr_factor: the first evaluation at ≥ 0.9 multiplies the actor's rate, once."""
    import dataclasses

    from vcskill.agents.training import Trainer
    from vcskill.rollout import Ending
    from vcskill.task import TaskConfig

    config = TrainConfig(method="ddpg", episodes=4, eval_every=1, eval_starts=1, consolidate_lr_factor=0.1,
                         tensorboard=False, task=TaskConfig(max_steps=5))
    trainer = Trainer.fresh(config, tmp_path)
    real, verdicts = trainer.evaluate, iter([Ending.TIME_OUT, Ending.SUCCESS, Ending.SUCCESS, Ending.SUCCESS])

    def evaluate():
        outcomes, first, returns = real()
        ending = next(verdicts)
        return [dataclasses.replace(o, ending=ending) for o in outcomes], first, returns

    trainer.evaluate = evaluate
    rates = []
    for _ in range(4):
        trainer.run_episode()
        rates.append(trainer.model.actor_learning_rate)
    assert rates == pytest.approx([3e-4, 3e-5, 3e-5, 3e-5])
    group = trainer.model.actor.optimizer.param_groups[0]
    trainer.model.train(gradient_steps=1, batch_size=4)
    assert group["lr"] == pytest.approx(3e-5) and trainer.model.critic.optimizer.param_groups[0]["lr"] == 1e-4
