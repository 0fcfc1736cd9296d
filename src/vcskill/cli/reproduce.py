"""Reproduce the paper's experiments; CSV, Markdown and PNG files with the paper's numbers beside ours.

  vcskill reproduce table1 [--tuples 1000] [--seed S] [--out DIR] [--training-data]
      one-step prediction accuracy of Prior, Linear, Average (NIW) and KLMF (Table I), and an
      ablation over n and η on a separate tuning seed.
  vcskill reproduce {fig4,table2,fig5,all} [--runs 10] [--episodes 110] [--methods ddpg,imr,mge,td3,sac]
                    [--workers N] [--ray ADDRESS] [--out DIR] [--quick]
      a sweep of (method, seed) training runs — a local process pool by default, Ray with --ray
      (an address, or "local") — then Fig. 4 (learning curves), Table II (success against the
      initial angle, with the non-learned rows) and Fig. 5 (LPPR events of the MGE runs).
      Finished runs are cached under OUT/runs: an interrupted sweep resumes, a finished one is
      not recomputed. --quick: 2 runs × 6 episodes × (ddpg, mge), 200 Table I tuples.
  vcskill reproduce robustness [--methods mge,ddpg,td3] [--cells NAME,...] [--runs 10] [--pairs 1] [--out DIR]
      the methods' runs of the sweep in OUT/runs (trained first when missing) and the non-learned
      controllers evaluated on the cells of the robustness suite (friction, clearance, hole
      offset, sensor bias and noise, stiffness error, hole axis, compliance centre, and a combined
      "dry imperfect robot"; vcskill.experiments.cells): robustness.{csv,md,png}, methods × cells.
  vcskill reproduce offsets [--out DIR]
      success against the hidden hole offset (−2…2 mm in 0.25 mm steps, tilts −3°, 0°, +3°) at
      μ 0.2 and 0.6 for every baseline (the spiral search and the search guide among them) and the
      first run of each --methods in OUT/runs that exists: offsets.{csv,md,png}.

  --task FIELD=VALUE (repeatable) trains every run of fig4/table2/fig5 on another cell, e.g.
  --task friction=0.4; give such a sweep its own --out (a cached run of another cell is retrained).
  --env ID trains them on a registered vcskill env (vcskill/PegInHole3D-v0, RoundPegInHole3D-v0: the
  3D cells, the square one with its default stall escape; their Table II has no non-learned rows, the
  baselines being planar), and collects Table I there (its exploring controller then pushes with a random
  stiffness per DOF or acts at random).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from vcskill.errors import UsageError

TARGETS = ("table1", "fig4", "table2", "fig5", "robustness", "offsets", "all")
DEFAULT_METHODS = ("ddpg", "imr", "mge", "td3", "sac")
ROBUSTNESS_METHODS = ("mge", "ddpg", "td3")
CELL_SEED_OFFSET = 20_000
"""Run r meets the robustness starts of seed CELL_SEED_OFFSET + r, and so does every baseline's trial r."""
#: Seconds per 110-episode run measured in the full sweep (docs/results.md): the sweep starts the longest first.
RUN_COST_S = {"sac": 78.0, "mge-sac": 78.0, "imr-sac": 80.0, "imr": 39.0, "mge": 38.0, "td3": 36.0, "mge-td3": 38.0,
              "imr-td3": 40.0, "ddpg": 24.0, "mge-warm": 45.0, "imr-x": 40.0}
QUICK = {"runs": 2, "episodes": 6, "methods": ("ddpg", "mge"), "tuples": 200, "eval_every": 3}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vcskill.experiments.sweep import default_workers

    parser.add_argument("target", choices=TARGETS, help="which experiment ('all': every one)")
    parser.add_argument("--tuples", type=int, default=1000, help="table1: (s, a, s') tuples (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="table1: evaluation seed (the ablation uses seed + 1000)")
    parser.add_argument("--no-ablation", action="store_true", help="table1: skip the n × η ablation")
    parser.add_argument("--training-data", action="store_true",
                        help="table1: also Table I on the stored transitions of an MGE and a DDPG run "
                             "(110 episodes, training seed --seed; runs cached in OUT/table1_runs)")
    parser.add_argument("--runs", type=int, default=10, help="independent training runs per method (default 10)")
    parser.add_argument("--episodes", type=int, default=110, help="training episodes per run (default 110)")
    parser.add_argument("--methods", default=None,
                        help=f"comma-separated methods (default {','.join(DEFAULT_METHODS)}; robustness: "
                             f"{','.join(ROBUSTNESS_METHODS)})")
    parser.add_argument("--task", action="append", default=[], metavar="FIELD=VALUE",
                        help="train on another cell: a TaskConfig field for every run (repeatable, TOML value; "
                             "use a separate --out)")
    parser.add_argument("--env", metavar="ID", default=None,
                        help="fig4/table2/fig5: train every run on a registered vcskill env (e.g. "
                             "vcskill/PegInHole3D-v0; use a separate --out); table1: collect there")
    parser.add_argument("--cells", default=None, metavar="NAMES",
                        help="robustness: comma-separated cells of the suite (default: all)")
    parser.add_argument("--pairs", type=int, default=1, metavar="N",
                        help="robustness: mirror pairs per angle, run and cell (default 1: 80 trials a cell over 10 "
                             "runs, one failure moves a sign by 0.03; 5: 400)")
    parser.add_argument("--angles", default="0:9", help="table2: |e_w| in degrees, A:B[:STEP] or A,B,C (default 0:9)")
    parser.add_argument("--eval-every", type=int, default=5,
                        help="deterministic evaluation every N episodes during training (default 5; 0 also turns "
                             "off the actor freeze and the best-policy delivery, which act on it)")
    parser.add_argument("--workers", type=int, default=default_workers(),
                        help=f"local worker processes (default: cores = {default_workers()})")
    parser.add_argument("--ray", metavar="ADDRESS", default=None,
                        help="run the sweep on Ray ('local' or a cluster address; needs vcskill[ray])")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results/)")
    parser.add_argument("--quick", action="store_true", help="a small smoke-sized reproduction")


def parse_methods(spec) -> list[str]:
    from vcskill.experiments.learning import METHOD_LABELS

    names = [m.strip() for m in (spec.split(",") if isinstance(spec, str) else spec) if m.strip()]
    unknown = [m for m in names if m not in METHOD_LABELS]
    if not names or unknown:
        raise UsageError(f"--methods: unknown {unknown or spec!r}; choose from {', '.join(METHOD_LABELS)}")
    if len(set(names)) != len(names):
        raise UsageError(f"--methods: a method is named twice in {spec!r}")
    return names


def parse_table2_angles(spec: str) -> list[float]:
    from vcskill.cli.evaluate import parse_angles

    angles = parse_angles(spec)
    if any(a < 0 or a >= 15 for a in angles):
        raise UsageError(f"--angles: |e_w| must lie in [0°, 15°) (the workspace), got {spec!r}")
    return angles


def _check(args: argparse.Namespace) -> None:
    for name in ("runs", "episodes", "workers", "tuples", "pairs"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name}: must be at least 1, got {getattr(args, name)}")
    if args.tuples < 10:
        raise UsageError(f"--tuples must be at least 10, got {args.tuples}")
    if args.eval_every < 0:
        raise UsageError(f"--eval-every: must be ≥ 0, got {args.eval_every}")


def run(args: argparse.Namespace) -> int:
    if args.quick:
        for key, value in QUICK.items():
            setattr(args, key, value)
    _check(args)
    if args.methods is None:
        args.methods = ",".join(ROBUSTNESS_METHODS if args.target == "robustness" else DEFAULT_METHODS)
    methods = parse_methods(args.methods)
    angles = parse_table2_angles(args.angles)
    args.out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    timing = {}
    if args.target in ("table1", "all"):
        from vcskill.experiments.table1 import run_table1

        t0 = time.perf_counter()
        from vcskill.task import TaskConfig

        task = TaskConfig().updated(dict(_env_fields(args)))
        if args.training_data and task.dofs != "planar":
            raise UsageError("--training-data: Table I on training data is planar; drop it with --env "
                             f"{args.env}")
        result = run_table1(args.out, n_tuples=args.tuples, seed=args.seed, ablation=not args.no_ablation,
                            task=task)
        timing["table1_s"] = time.perf_counter() - t0
        for row in result["rows"]:
            wr = "  –  " if row["winning_rate"] is None else f"{row['winning_rate']:.3f}"
            print(f"{row['model']:<20} winning rate {wr}  mean error {row['mean_error']:.4f}  "
                  f"std {row['error_std']:.4f}")
        print(f"wrote {args.out}/table1.{{csv,md}}, table1_errors.png, table1_ablation.csv")
        if args.training_data:
            from vcskill.experiments.table1_training import format_rows, run_table1_training, target_line

            t0 = time.perf_counter()
            trained = run_table1_training(args.out, seed=args.seed, cache=args.out / "table1_runs")
            timing["table1_training_s"] = time.perf_counter() - t0
            print(f"Table I on training data ({trained['n_tuples']} tuples, {trained['episodes']} episodes):")
            print(format_rows(trained["rows"]))
            print(target_line(trained["rows"]))
            print(f"wrote {args.out}/table1_training.{{csv,md}}, table1_training_errors.npz")
    if args.target == "robustness":
        timing.update(_robustness(args, methods, angles))
    elif args.target == "offsets":
        from vcskill.experiments.baselines import BASELINES
        from vcskill.experiments.offsets import main as offsets_main

        policies = [args.out / "runs" / m / "seed-0" / "run" / "policy.zip" for m in methods]
        offsets_main([*BASELINES, *(str(p) for p in policies if p.exists()), "--out", str(args.out)])
    elif args.target != "table1":
        timing.update(_learning(args, methods, angles))
    timing["total_s"] = time.perf_counter() - started
    timing["workers"] = 1 if args.ray else args.workers
    # one file per target, written atomically; a rerun served from the cache says so ("computed": 0)
    from vcskill.files import atomic_write_text

    atomic_write_text(args.out / f"timing_{args.target}.json", json.dumps(timing, indent=1))
    print(f"wall time {timing['total_s']:.0f} s; results in {args.out}/")
    return 0


def _env_fields(args) -> dict:
    """The TaskConfig fields of --env, its cell's defaults included (registration.ENV_IDS; none without it)."""
    if getattr(args, "env", None) is None:
        return {}
    from vcskill.registration import env_defaults, env_defining_fields

    try:
        return {**env_defaults(args.env), **env_defining_fields(args.env)}
    except ValueError as exc:
        raise UsageError(f"--env: {exc}") from None


def _training_jobs(args, methods: list[str], angles) -> list:
    """One training job per (method, seed) of the sweep, on the --task cell."""
    from vcskill.cli.evaluate import evaluation_task
    from vcskill.experiments.sweep import Job
    from vcskill.task import TaskConfig

    changes = {}
    task_changes = dict(_env_fields(args))
    if args.task:
        from vcskill.cli.evaluate import parse_task_changes

        evaluation_task(TaskConfig(), None, args.task)  # an unknown field fails here, before any run
        task_changes |= parse_task_changes(args.task)
    if task_changes:
        changes = {"overrides": {"task": task_changes}}
    return [
        Job(f"{method}/seed-{seed}", "vcskill.experiments.learning:training_job",
            {"method": method, "seed": seed, "episodes": args.episodes, "eval_every": args.eval_every,
             "angles": angles, **changes}, cost=RUN_COST_S.get(method, 40.0))
        for method in methods for seed in range(args.runs)
    ]


def _learning(args, methods: list[str], angles: list[float]) -> dict:
    import numpy as np

    from vcskill.experiments import analysis
    from vcskill.experiments.baselines import BASELINES
    from vcskill.experiments.sweep import Job, cached, run_sweep
    from vcskill.task import TaskConfig

    jobs = _training_jobs(args, methods, angles)
    task = TaskConfig().updated(dict(_env_fields(args)))
    if args.target in ("table2", "all") and task.dofs == "planar":  # the baselines are planar
        jobs += [Job(f"baseline/{name.replace(' ', '-').replace('(', '').replace(')', '')}",
                     "vcskill.experiments.robustness:baseline_job", {"name": name, "runs": args.runs, "angles": angles},
                     cost=0.5 * args.runs)
                 for name in BASELINES]
    root = args.out / "runs"
    already = sum(cached(job, root) is not None for job in jobs)
    t0 = time.perf_counter()
    records = run_sweep(jobs, root, workers=args.workers, ray_address=args.ray,
                        description="training runs")
    sweep_s = time.perf_counter() - t0
    failed = [k for k, r in records.items() if r["status"] != "done"]
    if failed:
        print(f"{len(failed)} job(s) failed (see OUT/runs/<job>/failed.json); rerun to retry: {', '.join(failed)}")
    runs: dict[str, list[dict]] = {m: [] for m in methods}
    baselines: dict[str, list[dict]] = {}
    for key, record in records.items():
        if record["status"] != "done":
            continue
        result = record["result"]
        if key.startswith("baseline/"):
            baselines[result["name"]] = result["trials"]
        else:
            runs[result["method"]].append(result)
    runs = {m: sorted(r, key=lambda x: x["seed"]) for m, r in runs.items() if r}
    if not runs:
        raise RuntimeError("no training run finished; nothing to analyse (see OUT/runs/*/*/failed.json)")
    if args.target in ("fig4", "all"):
        analysis.fig4(runs, args.out, eval_every=args.eval_every)
        print(f"wrote {args.out}/fig4.{{png,md}}, fig4_summary.csv, fig4_curves.csv")
    if args.target in ("table2", "all"):
        analysis.table2(runs, args.out, baselines, paper=task.dofs == "planar")
        print(f"wrote {args.out}/table2.{{png,md,csv}}")
    if args.target in ("fig5", "all"):
        force_limit = np.asarray(task.force_limit)
        analysis.fig5(runs, args.out, force_limit, method="mge" if "mge" in runs else next(iter(runs)))
        print(f"wrote {args.out}/fig5.{{png,md}}, fig5_summary.csv, fig5_events.csv")
    return {"sweep_s": sweep_s, "jobs": len(jobs), "computed": len(jobs) - already, "cached": already,
            "failed": len(failed)}


def _robustness(args, methods: list[str], angles: list[float]) -> dict:
    """Train what is missing (the runs of a fig4/table2 sweep with the same --angles are reused), then
    evaluate every run and every baseline on the suite of cells."""
    import hashlib

    from vcskill.experiments import cells as cell_suite
    from vcskill.experiments.baselines import BASELINES
    from vcskill.experiments.learning import METHOD_LABELS
    from vcskill.experiments.sweep import Job, run_sweep

    try:
        chosen = cell_suite.parse_cells(args.cells)
    except ValueError as exc:
        raise UsageError(f"--cells: {exc}") from None
    root = args.out / "runs"
    t0 = time.perf_counter()
    trained = run_sweep(_training_jobs(args, methods, angles), root, workers=args.workers,
                        ray_address=args.ray, description="training runs")
    jobs = []
    for key, record in sorted(trained.items()):
        policy = root / key / "run" / "policy.zip"
        if record["status"] != "done" or not policy.exists():
            print(f"{key}: no finished run, left out (see OUT/runs/{key}/failed.json)")
            continue
        digest = hashlib.sha256(policy.read_bytes()).hexdigest()[:16]  # a retrained run is evaluated again
        method, seed = record["result"]["method"], int(record["result"]["seed"])
        jobs.append(Job(f"robustness/{key}", "vcskill.experiments.cells:robustness_job",
                        {"method": method, "policy": str(policy), "policy_sha256": digest, "cells": chosen,
                         "trials": args.pairs, "seed": CELL_SEED_OFFSET + seed},
                        cost=len(chosen) * args.pairs))
    for name in BASELINES:
        slug = name.replace(" ", "-").replace("(", "").replace(")", "")
        jobs += [Job(f"robustness/baseline/{slug}/seed-{seed}", "vcskill.experiments.cells:robustness_job",
                     {"method": name, "baseline": name, "cells": chosen, "trials": args.pairs,
                      "seed": CELL_SEED_OFFSET + seed}, cost=0.3 * len(chosen) * args.pairs)
                 for seed in range(args.runs)]
    records = run_sweep(jobs, root, workers=args.workers, ray_address=args.ray, description="robustness")
    results = [r["result"] for r in records.values() if r["status"] == "done"]
    failed = [k for k, r in records.items() if r["status"] != "done"]
    if failed:
        print(f"{len(failed)} job(s) failed (see OUT/runs/<job>/failed.json): {', '.join(failed)}")
    order = [m for m in methods if any(r["method"] == m for r in results)] + [b for b in BASELINES]
    cell_suite.write_robustness(results, args.out, order, METHOD_LABELS)
    print(f"wrote {args.out}/robustness.{{csv,md,png}}")
    return {"robustness_s": time.perf_counter() - t0, "jobs": len(jobs), "failed": len(failed)}
