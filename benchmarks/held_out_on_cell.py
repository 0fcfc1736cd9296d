"""More held-out starts for an on-cell study (issue 20, item 5: ≥ 0.95 on both signs at 0–3° on held-out starts).

`on_cell_learning.py` tests each delivered policy on one mirror pair per angle (0°, 1°, 2°, 3°: 8
starts a run, 30 a sign over 10 runs), so one failed start moves a sign by 0.03. This script gives
every delivered policy of such a study (OUT/runs/<cell>/<method>/seed-N/run/policy.zip) ``--pairs``
mirror pairs per angle on the cell it was trained on, on seeds TABLE2_SEED_OFFSET + N + 1 (neither
its training evaluation starts nor the study's own held-out starts), and pools the seeds per cell
and method. Writes held_out.{md,csv} next to the runs:

    python benchmarks/held_out_on_cell.py --out results/on-cell-s14 --pairs 5 --workers 2
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from vcskill.experiments.learning import METHOD_LABELS
from vcskill.experiments.robustness import TABLE2_SEED_OFFSET
from vcskill.experiments.table1 import write_csv
from vcskill.files import atomic_write_text

ANGLES = (0.0, 1.0, 2.0, 3.0)


def evaluate_run(job: tuple[str, str, int, str, int]) -> list[dict]:
    """The signed-angle rows of one delivered policy on its own training cell."""
    import torch

    from vcskill.agents.evaluation import evaluate_angles
    from vcskill.agents.policy import load_policy

    torch.set_num_threads(1)
    cell, method, seed, path, pairs = job
    policy = load_policy(path)
    results = evaluate_angles(policy.act, policy.config.task, ANGLES, pairs, seed=TABLE2_SEED_OFFSET + seed + 1)
    return [{"cell": cell, "method": method, "seed": seed, "angle_deg": r.angle_deg, "trials": r.trials,
             "successes": round(r.success_rate * r.trials), "overloads": round(r.overload_rate * r.trials),
             "out_of_workspace": round(r.out_of_workspace_rate * r.trials),
             "time_outs": round(r.timeout_rate * r.trials)} for r in results]


def runs_of(out: Path, cells: list[str], methods: list[str]) -> list[tuple[str, str, int, str]]:
    """(cell folder, method, seed, policy path) of every delivered policy under OUT/runs."""
    found = []
    for path in sorted((out / "runs").glob("*/*/seed-*/run/policy.zip")):
        cell, method, seed = path.parts[-5], path.parts[-4], int(path.parts[-3].removeprefix("seed-"))
        if (not cells or cell in cells) and (not methods or method in methods):
            found.append((cell, method, seed, str(path)))
    return found


def success_rate(rows: list[dict], sign: int | None = None) -> float:
    """Pooled success of the signed-angle rows with tilt sign ``sign`` (+1, −1; None: all)."""
    chosen = [r for r in rows if sign is None or np.sign(r["angle_deg"]) == sign]
    return sum(r["successes"] for r in chosen) / sum(r["trials"] for r in chosen)


def pooled(rows: list[dict]) -> list[dict]:
    """Per (cell, method): runs, the success on +θ, −θ and all, and the failed starts by ending."""
    table = []
    for cell, method in sorted({(r["cell"], r["method"]) for r in rows}):
        mine = [r for r in rows if r["cell"] == cell and r["method"] == method]
        failed = sorted({r["seed"] for r in mine if r["successes"] < r["trials"]})
        table.append({"cell": cell, "method": METHOD_LABELS.get(method, method), "runs": len({r["seed"] for r in mine}),
                      "trials": sum(r["trials"] for r in mine), "held_out": success_rate(mine),
                      "held_out_plus": success_rate(mine, 1), "held_out_minus": success_rate(mine, -1),
                      "overloads": sum(r["overloads"] for r in mine),
                      "out_of_workspace": sum(r["out_of_workspace"] for r in mine),
                      "time_outs": sum(r["time_outs"] for r in mine),
                      "runs_below_1": " ".join(str(s) for s in failed)})
    return table


def markdown(table: list[dict], pairs: int) -> str:
    lines = [f"{pairs} mirror pairs per angle at 0°, 1°, 2°, 3° per run (seeds TABLE2_SEED_OFFSET + seed + 1)", "",
             "| cell | method | runs | trials | held-out (+θ / −θ) | overloads / workspace / time-outs "
             "| runs below 1.0 |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {r['cell']} | {r['method']} | {r['runs']} | {r['trials']} | {r['held_out']:.2f} "
              f"({r['held_out_plus']:.2f} / {r['held_out_minus']:.2f}) | {r['overloads']} / {r['out_of_workspace']} / "
              f"{r['time_outs']} | {r['runs_below_1'] or '–'} |" for r in table]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="an on_cell_learning.py output folder")
    parser.add_argument("--cells", default="", help="comma-separated cell folders under OUT/runs (default: all)")
    parser.add_argument("--methods", default="", help="comma-separated methods (default: all)")
    parser.add_argument("--pairs", type=int, default=5, help="mirror pairs per angle (default 5: 40 starts a run)")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.pairs < 1:
        raise SystemExit(f"held_out_on_cell.py: --pairs must be ≥ 1, got {args.pairs}")
    split = [[x.strip() for x in spec.split(",") if x.strip()] for spec in (args.cells, args.methods)]
    runs = runs_of(args.out, *split)
    if not runs:
        raise SystemExit(f"held_out_on_cell.py: no delivered policy under {args.out / 'runs'} for those cells "
                         "and methods")
    jobs = [(*run, args.pairs) for run in runs]
    rows = []
    with ProcessPoolExecutor(max_workers=max(1, args.workers)) as pool:
        for done, run_rows in enumerate(pool.map(evaluate_run, jobs), start=1):
            rows += run_rows
            ok = sum(r["successes"] for r in run_rows)
            print(f"[{done}/{len(jobs)}] {run_rows[0]['cell']} {run_rows[0]['method']} seed {run_rows[0]['seed']}: "
                  f"{ok}/{sum(r['trials'] for r in run_rows)}", flush=True)
    text = markdown(pooled(rows), args.pairs)
    print(text)
    atomic_write_text(args.out / "held_out.md", text)
    write_csv(args.out / "held_out.csv", rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
