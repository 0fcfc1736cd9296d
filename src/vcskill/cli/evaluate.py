"""Evaluate a trained policy deterministically over initial tilts, both signs (Table II protocol).

For each tilt magnitude θ in --angles, --trials mirror pairs of noise-free episodes: (+θ, o) and
(−θ, −o), with hidden lateral hole offsets o drawn (seeded by --seed) from the training range
(±0.5 mm). The task is mirror-symmetric, so a learned skill inserts from both. Prints the
success at +θ, −θ and both side by side, then per signed angle the mean steps to insert
(successful trials), how the others ended (overload, leaving the workspace, time-out, simulation
error) and the peak wrench.

On another cell: --task FIELD=VALUE (repeatable; any TaskConfig field, docs/task.md, e.g.
friction=0.6, hole_offset_range_mm=2, sensor_bias_N=3) changes the cell the policy meets, and
--cell NAME starts from one of the robustness suite's cells (`vcskill reproduce robustness`).

examples:
  vcskill evaluate runs/mge-0 --angles 0:9 --trials 10
  vcskill evaluate runs/mge-0/policy.zip --angles 0,3,6 --trials 5 --csv table2-mge.csv
  vcskill evaluate runs/mge-0 --angles 0:3 --task friction=0.6 --task hole_offset_range_mm=1
  vcskill evaluate runs/mge-0 --angles 0:3 --cell "dry imperfect robot"
  vcskill evaluate runs/square-0 --angles 1:3 --directions 8 --trials 3

A run trained on a spatial task (`vcskill train --env vcskill/PegInHole3D-v0`, or the round peg) tilts
in every direction: with --directions N, each θ > 0 is tested in N evenly spaced tilt directions
(φ = k · 360°/N; a −θ is a +θ at φ + 180°), --trials seeded offsets each, and the success is printed
per direction.
"""

from __future__ import annotations

import argparse
import math

from vcskill.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", metavar="RUN", help="a run folder written by `vcskill train`, or its policy.zip")
    parser.add_argument("--angles", default="0:9", metavar="SPEC",
                        help="tilt magnitudes in degrees: A:B (step 1, inclusive), A:B:STEP, or a list A,B,C "
                             "(default 0:9); each is tested at +θ and −θ")
    parser.add_argument("--trials", type=int, default=10, metavar="N",
                        help="mirror pairs per angle: N episodes at +θ and N at −θ (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the hidden offsets (default 0)")
    parser.add_argument("--csv", metavar="FILE", help="also write the table as CSV")
    parser.add_argument("--task", action="append", default=[], metavar="FIELD=VALUE",
                        help="evaluate on another cell: set a TaskConfig field (repeatable; VALUE in TOML "
                             "syntax, e.g. friction=0.6, start_reference='axis'); an unknown field is an error")
    parser.add_argument("--directions", type=int, default=None, metavar="N",
                        help="spatial tasks: test every θ > 0 in N evenly spaced tilt directions, --trials "
                             "seeded offsets each, and print the success per direction (e.g. 8)")
    parser.add_argument("--cell", metavar="NAME", default=None,
                        help="evaluate on a cell of the robustness suite (vcskill.experiments.cells.CELLS), "
                             "before any --task")


def parse_task_changes(specs: list[str]) -> dict:
    """['friction=0.6', 'start_reference=axis'] -> {'friction': 0.6, 'start_reference': 'axis'}.

    VALUE is read as TOML (numbers, true/false, "strings", [arrays], {tables}); a bare word that is not
    TOML is taken as a string. The field names are checked where the task is built."""
    import tomllib

    changes = {}
    for spec in specs:
        name, sep, text = spec.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name or not text:
            raise UsageError(f"--task: expected FIELD=VALUE, got {spec!r}")
        try:
            changes[name] = tomllib.loads(f"value = {text}")["value"]
        except tomllib.TOMLDecodeError:
            changes[name] = text
    return changes


def evaluation_task(base, cell: str | None, specs: list[str]):
    """The task a policy trained on ``base`` is evaluated on: ``base``, on the suite's ``cell`` if
    given, with the --task changes; an unknown field or cell is a UsageError naming it."""
    from vcskill.task import ConfigError

    changes = parse_task_changes(specs)
    try:
        if cell is not None:
            from vcskill.experiments.cells import CELLS, cell_task

            if cell not in CELLS:
                raise UsageError(f"--cell: unknown cell {cell!r}; choose from {', '.join(CELLS)}")
            base = cell_task(base, CELLS[cell])
        return base.updated(changes) if changes else base
    except ConfigError as exc:
        raise UsageError(f"--task: {exc}") from None


def parse_angles(spec: str) -> list[float]:
    """'0:9' -> [0, 1, ..., 9]; '0:9:0.5'; '0,3,6'. Raises ValueError naming --angles."""
    try:
        if ":" in spec:
            parts = [float(p) for p in spec.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            start, stop = parts[0], parts[1]
            step = parts[2] if len(parts) == 3 else 1.0
            if step <= 0 or stop < start:
                raise ValueError
            count = int(math.floor((stop - start) / step + 1e-9)) + 1
            angles = [start + i * step for i in range(count)]
        else:
            angles = [float(p) for p in spec.split(",") if p.strip()]
    except ValueError:
        raise UsageError(f"--angles: cannot read {spec!r}; use A:B, A:B:STEP or A,B,C (degrees)") from None
    if not angles or not all(math.isfinite(a) for a in angles):
        raise UsageError(f"--angles: no finite angle in {spec!r}")
    return angles


def run(args: argparse.Namespace) -> int:
    angles = parse_angles(args.angles)
    if args.trials < 1:
        raise UsageError(f"--trials: must be ≥ 1, got {args.trials}")
    if any(a < 0 for a in angles):
        raise UsageError(f"--angles: give tilt magnitudes ≥ 0; both signs are tested (got {args.angles!r})")
    from vcskill.agents.policy import load_policy

    policy = load_policy(args.run)
    task = evaluation_task(policy.config.task, args.cell, args.task)
    limit = task.workspace_angle_deg
    bad = [a for a in angles if abs(a) >= limit]
    if bad:
        raise UsageError(f"--angles: {bad} lie outside the workspace (|angle| < {limit}°)")
    if args.directions is not None:
        return _run_directions(args, policy, task, angles)
    from vcskill.agents.evaluation import evaluate_angles

    results = evaluate_angles(policy.act, task, angles, args.trials, seed=args.seed)
    config = policy.config
    print(f"{policy.path}: {config.method}, seed {config.seed}, deterministic; per angle {args.trials} mirror "
          f"pairs (+θ, o), (−θ, −o) of seeded offsets (--seed {args.seed})")
    changed = {k: v for k, v in task.to_dict().items() if v != config.task.to_dict().get(k)}
    if changed:
        print("on another cell than the policy's: " + ", ".join(f"{k}={v}" for k, v in changed.items()))
    print(_side_by_side(angles, results))
    rows = [_row(r) for r in results]
    header = header_for(task)
    _print_table(header, rows)
    if args.csv:
        _write_csv(args.csv, header, rows)
    return 0


def _run_directions(args, policy, task, angles: list[float]) -> int:
    """--directions N: success per (tilt direction, θ) of a spatial task; CSV rows per (φ, θ)."""
    if task.dofs != "spatial":
        raise UsageError("--directions: a planar task has one tilt axis, tested at +θ and −θ; drop --directions")
    if args.directions < 1:
        raise UsageError(f"--directions: must be ≥ 1, got {args.directions}")
    if 0 in angles:
        print("--directions: 0° has no direction; left out")
    angles = [a for a in angles if a > 0]
    if not angles:
        raise UsageError("--directions: give at least one tilt θ > 0 (0° has no direction)")
    from vcskill.agents.evaluation import evaluate_directions

    results = evaluate_directions(policy.act, task, angles, args.directions, args.trials, seed=args.seed)
    config = policy.config
    print(f"{policy.path}: {config.method}, seed {config.seed}, deterministic; {args.trials} seeded offsets per "
          f"(direction, θ) (--seed {args.seed})")
    directions = sorted({d for _, d in results})
    table = [[f"{d:g}", *(f"{results[(a, d)].success_rate:.2f}" for a in angles),
              f"{_pooled_rate([results[(a, d)] for a in angles]):.2f}"] for d in directions]
    _print_table(["φ [°] \\ θ [°]", *(f"{a:g}" for a in angles), "all"], table)
    print(f"all directions {_pooled_rate(list(results.values())):.2f}; worst (direction, θ) cell "
          f"{min(r.success_rate for r in results.values()):.2f}")
    if args.csv:
        _write_csv(args.csv, ["direction_deg", *header_for(task)],
                   [[f"{d:g}", *_row(results[(a, d)])] for d in directions for a in angles])
    return 0


def _pooled_rate(summaries) -> float:
    """The success rate over all trials of several summaries."""
    return sum(r.success_rate * r.trials for r in summaries) / sum(r.trials for r in summaries)


def _write_csv(path, header: list[str], rows: list[list[str]]) -> None:
    from vcskill.files import atomic_write_text

    atomic_write_text(path, "\n".join(",".join(row) for row in [header, *rows]) + "\n")
    print(f"wrote {path}")


HEADER = ["angle_deg", "trials", "success_rate", "steps_to_insert", "overload_rate", "out_of_workspace_rate",
          "timeout_rate", "sim_error_rate", "peak_fx_N", "peak_fy_N", "peak_mw_Nm"]


def header_for(task) -> list[str]:
    """HEADER with one peak column per DOF of ``task`` (planar: HEADER; spatial: peak_x_N … peak_rz_Nm)."""
    if task.dofs == "planar":
        return HEADER
    units = ["N" if kind < 2 else "Nm" for kind in task.dof_kinds]
    return HEADER[:8] + [f"peak_{name}_{unit}" for name, unit in zip(task.dof_names, units, strict=True)]


def _row(r) -> list[str]:
    return [f"{r.angle_deg:g}", str(r.trials), f"{r.success_rate:.2f}",
            "-" if r.mean_steps_to_insert is None else f"{r.mean_steps_to_insert:.1f}",
            f"{r.overload_rate:.2f}", f"{r.out_of_workspace_rate:.2f}", f"{r.timeout_rate:.2f}",
            f"{r.sim_error_rate:.2f}", *(f"{p:.2f}" for p in r.peak_wrench)]


def _side_by_side(angles, results) -> str:
    """Success at +θ, −θ and both, one column per |θ|."""
    by_angle = {r.angle_deg: r for r in results}
    head, plus, minus, both = ["|θ| [°]"], ["+θ"], ["−θ"], ["both"]
    for a in angles:
        p, m = by_angle[float(a)], by_angle.get(-float(a), by_angle[float(a)])
        head.append(f"{a:g}")
        plus.append(f"{p.success_rate:.2f}" if a else "")
        minus.append(f"{m.success_rate:.2f}" if a else "")
        total = p.trials + (m.trials if a else 0)
        rate = (p.success_rate * p.trials + (m.success_rate * m.trials if a else 0)) / total
        both.append(f"{rate:.2f}")
    widths = [max(len(row[i]) for row in (head, plus, minus, both)) for i in range(len(head))]
    return "\n".join("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True))
                     for row in (head, plus, minus, both))


def _print_table(header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(h), *(len(row[i]) for row in rows)) for i, h in enumerate(header)]
    print("  ".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for row in rows:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
