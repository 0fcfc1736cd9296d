"""Learning on the user's cell (issue 20, item 5): train on a cell of the robustness suite, evaluate there.

For every (cell, method, seed): a training run on exactly that cell (``experiments.cells.cell_task``:
the nominal cell with the cell's fields; a preset's own ranges and per-episode draws are replaced,
its observation, recipe and sensor tare kept), then its delivered
policy on held-out starts of the same cell (Table II protocol at 0–3°, one mirror pair per angle,
seeds TABLE2_SEED_OFFSET + seed: not the run's 10 evaluation starts). Runs are cached under
OUT/runs/<cell>/<method>/seed-N, so an interrupted study resumes. Prints and writes on_cell.md/.csv:

    cell | method | reached 90 % | median episodes to 90 % | final | held-out +θ | held-out −θ

    python benchmarks/on_cell_learning.py --cells "clearance 0.02 mm,friction 0.6" --methods mge,mge-robust \
        --seeds 0,1,2 --workers 2 --out results/on-cell

Tuning cells that are not in the suite come from --cells-file (a TOML table per cell: TaskConfig fields
over the nominal cell), and a recipe change to try from --overrides (TrainConfig fields, as in a --config
file, over every method's recipe); one row of the tuning in docs/search.md, "Session 14":

    python benchmarks/on_cell_learning.py --cells-file benchmarks/tuning/cells.toml --cells hard,mid \
        --methods mge-cell --overrides benchmarks/tuning/guided-10.toml --seeds 300,301,302 --out results/tune-i10
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import numpy as np

from vcskill.experiments.cells import ROBUSTNESS_ANGLES, parse_cells
from vcskill.experiments.learning import METHOD_LABELS
from vcskill.experiments.sweep import Job, run_sweep
from vcskill.experiments.table1 import write_csv
from vcskill.files import atomic_write_text


def slug(name: str) -> str:
    return "".join(c if c.isalnum() or c in ".-" else "-" for c in name).strip("-")


def jobs_for(cells: dict[str, dict], methods: list[str], seeds: list[int], episodes: int,
             overrides: dict | None = None) -> list[Job]:
    extra = {"overrides": overrides} if overrides else {}  # no key without overrides: cached runs stay valid
    return [Job(f"{slug(cell)}/{method}/seed-{seed}", "vcskill.experiments.learning:training_job",
                {"method": method, "seed": seed, "episodes": episodes, "eval_every": 5,
                 "angles": list(ROBUSTNESS_ANGLES), "cell": changes, **extra},
                cost=120.0)
            for cell, changes in cells.items() for method in methods for seed in seeds]


def read_toml(path: Path, what: str) -> dict:
    try:
        return tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as error:
        raise SystemExit(f"on_cell_learning.py: {what} {path}: {error}") from None


def choose_cells(spec: str, cells_file: Path | None) -> dict[str, dict]:
    """The suite's cells named in ``spec`` (all when empty and no file), or with ``cells_file`` its cells
    (``spec`` then picks among them); every cell is checked against TaskConfig, an unknown field named."""
    from vcskill.experiments.cells import cell_task
    from vcskill.task import ConfigError, TaskConfig

    catalogue = None if cells_file is None else read_toml(cells_file, "--cells-file")
    try:
        cells = parse_cells(spec, catalogue)
    except ValueError as error:
        raise SystemExit(f"on_cell_learning.py: --cells: {error}") from None
    for name, changes in cells.items():
        try:
            cell_task(TaskConfig(), changes)
        except ConfigError as error:
            raise SystemExit(f"on_cell_learning.py: cell {name!r} of {cells_file}: {error}") from None
    return cells


def summarize(cell: str, method: str, results: list[dict]) -> dict:
    reached = [r["episodes_to_90_eval"] for r in results if r["episodes_to_90_eval"] is not None]
    trials = [t for r in results for t in r["table2"]]
    plus = [t["success"] for t in trials if t["angle_deg"] > 0]
    minus = [t["success"] for t in trials if t["angle_deg"] < 0]
    return {"cell": cell, "method": METHOD_LABELS.get(method, method), "runs": len(results),
            "reached_90": len(reached), "median_episodes_to_90": float(np.median(reached)) if reached else None,
            "final": float(np.mean([r["eval_success"][-1] for r in results])),
            "held_out": float(np.mean([t["success"] for t in trials])),
            "held_out_plus": float(np.mean(plus)), "held_out_minus": float(np.mean(minus)),
            "wall_time_s": float(np.mean([r["wall_time_s"] for r in results]))}


def markdown(rows: list[dict]) -> str:
    lines = ["| cell | method | reached 90 % | median episodes to 90 % | final | held-out (+θ / −θ) | s per run |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        median = "–" if r["median_episodes_to_90"] is None else f"{r['median_episodes_to_90']:g}"
        lines.append(f"| {r['cell']} | {r['method']} | {r['reached_90']}/{r['runs']} | {median} | {r['final']:.2f} | "
                     f"{r['held_out']:.2f} ({r['held_out_plus']:.2f} / {r['held_out_minus']:.2f}) | "
                     f"{r['wall_time_s']:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", default="", help="comma-separated cells of experiments.cells.CELLS, or of "
                        "--cells-file (default: all of them)")
    parser.add_argument("--cells-file", type=Path, help="TOML, a table per cell: TaskConfig fields over the "
                        "nominal cell (tuning cells; default: the robustness suite)")
    parser.add_argument("--overrides", type=Path, help="TOML: TrainConfig fields over every method's recipe "
                        "(a change to try, as in a `vcskill train --config` file)")
    parser.add_argument("--methods", default="mge", help="comma-separated sweep methods (default mge)")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated evaluation seeds (default 0,1,2)")
    parser.add_argument("--episodes", type=int, default=110)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("results/on-cell"))
    args = parser.parse_args(argv)
    cells = choose_cells(args.cells, args.cells_file)
    overrides = read_toml(args.overrides, "--overrides") if args.overrides else {}
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    seeds = [int(s) for s in args.seeds.split(",")]
    records = run_sweep(jobs_for(cells, methods, seeds, args.episodes, overrides), args.out / "runs",
                        workers=args.workers, description="on-cell runs")
    rows = []
    for cell in cells:
        for method in methods:
            results = [records[f"{slug(cell)}/{method}/seed-{s}"] for s in seeds]
            done = [r["result"] for r in results if r["status"] == "done"]
            if done:
                rows.append(summarize(cell, method, done))
    text = markdown(rows)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "on_cell.md", text)  # a failed study never leaves a half-written table
    if rows:
        write_csv(args.out / "on_cell.csv", rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
