"""Learning benchmark: named config variants × seeds, deterministic eval every 5 episodes.

    PYTHONPATH=src python benchmarks/bench_learning.py --variants default,paper --seeds 100-103 [--workers 2]
    PYTHONPATH=src python benchmarks/bench_learning.py --variants default,w6 --set 'default+w6:cloning.weight=0.6'

Variants are the presets of ``vcskill.agents.config.PRESETS`` (the one place they are defined) and
those made with --set. Per variant: episodes to deterministic ≥ 90 % per seed (median, reached n/N),
final success (ep 110), min over the last 4 evaluations, ±θ success (θ = 0…a° over the training range
a, 5 offsets each; worst |s(+θ)−s(−θ)|, seeds with 1.0 at every θ ∈ −a…a°), actor saturation, Q(s0)
vs MC return, wall time per run. Never run seeds 0–9 here: they are the evaluation seeds.
"""

from __future__ import annotations

import argparse
import csv
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from vcskill.agents.config import PRESETS, merge_changes

VARIANTS: dict[str, dict] = dict(PRESETS)


def parse_seeds(text: str) -> list[int]:
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi or lo) + 1))
    if any(s < 10 for s in seeds):
        raise SystemExit("seeds 0-9 are the evaluation seeds: not here")
    return seeds


def run_one(job):
    name, overrides, seed, episodes, root, method = job
    import torch as th

    from vcskill.agents import TrainConfig, train
    from vcskill.agents.evaluation import evaluate_angles
    from vcskill.agents.policy import load_policy

    th.set_num_threads(1)
    overrides = dict(overrides)
    method = overrides.pop("method", method)  # a variant may name its own method (e.g. mge-td3)
    out = Path(root) / f"{name}-s{seed}"
    config = TrainConfig.from_preset("default", merge_changes(overrides, {
        "method": method, "episodes": episodes, "seed": seed,
        "run": {"eval_every": 5, "tensorboard": False, "checkpoint_every": 1000}}))
    started = time.perf_counter()
    result = train(config, out, plot=False)
    wall = time.perf_counter() - started
    evals = [(r.episode, r.eval_success) for r in result.records if r.eval_success is not None]
    policy = load_policy(out)
    # magnitudes 0…a° over the training range a, each at +θ and −θ (mirror pairs)
    magnitudes = range(int(config.task.train_angle_range_deg) + 1)
    angles = {s.angle_deg: s.success_rate for s in evaluate_angles(policy.act, config.task, magnitudes, trials=5)}
    with open(out / "diagnostics.csv", newline="") as f:  # the run's own, at its last evaluation
        last = list(csv.DictReader(f))[-1]
    sat = [float(last[f"saturated_{n}"]) for n in ("dx_d", "dy_d", "dw_d", "k_x", "k_y", "k_w")]
    q0, mc = float(last["q_start"]), float(last["mc_return"])
    return dict(name=name, seed=seed, to90=result.episodes_to_90_eval, evals=evals, angles=angles,
                wall=wall, q0=q0, mc=mc, sat=sat)


def summarize(rows, episodes):
    by = {}
    for r in rows:
        by.setdefault(r["name"], []).append(r)
    lines = ["| change | seeds | ep to 90 % (per seed) | median | reached | final | min last 4 | ±θ max gap | "
             "1.0 on ±range | Q(s0)/MC | saturated dims | wall s |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, rs in by.items():
        rs.sort(key=lambda r: r["seed"])
        to90 = [r["to90"] for r in rs]
        reached = [t for t in to90 if t is not None]
        med = statistics.median([t if t is not None else 10**6 for t in to90])
        final = np.mean([r["evals"][-1][1] for r in rs])
        minlast = np.mean([min(e for _, e in r["evals"][-4:]) for r in rs])
        gaps = [max(abs(r["angles"][t] - r["angles"][-t]) for t in r["angles"] if t > 0) for r in rs]
        full = sum(all(v == 1.0 for v in r["angles"].values()) for r in rs)
        q = np.mean([r["q0"] for r in rs if r["q0"] is not None] or [np.nan])
        mc = np.mean([r["mc"] for r in rs if r["mc"] is not None] or [np.nan])
        sat = np.mean([r["sat"] for r in rs if r.get("sat")] or [[np.nan] * 6], axis=0)
        sat_text = " ".join(f"{x:.2f}" for x in sat)
        lines.append(
            f"| {name} | {rs[0]['seed']}–{rs[-1]['seed']} | {' '.join(str(t) if t else '–' for t in to90)} | "
            f"{med if med <= episodes else '–'} | {len(reached)}/{len(rs)} | {final:.2f} | {minlast:.2f} | "
            f"{max(gaps):.1f} | {full}/{len(rs)} | {q:.1f}/{mc:.1f} | {sat_text} | "
            f"{np.mean([r['wall'] for r in rs]):.0f} |")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--variants", default="default,paper", help="comma-separated presets or --set variants")
    parser.add_argument("--seeds", default="100-103")
    parser.add_argument("--episodes", type=int, default=110)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--method", default="mge")
    parser.add_argument("--out", default="/tmp/learn/bench")
    parser.add_argument("--set", action="append", default=[], metavar="VARIANT:GROUP.FIELD=VALUE",
                        help="define/extend a variant, e.g. w6:cloning.weight=0.6 (based on 'default' unless "
                             "VARIANT=BASE+NAME; VALUE is JSON)")
    parser.add_argument("--merge", nargs="+", metavar="ROWS.json",
                        help="only print the table of earlier batches' rows.json files (variant names as run)")
    args = parser.parse_args(argv)
    if args.merge:
        rows = [r for path in args.merge for r in json.loads(Path(path).read_text())]
        for r in rows:
            r["angles"] = {float(k): v for k, v in r["angles"].items()}
        print(summarize(rows, args.episodes))
        return 0
    for item in args.set:
        target, _, assignment = item.partition(":")
        base, _, new = target.partition("+")
        if not new:
            base, new = ("default" if target not in VARIANTS else target), target
        path, _, value = assignment.partition("=")
        change: dict = json.loads(value)
        for key in reversed(path.split(".")):
            change = {key: change}
        VARIANTS[new] = merge_changes(VARIANTS.get(new, VARIANTS[base]), change)
    seeds = parse_seeds(args.seeds)
    root = Path(args.out) / time.strftime("%H%M%S")
    jobs = [(v, VARIANTS[v], s, args.episodes, str(root), args.method) for s in seeds for v in args.variants.split(",")]
    rows = []
    root.mkdir(parents=True, exist_ok=True)
    with mp.get_context("spawn").Pool(args.workers) as pool:
        for row in pool.imap_unordered(run_one, jobs):
            rows.append(row)
            (root / "rows.json").write_text(json.dumps(rows, default=str))  # after every run: nothing lost
            curve = " ".join(f"{e:.1f}" for _, e in row["evals"])
            print(f"{row['name']:>12} s{row['seed']} to90={row['to90']} wall={row['wall']:.0f}s "
                  f"angles={[row['angles'][a] for a in sorted(row['angles'])]} evals: {curve}", flush=True)
    print(summarize(rows, args.episodes))
    for v in args.variants.split(","):
        print(v, VARIANTS[v])


if __name__ == "__main__":
    sys.exit(main())
