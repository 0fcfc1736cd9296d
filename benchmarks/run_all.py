"""Run every benchmarks/bench_*.py in turn (`make bench`). They print figures; none is a test."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

here = Path(__file__).parent
sys.path.insert(0, str(here))
names = sys.argv[1:]
for path in sorted(here.glob("bench_*.py")):
    if names and path.stem.removeprefix("bench_") not in names:
        continue
    print(f"\n=== {path.stem} ===", flush=True)
    sys.argv = [str(path)]  # each benchmark parses its own (default) options
    runpy.run_path(str(path), run_name="__main__")
