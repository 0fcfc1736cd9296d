"""MGE's guide acting alone, noise-free, on cells of the robustness suite (issue 20): what its
demonstrations can show the learner there.

The guide is ``make_guide`` with the constant η (the noise-free MPC; docs/search.md), optionally after
the upright guide (``--upright DEG``, standing down below ``--until MM``) and the search guide
(``--search``). Its task observes the tilt and the tip position, as the cell preset's learner does,
and tares the sensor (``--no-tare`` to leave the bias in). Trials: the robustness protocol
(``experiments.cells.cell_trials``: mirror pairs at 0°, ±1°, ±2°, ±3°), ``--trials`` pairs per angle,
seed ``--seed``. Prints success (+θ / −θ) and how the failures ended, per cell:

    python benchmarks/guide_on_cells.py --upright 0.5 --until 6 --search --trials 6 \\
        --cells "friction 0.6,friction 0.8,dry imperfect robot,hole axis ±1°"
"""

from __future__ import annotations

import argparse

import numpy as np

from vcskill.agents.mge import make_guide
from vcskill.experiments.baselines import GuideController
from vcskill.experiments.cells import cell_task, cell_trials, parse_cells
from vcskill.task import TaskConfig


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cells", default="", help="comma-separated cells of experiments.cells.CELLS (default all)")
    parser.add_argument("--upright", type=float, default=0.0, help="upright guide above this tilt [°] (0: none)")
    parser.add_argument("--until", type=float, default=0.0, help="the upright guide stands down below this depth [mm]")
    parser.add_argument("--search", action="store_true", help="the search guide before the MPC")
    parser.add_argument("--no-tare", action="store_true", help="leave the sensor bias in the reading")
    parser.add_argument("--trials", type=int, default=6, help="mirror pairs per angle (default 6)")
    parser.add_argument("--seed", type=int, default=30300)
    args = parser.parse_args(argv)
    if args.until > 0 and args.upright <= 0:
        parser.error("--until is the upright guide's depth: give --upright too")
    try:
        cells = parse_cells(args.cells)
    except ValueError as exc:
        parser.error(str(exc))
    base = TaskConfig(observe_tilt=True, observe_position=True, tare_sensor=not args.no_tare)
    print(f"guide: upright {args.upright}° until {args.until} mm, search {args.search}, tare {not args.no_tare}; "
          f"{args.trials} mirror pairs per angle 0–3°, seed {args.seed}")
    for name, changes in cells.items():
        task = cell_task(base, changes)
        guide = make_guide(task, eta="constant", upright_above_deg=args.upright, search=args.search,
                           upright_until_depth_mm=args.until)
        trials = cell_trials(GuideController(guide), task, args.trials, args.seed)
        plus = np.mean([t["success"] for t in trials if t["angle_deg"] > 0])
        minus = np.mean([t["success"] for t in trials if t["angle_deg"] < 0])
        failures = sorted({t["outcome"] for t in trials if not t["success"]})
        print(f"{name:26s} {np.mean([t['success'] for t in trials]):.2f} (+θ {plus:.2f} / −θ {minus:.2f})"
              f"{'  failures: ' + ', '.join(failures) if failures else ''}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
