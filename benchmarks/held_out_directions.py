"""Held-out success per tilt direction of a spatial task (issue 21, item 5: ≥ 0.95 in every direction at θ ≤ 3°).

Every delivered policy of a sweep (OUT/runs/METHOD/seed-N/run/policy.zip, e.g. from `vcskill reproduce
table2 --env vcskill/PegInHole3D-v0`) meets ``--trials`` seeded offsets per (tilt direction φ, θ) —
``--directions`` evenly spaced φ, θ in ``--angles`` — on seeds TABLE2_SEED_OFFSET + N + 1 (neither its
training evaluation starts nor its Table II starts). Pools the seeds; writes directions.{csv,md,png}
(heatmap direction × θ per method) next to the runs:

    python benchmarks/held_out_directions.py --out results/3d-square --methods mge,ddpg,td3

``--task FIELD=VALUE`` (repeatable, as ``vcskill evaluate --task``) changes the task the policies meet, e.g.
``--task stall_escape_after=3 --suffix=-escape``: the same policies deployed with the stall escape, written
to directions-escape.{csv,md,png}.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from vcskill.agents.evaluation import evaluate_directions
from vcskill.agents.policy import load_policy
from vcskill.cli.evaluate import evaluation_task
from vcskill.errors import UsageError
from vcskill.experiments.learning import METHOD_LABELS
from vcskill.experiments.robustness import TABLE2_SEED_OFFSET
from vcskill.experiments.table1 import write_csv
from vcskill.files import atomic_write_text


def method_rows(runs: Path, method: str, angles: list[float], directions: int, trials: int,
                task_specs: list[str] | None = None) -> list[dict]:
    """One row per (seed, φ, θ) of the method's delivered policies, on their task with ``task_specs``."""
    rows = []
    def seed_of(path: Path) -> int:  # OUT/runs/METHOD/seed-N/run/policy.zip -> N
        return int(path.parts[-3].removeprefix("seed-"))

    for run in sorted((runs / method).glob("seed-*/run/policy.zip"), key=seed_of):
        seed = seed_of(run)
        policy = load_policy(run)
        task = evaluation_task(policy.config.task, None, task_specs or [])
        results = evaluate_directions(policy.act, task, angles, directions, trials,
                                      seed=TABLE2_SEED_OFFSET + seed + 1)
        rows += [{"method": method, "seed": seed, "direction_deg": d, "angle_deg": a, "trials": r.trials,
                  "success_rate": r.success_rate, "overload_rate": r.overload_rate}
                 for (a, d), r in sorted(results.items())]
        print(f"{method} seed {seed}: {np.mean([r.success_rate for r in results.values()]):.2f}", flush=True)
    return rows


def pooled(rows: list[dict], method: str, angles: list[float]) -> tuple[list[float], np.ndarray]:
    """(directions, success[direction, θ]) pooled over the method's seeds."""
    mine = [r for r in rows if r["method"] == method]
    directions = sorted({r["direction_deg"] for r in mine})
    grid = np.array([[np.mean([r["success_rate"] for r in mine if r["direction_deg"] == d and r["angle_deg"] == a])
                      for a in angles] for d in directions])
    return directions, grid


def markdown(rows: list[dict], methods: list[str], angles: list[float], task_specs: list[str] | None = None) -> str:
    lines = [f"Deployed with --task {' --task '.join(task_specs)}.", ""] if task_specs else []
    for method in methods:
        directions, grid = pooled(rows, method, angles)
        seeds = len({r["seed"] for r in rows if r["method"] == method})
        lines += [f"**{METHOD_LABELS.get(method, method)}** ({seeds} runs; all {grid.mean():.2f}, worst cell "
                  f"{grid.min():.2f})", "",
                  "| φ \\ θ | " + " | ".join(f"{a:g}°" for a in angles) + " |",
                  "|---|" + "---|" * len(angles)]
        lines += [f"| {d:g}° | " + " | ".join(f"{v:.2f}" for v in grid[i]) + " |" for i, d in enumerate(directions)]
        lines.append("")
    return "\n".join(lines)


def plot(rows: list[dict], methods: list[str], angles: list[float], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(methods), figsize=(2.2 + 1.1 * len(angles) * len(methods), 4.2), squeeze=False)
    for ax, method in zip(axes[0], methods, strict=True):
        directions, grid = pooled(rows, method, angles)
        image = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
        ax.set_xticks(range(len(angles)), [f"{a:g}°" for a in angles])
        ax.set_yticks(range(len(directions)), [f"{d:g}°" for d in directions])
        ax.set_xlabel("tilt θ")
        ax.set_ylabel("tilt direction φ")
        ax.set_title(METHOD_LABELS.get(method, method), fontsize=9)
        for (i, j), v in np.ndenumerate(grid):
            ax.text(j, i, f"{v:.2f}", ha="center", va="center", color="w" if v < 0.6 else "k", fontsize=8)
    fig.colorbar(image, ax=axes[0].tolist(), label="held-out success")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="a sweep's output folder (with runs/)")
    parser.add_argument("--methods", default="mge", help="comma-separated sweep methods (default mge)")
    parser.add_argument("--angles", default="1,2,3", help="tilt magnitudes θ > 0 [°] (default 1,2,3)")
    parser.add_argument("--directions", type=int, default=8, help="evenly spaced tilt directions (default 8)")
    parser.add_argument("--trials", type=int, default=2, help="seeded offsets per (direction, θ) (default 2)")
    parser.add_argument("--task", action="append", default=[], metavar="FIELD=VALUE",
                        help="a TaskConfig field the policies meet changed (repeatable, as vcskill evaluate --task)")
    parser.add_argument("--suffix", default="", help="appended to the output names: directions<SUFFIX>.md")
    args = parser.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    angles = [float(a) for a in args.angles.split(",")]
    if not all(a > 0 for a in angles):
        parser.error("--angles: tilt magnitudes > 0 (0° has no direction)")
    try:
        rows = [row for m in methods
                for row in method_rows(args.out / "runs", m, angles, args.directions, args.trials, args.task)]
    except UsageError as exc:  # a bad --task: say which, not a traceback
        parser.error(str(exc))
    if not rows:
        raise SystemExit(f"no policy under {args.out}/runs/{{{args.methods}}}/seed-*/run/")
    methods = [m for m in methods if any(r["method"] == m for r in rows)]
    text = markdown(rows, methods, angles, args.task)
    print(text)
    name = f"directions{args.suffix}"
    atomic_write_text(args.out / f"{name}.md", text)
    write_csv(args.out / f"{name}.csv", rows)
    plot(rows, methods, angles, args.out / f"{name}.png")
    print(f"wrote {args.out}/{name}.{{md,csv,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
