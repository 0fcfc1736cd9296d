"""Replay every Table II trial of a sweep that ended in a simulation error, with today's physics.

For each trained run under SWEEP/runs (and any further sweep folders), the trials recorded in its
result.json with the outcome "sim error" are rolled out again from the same start with the run's
delivered policy, and the new ending is printed beside the old one. Only a step that would fail is
simulated differently by the settling retry (PhysicsConfig.settle_retry_factor), so the trials that
did not end in a simulation error are unchanged by it and need no replay: this is what a full
re-evaluation of Table II would change.

    python benchmarks/bench_sim_errors.py results/sweep results/range
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

from vcskill.agents.policy import load_policy
from vcskill.env import PegInHoleEnv
from vcskill.rollout import PolicyController, Start, rollout


def table2_trials(sweep: Path):
    """(method, seed folder, Table II trials) of every trained run of a sweep."""
    for result_file in sorted(sweep.glob("runs/*/seed-*/result.json")):
        result = json.loads(result_file.read_text()).get("result") or {}
        yield result_file.parent.parent.name, result_file.parent, result.get("table2") or []


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweeps", type=Path, nargs="+", help="--out folders of `vcskill reproduce`")
    args = parser.parse_args(argv)
    counts = collections.Counter()
    total = collections.Counter()
    for sweep in args.sweeps:
        for method, seed_dir, trials in table2_trials(sweep):
            name = f"{sweep.name}/{method}"
            total[name] += len(trials)
            failing = [t for t in trials if t["outcome"] == "sim error"]
            policy = load_policy(seed_dir / "run") if failing else None
            for trial in failing:
                start = Start(trial["angle_deg"], trial["offset_mm"])
                outcome = rollout(PegInHoleEnv(policy.config.task), PolicyController(policy.act), start)
                counts[name, outcome.ending.value] += 1
                print(f"{name} {seed_dir.name} θ={start.angle_deg:+.1f}° o={start.offset_mm:+.4f} mm: "
                      f"sim error → {outcome.ending.value} after {outcome.steps} steps "
                      f"(substeps of its last step {outcome.final_info['substeps']})", flush=True)
    print("\nper method (Table II trials in all; replayed errors → their new endings):")
    for name in sorted(total):
        endings = {e: n for (m, e), n in counts.items() if m == name}
        if endings:
            print(f"  {name}: {total[name]} trials; {sum(endings.values())} sim errors → {endings}")
    remaining = sum(n for (_, e), n in counts.items() if e == "sim error")
    print(f"simulation errors left: {remaining} of {sum(counts.values())} replayed")
    return 1 if remaining else 0


if __name__ == "__main__":
    raise SystemExit(main())
