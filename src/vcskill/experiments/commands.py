"""Reproduce the paper's experiments and write CSV, Markdown and PNG files beside the paper's numbers.

  vcskill reproduce table1 [--tuples 1000] [--seed S] [--out DIR]
      one-step prediction accuracy of Prior, Linear, Average (NIW) and KLMF (paper Table I),
      plus an ablation over n and η on a separate tuning seed.
"""

from __future__ import annotations

import argparse
from pathlib import Path

TARGETS = ("table1",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("target", choices=TARGETS, help="which experiment")
    parser.add_argument("--tuples", type=int, default=1000, help="table1: (s, a, s') tuples to collect (default 1000)")
    parser.add_argument("--seed", type=int, default=0, help="evaluation seed (the ablation uses seed + 1000)")
    parser.add_argument("--no-ablation", action="store_true", help="table1: skip the n × η ablation")
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results/)")


def run(args: argparse.Namespace) -> int:
    if args.target == "table1":
        from vcskill.experiments.table1 import run_table1

        if args.tuples < 10:
            raise ValueError(f"--tuples must be at least 10, got {args.tuples}")
        result = run_table1(args.out, n_tuples=args.tuples, seed=args.seed, ablation=not args.no_ablation)
        for row in result["rows"]:
            wr = "  –  " if row["winning_rate"] is None else f"{row['winning_rate']:.3f}"
            print(f"{row['model']:<15} winning rate {wr}  mean error {row['mean_error']:.4f}  "
                  f"std {row['error_std']:.4f}")
        print(f"wrote {args.out / 'table1.csv'}, {args.out / 'table1.md'}, {args.out / 'table1_errors.png'}")
    return 0
