"""Wall time and learning speed of the agents: one 110-episode run per method, one process.

Prints, per method: wall time of the training loop (periodic evaluations excluded), its ratio to
plain DDPG (target: MGE ≤ 1.5×), env steps, successes, overloads, episodes to 90 % rolling
training success (window 10) and, with --eval-every, episodes to 90 % deterministic success on
the 10 fixed starts. Not a test.

    .venv/bin/python benchmarks/bench_agents.py                      # all methods, 110 episodes
    .venv/bin/python benchmarks/bench_agents.py --methods ddpg mge --episodes 110 --seed 0
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from vcskill.agents import METHODS, TrainConfig, train


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--methods", nargs="+", default=["ddpg", "mge", "imr", "td3", "sac", "mge-td3", "mge-sac"],
                        choices=list(METHODS))
    parser.add_argument("--episodes", type=int, default=110)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eval-every", type=int, default=0)
    parser.add_argument("--out", help="keep the runs here (default: a temporary folder)")
    parser.add_argument("--json", help="also write the table as JSON")
    args = parser.parse_args()

    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="vcskill-bench-"))
    rows = []
    for method in args.methods:
        config = TrainConfig(method=method, episodes=args.episodes, seed=args.seed, eval_every=args.eval_every,
                             tensorboard=False)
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
        ))
        print(json.dumps(rows[-1]), flush=True)
    base = next((r["loop_s"] for r in rows if r["method"] == "ddpg"), None)
    print(f"\n{args.episodes} episodes, seed {args.seed}, one process, torch 1 thread; runs in {root}")
    print(f"{'method':>8} {'wall s':>8} {'x DDPG':>7} {'steps':>6} {'succ':>5} {'overl':>6} {'90% roll':>9}"
          f" {'90% eval':>9} {'final eval':>10}")
    for r in rows:
        ratio = f"{r['loop_s'] / base:.2f}" if base else "-"
        print(f"{r['method']:>8} {r['loop_s']:8.1f} {ratio:>7} {r['steps']:6d} {r['successes']:5d} {r['overloads']:6d}"
              f" {str(r['to_90_rolling'] or '-'):>9} {str(r['to_90_eval'] or '-'):>9} {str(r['final_eval']):>10}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
