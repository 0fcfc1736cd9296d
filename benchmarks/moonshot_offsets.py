"""The robust preset's moonshot row (issue 20, item 6): hole offsets of ±5 mm, zero-shot.

The robust preset trains on offsets of ±2 mm; these cells put the hole up to 5 mm off (drawn
U(−5, 5) mm per trial) on the nominal cell, at μ 0.6, and on the combined "dry imperfect robot".
Each delivered policy of a sweep's runs (``RUNS/<method>/seed-S/run/policy.zip``, seeds 0…--runs−1)
and the spiral search baseline meet them under the robustness protocol of ``vcskill reproduce
robustness`` (``experiments.cells.robustness_job``: mirror pairs at 0°, ±1°, ±2°, ±3°, cell seed
20000 + S), ``--trials`` pairs per angle. Prints success (+θ / −θ) and the overload rate per method
and cell; not a test.

    python benchmarks/moonshot_offsets.py --runs-dir results/sweep/runs --methods mge-robust,mge,spiral
"""

from __future__ import annotations

import argparse
from pathlib import Path

from vcskill.cli.reproduce import CELL_SEED_OFFSET
from vcskill.experiments.cells import CELLS, robustness_job, summarize

OFFSET_MM = 5.0
MOONSHOT_CELLS = {
    "offset ±5 mm": {"hole_offset_range_mm": OFFSET_MM},
    "offset ±5 mm, μ 0.6": {"hole_offset_range_mm": OFFSET_MM, "friction": 0.6},
    "offset ±5 mm, dry imperfect robot": {**CELLS["dry imperfect robot"], "hole_offset_range_mm": OFFSET_MM},
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs-dir", type=Path, default=Path("results/sweep/runs"),
                        help="a sweep's runs folder (OUT/runs of vcskill reproduce)")
    parser.add_argument("--methods", default="mge-robust,mge,spiral",
                        help="sweep methods with runs there, and 'spiral' for the baseline")
    parser.add_argument("--runs", type=int, default=10, help="seeds 0…N−1 of each method")
    parser.add_argument("--trials", type=int, default=2, help="mirror pairs per angle and run")
    args = parser.parse_args(argv)
    for method in [m.strip() for m in args.methods.split(",") if m.strip()]:
        results = []
        for seed in range(args.runs):
            params = {"method": method, "cells": MOONSHOT_CELLS, "trials": args.trials, "seed": CELL_SEED_OFFSET + seed}
            if method == "spiral":
                params["baseline"] = "spiral"
            else:
                policy = args.runs_dir / method / f"seed-{seed}" / "run" / "policy.zip"
                if not policy.exists():
                    parser.error(f"{policy} does not exist: train the sweep first (vcskill reproduce robustness)")
                params["policy"] = str(policy)
            results.append(robustness_job(params, None))
        for row in summarize(results, list(MOONSHOT_CELLS)):
            print(f"{method:12s} {row['cell']:36s} {row['success']:.2f} (+{row['success_plus']:.2f} / "
                  f"-{row['success_minus']:.2f}) overload {row['overload_rate']:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
