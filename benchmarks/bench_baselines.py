"""Success rate of the non-learned controllers over e_w = 0…9° (10 seeded trials each), Table II protocol."""

from __future__ import annotations

import collections

from vcskill.experiments.baselines import BASELINES, baseline_trials
from vcskill.experiments.robustness import success_by_angle


def main() -> None:
    print(f"{'controller':<26}" + "".join(f"{a:>5}°" for a in range(10)) + "   outcomes")
    for name in BASELINES:
        trials = baseline_trials(name)
        rates = success_by_angle(trials)
        outcomes = collections.Counter(t["outcome"] for t in trials)
        print(f"{name:<26}" + "".join(f"{rates[a]:6.1f}" for a in sorted(rates)) + f"   {dict(outcomes)}")


if __name__ == "__main__":
    main()
