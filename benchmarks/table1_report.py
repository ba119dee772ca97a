"""The Table 1 cells of finished experiments, beside the paper's, with a verdict per pair.

For each experiment folder (``s2p-gym experiment ... --out DIR``): every variant's final
normalised score, mean +- std over seeds (ddof 0) and per seed, the paper's value, and for
each variant against ``real`` a plain statement of whether the difference of the means is
larger than the two spreads together (std of one plus std of the other), the bar this
project reads a difference against. The folder's results.json, results.md and curves.png are
copied to ``--copy-to`` as ``<prefix><dataset>_<algo>_<file>``.

python benchmarks/table1_report.py runs/table1/reacher-easy-random-iql \
    --copy-to benchmarks/results/table1 --prefix latent_
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np


def verdict(entry: dict, reference: dict) -> str:
    difference = entry["mean"] - reference["mean"]
    spread = entry["std"] + reference["std"]
    direction = "above" if difference > 0 else "below"
    if abs(difference) > spread:
        return f"{abs(difference):.1f} {direction} real, beyond the seeds' spread ({spread:.1f})"
    return f"{difference:+.1f} against real, within the seeds' spread ({spread:.1f})"


def late_mean(entry: dict, start: int) -> tuple[float, float]:
    """Mean and std over seeds of each seed's score averaged over its evaluations from
    ``start`` on: a steadier read of where a learner ends than its last evaluation alone."""
    per_seed = []
    for run in entry["runs"]:
        summary = json.loads((Path(run["dir"]) / "summary.json").read_text())
        scores = [row["normalized_score"] for row in summary["evaluations"] if row["step"] >= start]
        per_seed.append(float(np.mean(scores)))
    return float(np.mean(per_seed)), float(np.std(per_seed))


def cell_table(results: dict) -> list[str]:
    config = results["config"]
    start = config["train"]["steps"] // 2
    lines = [
        f"| {results['dataset']}, {config['train']['algo'].upper()} | seeds | final score: mean "
        f"+- std (per seed) | mean of the evaluations from {start // 1000}k on | paper | final, "
        "against real |",
        "|---|---|---|---|---|---|",
    ]
    variants = results["variants"]
    for name, entry in variants.items():
        seeds = ", ".join(f"{run['final_normalized_score']:.1f}" for run in entry["runs"])
        paper = "-" if entry["paper"] is None else f"{entry['paper']:.2f}"
        against = (
            "" if name == "real" or "real" not in variants else verdict(entry, variants["real"])
        )
        late, late_std = late_mean(entry, start)
        lines.append(
            f"| {name} | {entry['finished']} | {entry['mean']:.2f} +- {entry['std']:.2f} "
            f"({seeds}) | {late:.2f} +- {late_std:.2f} | {paper} | {against} |"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="+")
    parser.add_argument("--copy-to", default=None)
    parser.add_argument("--prefix", default="")
    args = parser.parse_args()
    for folder in map(Path, args.experiments):
        results = json.loads((folder / "results.json").read_text())
        print("\n".join(cell_table(results)) + "\n")
        if args.copy_to:
            stem = f"{args.prefix}{results['dataset']}_{results['config']['train']['algo']}"
            destination = Path(args.copy_to)
            destination.mkdir(parents=True, exist_ok=True)
            for name in ("results.json", "results.md", "curves.png"):
                shutil.copyfile(folder / name, destination / f"{stem.replace('-', '_')}_{name}")


if __name__ == "__main__":
    main()
