"""The table and the per-step plots of the floor-maps experiment (docs/results/generator.md).

Reads the evaluation JSONs that ``benchmarks/floor_maps.sh OUT evaluate TASK`` leaves in a
folder (``<task>_heldout``, ``<task>_unseen_<kind>`` and the zoo entry's
``zoo_<task>_unseen_<kind>``) and prints the table: whole held-out episodes, PSNR (dB) / SSIM,
full frame and body region, for the floor-maps model with the exact camera, with the camera
tracked from the states (as the synthetic env does), the zoo entry and copying the previous
real frame. ``--plots DIR`` also writes ``floor_<task>_<episodes>_by_step.png`` (PSNR and SSIM
per step of the episode, the same four) for every set of episodes.

python benchmarks/floor_report.py benchmarks/results/floor --plots docs/images
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from s2p_gym.evaluation.generator_quality import BY_STEP_SMOOTHING, running_mean
from s2p_gym.plot import Series, line_plot

EPISODES = {
    "heldout": "held-out",
    "unseen_random": "unseen random",
    "unseen_expert": "unseen expert",
}
ROWS = (
    ("floor maps, exact camera", "", "floor"),
    ("floor maps, camera tracked from the states", "tracked_", "floor"),
    ("zoo entry (before)", "", "zoo"),
    ("copy previous real frame", "copy_prev_", "floor"),
)


def figure(episode: dict, who: str, region: str) -> str:
    psnr, ssim = episode.get(f"{who}{region}psnr"), episode.get(f"{who}{region}ssim")
    return "-" if psnr is None else f"{psnr:.2f} / {ssim:.3f}"


def reports(folder: Path, task: str, episodes: str) -> dict[str, dict | None]:
    paths = {"floor": folder / f"{task}_{episodes}.json"}
    paths["zoo"] = folder / f"zoo_{task}_{episodes}.json"
    return {k: json.loads(p.read_text()) if p.is_file() else None for k, p in paths.items()}


def table(folder: Path, tasks: list[str]) -> str:
    lines = [
        "| task | episodes | model | full frame | body region |",
        "|---|---|---|---|---|",
    ]
    for task in tasks:
        for episodes, label in EPISODES.items():
            found = reports(folder, task, episodes)
            if found["floor"] is None:
                continue
            for name, who, source in ROWS:
                report = found[source]
                if report is None:
                    continue
                whole = report["episode"]
                cells = f"{figure(whole, who, '')} | {figure(whole, who, 'body_')}"
                lines.append(f"| {task} | {label} ({report['episodes']}) | {name} | {cells} |")
    return "\n".join(lines) + "\n"


def plot(folder: Path, task: str, episodes: str, out: Path) -> Path | None:
    found = reports(folder, task, episodes)
    if found["floor"] is None:
        return None
    path = out / f"floor_{task}_{episodes}_by_step.png"
    panels = []
    for metric in ("psnr", "ssim"):
        series = []
        for name, who, source in ROWS:
            report = found[source]
            by_step = None if report is None else report["episode_by_step"].get(f"{who}{metric}")
            if by_step is None:
                continue
            smoothed = running_mean(np.asarray(by_step), BY_STEP_SMOOTHING)
            series.append(Series(name, list(range(1, len(smoothed) + 1)), smoothed.tolist()))
        panel = out / f".floor_{task}_{episodes}_{metric}.png"
        line_plot(
            panel,
            series,
            title=f"{task}, {EPISODES[episodes]} episodes: {metric.upper()} per step "
            f"({BY_STEP_SMOOTHING}-step running mean)",
            xlabel="step of the episode",
            ylabel="PSNR (dB)" if metric == "psnr" else "SSIM",
        )
        panels.append(panel)
    from PIL import Image

    images = [Image.open(p).convert("RGB") for p in panels]
    combined = Image.new("RGB", (sum(i.width for i in images), max(i.height for i in images)))
    left = 0
    for image in images:
        combined.paste(image, (left, 0))
        left += image.width
    combined.save(path)
    for panel in panels:
        panel.unlink()
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--tasks", nargs="+", default=["walker", "cheetah"])
    parser.add_argument("--plots", type=Path, default=None)
    args = parser.parse_args()
    print(table(args.folder, args.tasks))
    if args.plots is not None:
        for task in args.tasks:
            for episodes in EPISODES:
                written = plot(args.folder, task, episodes, args.plots)
                if written is not None:
                    print(written)


if __name__ == "__main__":
    main()
