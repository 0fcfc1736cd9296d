"""Both signs of tilt inside the training range, for every trained run of a sweep.

For each method folder under SWEEP/runs, each seed's final policy is evaluated deterministically
at θ = 0…3° (``--max-angle``) on ``--trials`` mirror pairs (+θ, o), (−θ, −o) (``vcskill evaluate``'s protocol), and
the learning curve is read back. Prints per method: episodes to 90 % deterministic success
(median, how many seeds), the success at episode 110 and the least of the last 4 evaluations
(means over seeds), the largest |success(+θ) − success(−θ)| over seeds and θ, and how many seeds
insert at 1.0 from every θ ∈ −3…3°.

    python benchmarks/bench_signs.py results/sweep --methods mge,mge-paper --trials 5
"""

from __future__ import annotations

import argparse
import json
import statistics
from pathlib import Path

import numpy as np

from vcskill.agents.evaluation import evaluate_angles
from vcskill.agents.policy import load_policy


def seed_row(seed_dir: Path, trials: int, angles=(0, 1, 2, 3)) -> dict:
    result = json.loads((seed_dir / "result.json").read_text())["result"]
    policy = load_policy(seed_dir / "run")
    signed = {s.angle_deg: s.success_rate for s in evaluate_angles(policy.act, policy.config.task, angles, trials)}
    evals = result["eval_success"]
    return {"seed": result["seed"], "to90": result["episodes_to_90_eval"], "final": evals[-1], "min4": min(evals[-4:]),
            "gap": max(abs(signed[float(a)] - signed[float(-a)]) for a in angles if a),
            "all_one": all(v == 1.0 for v in signed.values()), "signed": signed, "wall": result["wall_time_s"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", type=Path, help="the --out folder of `vcskill reproduce`")
    parser.add_argument("--methods", help="comma-separated method folders (default: all)")
    parser.add_argument("--trials", type=int, default=5, help="mirror pairs per angle (default 5)")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    parser.add_argument("--max-angle", type=int, default=3, help="test θ = 0…this many degrees (default 3)")
    args = parser.parse_args(argv)
    methods = args.methods.split(",") if args.methods else sorted(p.name for p in (args.sweep / "runs").iterdir())
    angles = tuple(range(args.max_angle + 1))
    print("| method | seeds | episodes to 90 % (median) | reached | final | min of last 4 | ±θ max gap | "
          f"1.0 at every θ ∈ −{args.max_angle}…{args.max_angle}° | wall s / run |")
    print("|---|---|---|---|---|---|---|---|---|")
    every = {}
    for method in methods:
        folders = sorted((args.sweep / "runs" / method).glob("seed-*"), key=lambda p: int(p.name.split("-")[1]))
        rows = [seed_row(f, args.trials, angles) for f in folders if (f / "result.json").is_file()]
        if not rows:
            continue
        every[method] = rows
        to90 = [r["to90"] for r in rows]
        reached = [t for t in to90 if t is not None]
        median = statistics.median([t if t is not None else float("inf") for t in to90])
        print(f"| {method} | {len(rows)} | {median if np.isfinite(median) else '–'} | {len(reached)}/{len(rows)} | "
              f"{np.mean([r['final'] for r in rows]):.2f} | {np.mean([r['min4'] for r in rows]):.2f} | "
              f"{max(r['gap'] for r in rows):.1f} | {sum(r['all_one'] for r in rows)}/{len(rows)} | "
              f"{np.mean([r['wall'] for r in rows]):.0f} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(every, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
