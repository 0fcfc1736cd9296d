"""CrossQ (Bhatt et al. 2024, from SBX, the JAX port of Stable-Baselines3) on the insertion task.

The off-the-shelf peer a user would pick today for sample efficiency, trained as a user would:
``CrossQ("MlpPolicy", gym.make("vcskill/PegInHole2D-v0"))`` with SBX's defaults and SB3's ``learn``
(auto-reset: an overload ends the episode and the next one starts from the LPPR-recovered state,
as in our loop). Every 5 episodes its deterministic policy is evaluated on the same 10 fixed
starts as our learners (``vcskill.rollout.evaluation_starts``); after training, Table-II-style
mirror pairs at 0…3° check both signs of tilt. Needs the optional extra: ``pip install
'vcskill[crossq]'`` (sbx-rl, JAX on the CPU).

    python benchmarks/bench_crossq.py --seeds 0 1 2 --episodes 110 [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import vcskill  # noqa: E402,F401  (registers the env)
from vcskill.agents.evaluation import evaluate_angles, evaluate_starts  # noqa: E402
from vcskill.env import PegInHoleEnv  # noqa: E402
from vcskill.rollout import evaluation_starts  # noqa: E402


def train_crossq(seed: int, episodes: int, eval_every: int = 5) -> dict:
    from sbx import CrossQ
    from stable_baselines3.common.callbacks import BaseCallback

    env = gym.make("vcskill/PegInHole2D-v0")
    model = CrossQ("MlpPolicy", env, seed=seed, verbose=0)
    eval_env = PegInHoleEnv()
    starts = evaluation_starts(eval_env.task, 10)

    def policy(obs):
        return model.predict(np.asarray(obs, dtype=np.float32), deterministic=True)[0]

    class Episodes(BaseCallback):
        def __init__(self):
            super().__init__()
            self.done = 0
            self.evals: list[tuple[int, float]] = []

        def _on_step(self) -> bool:
            if self.locals["dones"][0]:
                self.done += 1
                if self.done % eval_every == 0:
                    outcomes = evaluate_starts(policy, eval_env, starts)
                    self.evals.append((self.done, float(np.mean([o.success for o in outcomes]))))
            return self.done < episodes

    callback = Episodes()
    started = time.perf_counter()
    model.learn(total_timesteps=episodes * 100, callback=callback)
    wall = time.perf_counter() - started
    reached = next((e for e, s in callback.evals if s >= 0.9), None)
    signs = evaluate_angles(policy, eval_env.task, [0, 1, 2, 3], trials=5)
    return {"seed": seed, "evals": callback.evals, "episodes_to_90": reached,
            "final": callback.evals[-1][1] if callback.evals else None, "steps": int(model.num_timesteps),
            "wall_time_s": wall, "signed_success": {s.angle_deg: s.success_rate for s in signs}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--episodes", type=int, default=110)
    parser.add_argument("--json", help="write the per-seed results here")
    args = parser.parse_args(argv)
    try:
        import sbx  # noqa: F401
    except ImportError:
        print("bench_crossq: needs sbx-rl (pip install 'vcskill[crossq]'); skipped")
        return 0
    results = []
    print(f"{'seed':>4} {'to 90 %':>8} {'final':>6} {'steps':>6} {'wall s':>7}  signed success at ±0…3°")
    for seed in args.seeds:
        r = train_crossq(seed, args.episodes)
        results.append(r)
        print(f"{seed:>4} {str(r['episodes_to_90']):>8} {r['final']:>6.2f} {r['steps']:>6} {r['wall_time_s']:>7.0f}  "
              + " ".join(f"{a:+g}:{s:.1f}" for a, s in r["signed_success"].items()), flush=True)
        if args.json:  # after every seed: an interrupted study keeps what it measured
            with open(args.json, "w") as f:
                json.dump(results, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
