"""Wall time and learning speed of the agents: one 110-episode run per method, one process.

Prints, per method: wall time of the training loop (periodic evaluations excluded), its ratio to
plain DDPG (target: MGE ≤ 1.5×), env steps, successes, overloads, episodes to 90 % rolling
training success (window 10) and, with --eval-every, episodes to 90 % deterministic success on
the 10 fixed starts. Not a test.

    .venv/bin/python benchmarks/bench_agents.py                      # all methods, 110 episodes
    .venv/bin/python benchmarks/bench_agents.py --methods ddpg mge --episodes 110 --seed 0
    .venv/bin/python benchmarks/bench_agents.py --methods ddpg mge --preset paper   # the paper's settings

It also splits each run's loop time per env step into simulation (``env.step``), MPC planning
(MGE's ``plan``), gradient updates (the learner's ``train``) and the rest, and sets the gradient
time beside that of SB3's plain ``TD3(...).learn`` in the same process (--sb3-steps env steps on a
stand-in env with the same spaces, net_arch 64-64, batch 100, train_freq 1; run before and after
each method, the mean of the two): a ratio, from which the machine's speed cancels (target:
default MGE ≤ 1.5 ms/step where SB3's TD3 takes ≈ 2.7, a ratio ≤ 0.55).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

from vcskill.agents import METHODS, TrainConfig, train
from vcskill.agents.config import PRESETS
from vcskill.agents.mge import ModelGuidedExploration
from vcskill.env import PegInHoleEnv

SPENT: dict[str, float] = {}


def _timed(cls, name: str, key: str) -> None:
    """Accumulate the wall time of ``cls.name`` in SPENT[key]."""
    original = getattr(cls, name)

    def wrapper(self, *args, **kwargs):
        started = time.perf_counter()
        try:
            return original(self, *args, **kwargs)
        finally:
            SPENT[key] = SPENT.get(key, 0.0) + time.perf_counter() - started

    setattr(cls, name, wrapper)


def _time_learners() -> None:
    from vcskill.agents.algorithms import ALGORITHMS

    _timed(PegInHoleEnv, "step", "sim")
    _timed(ModelGuidedExploration, "plan", "mpc")
    for cls in ALGORITHMS.values():
        _timed(cls, "train", "grad")


class _StandIn(gym.Env):
    """The spaces of PegInHoleEnv, random observations and rewards, episodes of 200 steps (cheap)."""

    def __init__(self, like: PegInHoleEnv):
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self._rng, self._t = np.random.default_rng(0), 0

    def _obs(self):
        return self._rng.normal(size=self.observation_space.shape).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._t = 0
        return self._obs(), {}

    def step(self, action):
        self._t += 1
        return self._obs(), float(self._rng.normal()), False, self._t >= 200, {}


def sb3_td3_grad_ms(steps: int, seed: int = 0) -> float:
    """Milliseconds of SB3 ``TD3.train`` per env step of a plain ``TD3.learn`` (after learning_starts)."""
    from stable_baselines3 import TD3

    class SB3TD3(TD3):  # our own subclass, so that timing it never counts our learners' calls
        pass

    _timed(SB3TD3, "train", "sb3")
    like = PegInHoleEnv()
    model = SB3TD3("MlpPolicy", _StandIn(like), learning_rate=1e-4, batch_size=100, train_freq=1, gradient_steps=1,
                   learning_starts=100, policy_kwargs=dict(net_arch=[64, 64]), seed=seed, device="cpu", verbose=0)
    like.close()
    SPENT.pop("sb3", None)
    model.learn(steps + 100)
    return 1e3 * SPENT.pop("sb3") / steps


def _print_tables(args, root: Path, rows: list[dict], sb3_runs: list[float]) -> None:
    base = next((r["loop_s"] for r in rows if r["method"] == "ddpg"), None)
    print(f"\n{args.episodes} episodes, seed {args.seed}, preset {args.preset}, one process, torch 1 thread; "
          f"runs in {root}")
    print(f"{'method':>8} {'wall s':>8} {'x DDPG':>7} {'steps':>6} {'succ':>5} {'overl':>6} {'90% roll':>9}"
          f" {'90% eval':>9} {'final eval':>10}")
    for r in rows:
        ratio = f"{r['loop_s'] / base:.2f}" if base else "-"
        print(f"{r['method']:>8} {r['loop_s']:8.1f} {ratio:>7} {r['steps']:6d} {r['successes']:5d} {r['overloads']:6d}"
              f" {str(r['to_90_rolling'] or '-'):>9} {str(r['to_90_eval'] or '-'):>9} {str(r['final_eval']):>10}")
    print("\nper env step [ms] (evaluations included in sim when --eval-every > 0); SB3: the gradient time of SB3's "
          f"TD3.learn ({args.sb3_steps} steps, net_arch 64-64, batch 100, train_freq 1), the mean of its runs just "
          "before and after this method's; grad/SB3 their ratio")
    print(f"{'method':>8} {'sim':>6} {'mpc':>6} {'grad':>6} {'rest':>6} {'total':>6} {'SB3':>6} {'grad/SB3':>8}")
    for r in rows:
        split = r["ms_per_step"]
        total = 1e3 * r["loop_s"] / r["steps"]
        known = sum(split.get(k, 0.0) for k in ("sim", "mpc", "grad"))
        sb3 = r.get("sb3_td3_grad_ms")
        ratio = f"{sb3:6.2f} {split.get('grad', 0.0) / sb3:8.2f}" if sb3 else f"{'-':>6} {'-':>8}"
        print(f"{r['method']:>8} " + " ".join(f"{split.get(k, 0.0):6.2f}" for k in ("sim", "mpc", "grad"))
              + f" {total - known:6.2f} {total:6.2f} {ratio}")
    if sb3_runs:
        print("SB3 TD3.learn gradient ms/step, in order: " + " ".join(f"{ms:.2f}" for ms in sb3_runs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["ddpg", "mge", "imr", "td3", "sac", "mge-td3", "mge-sac"],
                        choices=list(METHODS))
    parser.add_argument("--episodes", type=int, default=110)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=0)
    parser.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--json", help="also write the table as JSON")
    parser.add_argument("--preset", choices=list(PRESETS), default="default")
    parser.add_argument("--sb3-steps", type=int, default=3000,
                        help="env steps of the SB3 TD3 reference (0: skip it)")
    args = parser.parse_args()
    th.set_num_threads(1)
    sb3_runs = [sb3_td3_grad_ms(args.sb3_steps, args.seed)] if args.sb3_steps else []
    _time_learners()

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vcskill-bench-"))
    rows = []
    for method in args.methods:
        run = {"eval_every": args.eval_every, "tensorboard": False}
        if not args.eval_every:  # nothing for the freeze and the best policy to act on
            run.update(freeze_actor=False, keep_best_policy=False)
        config = TrainConfig.from_preset(args.preset, {"method": method, "episodes": args.episodes,
                                                       "seed": args.seed, "run": run})
        SPENT.clear()
        started = time.perf_counter()
        result = train(config, root / f"{method}-{args.seed}", plot=False)
        total = time.perf_counter() - started
        records = result.records
        rows.append(dict(
            method=method, loop_s=result.wall_time_s - result.eval_time_s, eval_s=result.eval_time_s, total_s=total,
            steps=records[-1].total_steps,
            successes=sum(r.success for r in records), overloads=sum(r.overloads for r in records),
            to_90_rolling=result.episodes_to_90_rolling, to_90_eval=result.episodes_to_90_eval,
            final_eval=next((r.eval_success for r in reversed(records) if r.eval_success is not None), None),
            ms_per_step={k: 1e3 * v / records[-1].total_steps for k, v in SPENT.items()},
        ))
        if args.sb3_steps:  # SB3's reference again, so that each run sits between two of them
            sb3_runs.append(sb3_td3_grad_ms(args.sb3_steps, args.seed))
            rows[-1]["sb3_td3_grad_ms"] = 0.5 * (sb3_runs[-2] + sb3_runs[-1])
        print(json.dumps(rows[-1]), flush=True)
    _print_tables(args, root, rows, sb3_runs)
    if args.json:
        Path(args.json).write_text(json.dumps(dict(rows=rows, sb3_td3_grad_ms=sb3_runs), indent=2))


if __name__ == "__main__":
    main()
