"""How often the ladder's report reads a difference between two identical learners.

Two learners whose final scores come from the same normal distribution, n seeds each: the
share of trials that ``benchmarks/table1_report.py`` would read as "helps" or "hurts" (a 95 %
interval promises 5 %), with the bootstrap interval alone, Welch's t-interval alone, and both
(what the report reads). docs/results/offline-rl.md#reading-a-difference-over-three-seeds.

    python benchmarks/reading_false_alarms.py --trials 1000
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np

_SPEC = importlib.util.spec_from_file_location(
    "table1_report", Path(__file__).with_name("table1_report.py")
)
report = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(report)


def false_alarms(seeds: int, trials: int, rng: np.random.Generator) -> dict[str, float]:
    """The share of ``trials`` read as a difference, per interval."""
    counts = {"bootstrap": 0, "welch": 0, "both": 0}
    for trial in range(trials):
        values, reference = rng.normal(0, 1, seeds), rng.normal(0, 1, seeds)
        _, low, high = report.bootstrap_difference(list(values), list(reference), seed=trial)
        welch = report.welch_interval(list(values), list(reference))
        counts["bootstrap"] += report.reading((low, high)) != "no evidence"
        counts["welch"] += report.reading(welch) != "no evidence"
        counts["both"] += report.reading((low, high), welch) != "no evidence"
    return {name: count / trials for name, count in counts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=1000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[2, 3, 5])
    parser.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    args = parser.parse_args()
    report.BOOTSTRAP_RESAMPLES = args.resamples
    rng = np.random.default_rng(1)
    shares = {seeds: false_alarms(seeds, args.trials, rng) for seeds in args.seeds}
    print(json.dumps(shares, indent=2))


if __name__ == "__main__":
    main()
