"""The Table 1 cells of finished experiments, beside the paper's, with a verdict per pair.

For each experiment folder (``s2p-gym experiment ... --out DIR``): every variant's final
normalised score, mean +- std over seeds (ddof 0) and per seed, the paper's value, and for
each variant against ``real`` a plain statement of whether the difference of the means is
larger than the two spreads together (std of one plus std of the other), the bar this
project reads a difference against. The folder's results.json, results.md and curves.png are
copied to ``--copy-to`` as ``<prefix><dataset>_<algo>_<file>``.

python benchmarks/table1_report.py runs/table1/reacher-easy-random-iql \
    --copy-to benchmarks/results/table1 --prefix latent_

``--ladder DIR --out FILE`` writes the ladder's report instead (issue 32: the rungs states,
oracle pixels, S2P pixels on four cells) from the results JSONs committed under DIR
(``<rung>_<cell>_<algo>.json`` as ``benchmarks/table1_ladder.sh`` copies them, and d3rlpy's check
in ``DIR/peer/``): per cell and variant the final score over seeds, the mean of each seed's
evaluations from half way on, the paper's figure, and the difference to ``real`` with two
95 % intervals over seeds, the bootstrap's and Welch's t-interval, read as "helps" (both above
0), "hurts" (both below) or "no evidence". At 2-3 seeds a bootstrap resamples so few values
that its interval is about half as wide as it should be (on two identical learners it reads
"helps" or "hurts" one time in five, not one in twenty); Welch's interval, from the seeds'
sample std (ddof 1) and the t distribution, is the honest one there, and the bootstrap is the
one the issue asked for. One plot per cell with every rung's curves (``docs/images/``).

python benchmarks/table1_report.py --ladder benchmarks/results/table1 \
    --out docs/results/table1-ladder.md
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from s2p_gym.offline.experiment import PAPER_TABLE1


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


LADDER_CELLS = (
    "reacher-easy-random",
    "cartpole-swingup-random",
    "ball-in-cup-catch-random",
    "cheetah-run-mixed",
)
RUNGS = {
    "state": "states",
    "pixels-encoder": "pixels, state encoder",
    "pixels-encoder-periodic": "pixels, state encoder with periodic angles",
}
"""The prefix of a ladder results file and the observation it names."""
LEARNERS = ("iql", "cql")
"""The learners a ladder results file can name (its suffix; the ladder's ``ALGO``)."""
BOOTSTRAP_RESAMPLES = 10_000


def ladder_row_label(observation: str, algo: str) -> str:
    """The observation column of a ladder row: IQL's rows are named by observation alone."""
    return observation if algo == "iql" else f"{observation}, {algo.upper()}"


def bootstrap_difference(values: list[float], reference: list[float], seed: int = 0):
    """The difference of the means and its 95 % bootstrap interval, seeds resampled with
    replacement within each variant."""
    rng = np.random.default_rng(seed)
    values, reference = np.asarray(values), np.asarray(reference)
    draws = rng.choice(values, (BOOTSTRAP_RESAMPLES, len(values))).mean(1)
    draws -= rng.choice(reference, (BOOTSTRAP_RESAMPLES, len(reference))).mean(1)
    low, high = np.percentile(draws, [2.5, 97.5])
    return float(values.mean() - reference.mean()), float(low), float(high)


def welch_interval(values: list[float], reference: list[float]) -> tuple[float, float]:
    """The 95 % Welch t-interval of the difference of the means (two or more seeds each)."""
    from scipy import stats

    values, reference = np.asarray(values, float), np.asarray(reference, float)
    shares = values.var(ddof=1) / len(values), reference.var(ddof=1) / len(reference)
    difference, error = values.mean() - reference.mean(), float(np.sqrt(sum(shares)))
    if error == 0:
        return float(difference), float(difference)
    freedom = sum(shares) ** 2 / (
        shares[0] ** 2 / (len(values) - 1) + shares[1] ** 2 / (len(reference) - 1)
    )
    half = float(stats.t.ppf(0.975, freedom)) * error
    return float(difference - half), float(difference + half)


def reading(*intervals: tuple[float, float]) -> str:
    """ "helps" where every interval is above 0, "hurts" where every one is below."""
    if all(low > 0 for low, _ in intervals):
        return "helps"
    return "hurts" if all(high < 0 for _, high in intervals) else "no evidence"


def compare(finals: list[float], reference: list[float]):
    """The difference of the means to real, its bootstrap and Welch intervals and their
    reading; None below two seeds on either side."""
    if len(finals) < 2 or len(reference) < 2:
        return None
    difference, low, high = bootstrap_difference(finals, reference)
    welch = welch_interval(finals, reference)
    return difference, (low, high), welch, reading((low, high), welch)


def against_real(finals: list[float], reference: list[float]) -> str:
    """The difference to real, its bootstrap and Welch intervals and their reading."""
    if (compared := compare(finals, reference)) is None:
        return ""
    difference, (low, high), welch, read = compared
    return (
        f"{difference:+.1f} [{low:+.1f}, {high:+.1f}], Welch [{welch[0]:+.1f}, {welch[1]:+.1f}]"
        f": {read}"
    )


def run_scores(run: dict, start: int) -> tuple[float, float]:
    """A run's final score and the mean of its evaluations from ``start`` on."""
    late = [row["normalized_score"] for row in run["evaluations"] if row["step"] >= start]
    return run["final_normalized_score"], float(np.mean(late))


def ladder_rows(results: dict, observation: str) -> list[str]:
    """The rows of one results file: one per variant."""
    start = results["config"]["train"]["steps"] // 2
    variants, rows = results["variants"], []
    for name, entry in variants.items():
        finals, lates = zip(*(run_scores(run, start) for run in entry["runs"]), strict=True)
        per_seed = ", ".join(f"{value:.1f}" for value in finals)
        against = ""
        if name != "real" and "real" in variants:
            reference = [run["final_normalized_score"] for run in variants["real"]["runs"]]
            against = against_real(list(finals), reference)
        paper = "-" if entry["paper"] is None else f"{entry['paper']:.2f}"
        rows.append(
            f"| {observation} | {name} | {len(finals)} | {np.mean(finals):.1f} +- "
            f"{np.std(finals):.1f} ({per_seed}) | {np.mean(lates):.1f} +- {np.std(lates):.1f} "
            f"| {paper} | {against} |"
        )
    return rows


def peer_rows(peers: list[dict]) -> list[str]:
    """One row for d3rlpy's runs; runs still going (or cut short) say how far they got."""
    if not peers:
        return []
    finals = [peer["final_normalized_score"] for peer in peers]
    lates = [peer["late_mean"] for peer in peers if peer["late_mean"] is not None]
    per_seed = ", ".join(
        f"{peer['final_normalized_score']:.1f}"
        + ("" if peer["finished"] else f" at {peer['curve'][-1]['step'] // 1000}k")
        for peer in peers
    )
    late = f"{np.mean(lates):.1f} +- {np.std(lates):.1f}" if lates else "-"
    return [
        f"| states | {peers[0]['library']} {peers[0]['algo'].upper()}, "
        f"{peers[0]['steps'] // 1000}k updates (check) | {len(peers)} | {np.mean(finals):.1f} "
        f"+- {np.std(finals):.1f} ({per_seed}) | {late} | | |"
    ]


def peer_runs(directory: Path, cell: str) -> list[dict]:
    """d3rlpy's runs of a cell: each seed's finished JSON, or its curve so far."""
    runs = {}
    for path in sorted(directory.glob(f"peer/{cell}_iql_seed*.json")):
        seed = path.name.split("seed")[1].split(".")[0]
        if seed not in runs or not path.name.endswith(".partial.json"):
            runs[seed] = json.loads(path.read_text())
    return list(runs.values())


def ladder_plot(path: Path, cell: str, files: dict[str, dict], peers: list[dict]) -> None:
    from s2p_gym.plot import Series, line_plot

    series = []
    for observation, results in files.items():
        for name, entry in results["variants"].items():
            curve = entry["curve"]
            series.append(
                Series(f"{observation}: {name}", curve["steps"], curve["mean"], std=curve["std"])
            )
    if peers:  # the steps every peer has reached: a run still going has a shorter curve
        length = min(len(peer["curve"]) for peer in peers)
        steps = [row["step"] for row in peers[0]["curve"][:length]]
        scores = np.mean(
            [[row["normalized_score"] for row in peer["curve"][:length]] for peer in peers], 0
        )
        series.append(Series(f"states: d3rlpy {peers[0]['algo'].upper()}", steps, list(scores)))
    line_plot(
        path,
        series,
        title=f"{cell}: IQL unless named, mean +- std over seeds",
        xlabel="gradient steps",
        ylabel="normalised score",
    )


SUMMARY_COLUMNS = (
    ("state", "real", "states: real"),
    ("state", "real+imagined", "+ imagined states"),
    ("state", "real100k", "real 100k"),
    ("pixels-encoder", "real", "pixels: real"),
    ("pixels-encoder", "real+oracle", "+ oracle frames"),
    ("pixels-encoder", "real+s2p", "+ S2P frames"),
)
"""The summary's columns: the results file's prefix, the variant and the column's title."""


def summary_entry(results: dict | None, name: str) -> str:
    """One summary cell: the final mean +- std over seeds (the count where it is not 3) and,
    for a variant beside real, the difference to real and its reading."""
    if results is None or name not in results["variants"]:
        return ""
    finals = [run["final_normalized_score"] for run in results["variants"][name]["runs"]]
    text = f"{np.mean(finals):.1f} +- {np.std(finals):.1f}"
    if len(finals) != 3:
        text += f" ({len(finals)} seed{'s' * (len(finals) > 1)})"
    if name != "real" and "real" in results["variants"]:
        reference = [run["final_normalized_score"] for run in results["variants"]["real"]["runs"]]
        if (compared := compare(finals, reference)) is not None:
            text += f": {compared[0]:+.1f}, {compared[3]}"
    return text


def summary_table(directory: Path) -> list[str]:
    """One row per cell and one column per rung's variant (IQL), the paper's pixel figures
    beside: the ladder at a glance, for the README's Table 1."""
    lines = [
        "| cell | " + " | ".join(title for *_, title in SUMMARY_COLUMNS) + " | paper (pixels): "
        "real, + S2P, real 100k |",
        "|---" * (len(SUMMARY_COLUMNS) + 2) + "|",
    ]
    for cell in LADDER_CELLS:
        files = {}
        for prefix in dict.fromkeys(prefix for prefix, *_ in SUMMARY_COLUMNS):
            path = directory / f"{prefix}_{cell.replace('-', '_')}_iql.json"
            files[prefix] = json.loads(path.read_text()) if path.is_file() else None
        paper = PAPER_TABLE1[(cell, "iql")]
        entries = [summary_entry(files[prefix], name) for prefix, name, _ in SUMMARY_COLUMNS]
        figures = ", ".join(f"{paper[name]:.2f}" for name in ("real", "real+s2p", "real100k"))
        lines.append(f"| {cell} | " + " | ".join(entries) + f" | {figures} |")
    return lines


def ladder_report(directory: Path, out: Path) -> None:
    lines = [
        "# The Table 1 ladder: results so far",
        "",
        "Written by `python benchmarks/table1_report.py --ladder benchmarks/results/table1 "
        "--out docs/results/table1-ladder.md` from the committed results; what the rungs are "
        "and how to read them: [offline-rl.md](offline-rl.md#the-ladder). Scores are "
        "normalised; final = the last evaluation (10 real episodes); late = each seed's mean "
        "over its evaluations from half way on; std over seeds with ddof 0; against real = "
        "difference of the final means with its 95 % bootstrap interval over seeds and "
        "Welch's 95 % t-interval, read as helps or hurts only where both exclude 0 (at 2-3 "
        "seeds the bootstrap alone is too narrow: "
        "[offline-rl.md](offline-rl.md#reading-a-difference-over-three-seeds)).",
        "",
    ]
    lines += [
        "## At a glance",
        "",
        "IQL's final score, mean +- std over seeds (3 unless named); beside real, the "
        "difference to it and its reading.",
        "",
        *summary_table(directory),
        "",
    ]
    for cell in LADDER_CELLS:
        key = cell.replace("-", "_")
        files = {
            ladder_row_label(observation, algo): json.loads(path.read_text())
            for prefix, observation in RUNGS.items()
            for algo in LEARNERS
            if (path := directory / f"{prefix}_{key}_{algo}.json").is_file()
        }
        peers = peer_runs(directory, cell)
        lines += [f"## {cell}", ""]
        if not files and not peers:
            lines += ["Not run yet.", ""]
            continue
        lines += [
            "| observation | variant | seeds | final: mean +- std (per seed) | late | paper "
            "(pixels) | against real |",
            "|---|---|---|---|---|---|---|",
        ]
        for observation, results in files.items():
            lines += ladder_rows(results, observation)
        lines += peer_rows(peers)
        image = out.parent.parent / "images" / f"table1_ladder_{key}.png"
        ladder_plot(image, cell, files, peers)
        lines += ["", f"![{cell}](../images/{image.name})", ""]
    out.write_text("\n".join(lines))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("experiments", nargs="*")
    parser.add_argument("--copy-to", default=None)
    parser.add_argument("--prefix", default="")
    parser.add_argument("--ladder", default=None, help="folder of the ladder's results JSONs")
    parser.add_argument("--out", default="docs/results/table1-ladder.md")
    args = parser.parse_args()
    if args.ladder:
        ladder_report(Path(args.ladder), Path(args.out))
        return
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
