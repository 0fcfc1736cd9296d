"""Other cells than ours: a suite of cells a user's robot may be, and every method's success on each.

A *cell* is the physical set-up a policy meets: friction, clearance, where the hole is, the
sensor and the stiffness controller. :data:`NOMINAL_CELL` is the cell everything was tuned on;
:data:`CELLS` changes one of its fields at a time (and one combined "dry imperfect robot"), the
suite of issue 20. :func:`cell_task` puts a cell under a policy's own task (its observation and
training range stay), so a policy trained anywhere is evaluated on exactly the same cells.

Trials follow the Table II protocol at 0–3° (:func:`vcskill.rollout.table2_starts`): mirror pairs
(+θ, o), (−θ, −o) with seeded hidden offsets drawn from the cell's offset range, both signs.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vcskill.env import PegInHoleEnv
from vcskill.experiments.robustness import table2_trials
from vcskill.task import TaskConfig

NOMINAL_CELL: dict = {
    "friction": 0.2, "hole_width_mm": 23.04, "hole_offset_range_mm": 0.5, "compliance_center_mm": 0.0,
    "force_noise_N": 0.0, "sensor_bias_N": 0.0, "stiffness_error": 0.0, "hole_axis_deg": 0.0,
    "chamfer_mm": 0.0, "edge_radius_mm": 0.1, "randomize": {},
}
"""The cell every number before issue 20 was measured on (TaskConfig's defaults)."""

CELLS: dict[str, dict] = {
    "nominal": {},
    "friction 0.1": {"friction": 0.1},
    "friction 0.4": {"friction": 0.4},
    "friction 0.6": {"friction": 0.6},
    "friction 0.8": {"friction": 0.8},
    "clearance 0.02 mm": {"hole_width_mm": 23.02},
    "clearance 0.1 mm": {"hole_width_mm": 23.10},
    "clearance 0.5 mm": {"hole_width_mm": 23.50},
    "offset ±1 mm": {"hole_offset_range_mm": 1.0},
    "offset ±2 mm": {"hole_offset_range_mm": 2.0},
    "sensor bias 3 N": {"sensor_bias_N": 3.0},
    "force noise 1 N": {"force_noise_N": 1.0},
    "stiffness error ±30 %": {"stiffness_error": 0.3},
    "hole axis ±1°": {"hole_axis_deg": 1.0},
    "compliance centre 30 mm": {"compliance_center_mm": 30.0},
    "dry imperfect robot": {"friction": 0.6, "hole_offset_range_mm": 1.0, "sensor_bias_N": 2.0,
                             "force_noise_N": 1.0, "stiffness_error": 0.2, "hole_axis_deg": 0.5},
}
"""The robustness suite (issue 20, item 4): name -> changes to :data:`NOMINAL_CELL`."""

ROBUSTNESS_ANGLES = (0.0, 1.0, 2.0, 3.0)
"""Tilt magnitudes of the robustness trials: the training range, both signs."""


def cell_task(base: TaskConfig, changes: dict) -> TaskConfig:
    """``base`` on the nominal cell with ``changes``; every other field (the observation, the training
    range, the limits) stays ``base``'s. An unknown field is a ConfigError naming it."""
    return base.updated({**NOMINAL_CELL, **changes})


def parse_cells(spec: str | None, catalogue: dict[str, dict] | None = None) -> dict[str, dict]:
    """'friction 0.4,offset ±2 mm' -> those cells of ``catalogue`` (default CELLS; None or '' -> all)."""
    catalogue = CELLS if catalogue is None else catalogue
    if not spec:
        return dict(catalogue)
    names = [n.strip() for n in spec.split(",") if n.strip()]
    unknown = [n for n in names if n not in catalogue]
    if unknown:
        raise ValueError(f"unknown cell(s) {unknown}; choose from {', '.join(catalogue)}")
    return {n: catalogue[n] for n in names}


def cell_trials(controller, task: TaskConfig, trials: int, seed: int,
                angles: Sequence[float] = ROBUSTNESS_ANGLES) -> list[dict]:
    """``trials`` mirror pairs per angle on ``task``'s cell; the env is seeded, so the per-episode draws
    of the cell (sensor bias, stiffness error, hole axis) are reproducible too."""
    env = PegInHoleEnv(task)
    env.reset(seed=seed)
    return table2_trials(env, controller, angles, trials, seed)


def robustness_job(params: dict, out_dir) -> dict:
    """Sweep job: one controller on every cell of ``params["cells"]``.

    params: method (a label), cells {name: changes}, trials, seed, and either ``policy`` (a policy.zip
    or run folder: evaluated on its own task's observation) or ``baseline`` (a BASELINES name).
    """
    from vcskill.experiments.baselines import make_baseline
    from vcskill.rollout import PolicyController

    if params.get("policy"):
        import torch

        from vcskill.agents.policy import load_policy

        torch.set_num_threads(1)
        policy = load_policy(params["policy"])
        base, make = policy.config.task, (lambda task: PolicyController(policy.act))
    else:
        base, make = TaskConfig(), (lambda task: make_baseline(params["baseline"], task))
    angles = params.get("angles", ROBUSTNESS_ANGLES)
    results = {}
    for name, changes in params["cells"].items():
        task = cell_task(base, changes)
        results[name] = cell_trials(make(task), task, int(params["trials"]), int(params["seed"]), angles)
    return {"method": params["method"], "seed": params.get("seed"), "cells": results}


def summarize(results: list[dict], cells: Sequence[str]) -> list[dict]:
    """One row per (method, cell): trials, success over all, at +θ > 0 and at −θ < 0."""
    by_method: dict[str, dict[str, list[dict]]] = {}
    for result in results:
        for cell, trials in result["cells"].items():
            by_method.setdefault(result["method"], {}).setdefault(cell, []).extend(trials)
    rows = []
    for method, per_cell in by_method.items():
        for cell in cells:
            trials = per_cell.get(cell, [])
            if not trials:
                continue
            success = np.array([t["success"] for t in trials], dtype=float)
            angle = np.array([t["angle_deg"] for t in trials])
            rows.append({"method": method, "cell": cell, "trials": len(trials), "success": success.mean(),
                         "success_plus": success[angle > 0].mean(), "success_minus": success[angle < 0].mean(),
                         "overload_rate": float(np.mean([t["outcome"] == "overload" for t in trials]))})
    return rows


def markdown(rows: list[dict], cells: Sequence[str], methods: Sequence[str], labels: dict) -> str:
    """Methods × cells: success with both signs pooled, and the worse sign of tilt (θ ≠ 0) beside it when
    it is lower."""
    index = {(r["method"], r["cell"]): r for r in rows}
    lines = ["| method | " + " | ".join(cells) + " |", "|---" * (len(cells) + 1) + "|"]
    for method in methods:
        cells_text = []
        for cell in cells:
            row = index.get((method, cell))
            if row is None:
                cells_text.append("–")
                continue
            worse = min(row["success_plus"], row["success_minus"])
            text = f"{row['success']:.2f}"
            cells_text.append(f"{text} (worse sign {worse:.2f})" if worse < row["success"] - 0.005 else text)
        lines.append(f"| {labels.get(method, method)} | " + " | ".join(cells_text) + " |")
    return "\n".join(lines) + "\n"


def heatmap(rows: list[dict], cells: Sequence[str], methods: Sequence[str], labels: dict, path: Path) -> None:
    """Methods × cells success (both signs pooled) as an annotated heatmap PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from vcskill.files import atomic_write_with

    index = {(r["method"], r["cell"]): r["success"] for r in rows}
    grid = np.array([[index.get((m, c), np.nan) for c in cells] for m in methods])
    fig, ax = plt.subplots(figsize=(1.0 + 0.62 * len(cells), 1.2 + 0.42 * len(methods)))
    image = ax.imshow(grid, vmin=0.0, vmax=1.0, cmap="RdYlGn", aspect="auto")
    for i in range(len(methods)):
        for j in range(len(cells)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.2f}", ha="center", va="center", fontsize=7)
    ax.set_xticks(range(len(cells)), cells, rotation=55, ha="right", fontsize=8)
    ax.set_yticks(range(len(methods)), [labels.get(m, m) for m in methods], fontsize=8)
    ax.set_title("deterministic success on other cells (0–3°, both signs of tilt)", fontsize=9)
    fig.colorbar(image, ax=ax, fraction=0.03, pad=0.02)
    fig.tight_layout()
    atomic_write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    plt.close(fig)


def write_robustness(results: list[dict], out: Path, methods: Sequence[str], labels: dict) -> list[dict]:
    """robustness.csv (per method × cell, per sign), robustness.md and robustness.png in ``out``."""
    from vcskill.experiments.table1 import write_csv
    from vcskill.files import atomic_write_text

    cells = [c for c in CELLS if any(c in r["cells"] for r in results)]
    rows = summarize(results, cells)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "robustness.csv", rows)
    atomic_write_text(out / "robustness.md", markdown(rows, cells, methods, labels))
    heatmap(rows, cells, methods, labels, out / "robustness.png")
    return rows
