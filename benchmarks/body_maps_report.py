"""The table and the picture of the body-maps comparison (docs/results/generator.md).

Reads the evaluation JSONs and GIFs that ``benchmarks/generator_body_maps.sh OUT`` leaves in
``OUT`` (``<task>-body.json``, ``<task>-paper.json`` and their GIFs; the training logs as
``runs/<task>-<arm>/log.csv``) and writes ``OUT/table.md`` (full frame and body region, per
horizon, both arms and copying the previous real frame), ``OUT/<task>_strip.png`` (rows: real,
paper's architecture, body maps; columns: steps of the first held-out episode, generated
recurrently from its first frame), ``OUT/<task>_curves.png`` (held-out PSNR after 25
recurrent steps against the training step, both arms) and, with ``--late DATASET`` per task,
``OUT/<task>_late_strip.png``: real over generated at steps 10 to the last of the first
held-out episode, generated again by the body-maps run ``OUT/runs/<task>-body``.

python benchmarks/body_maps_report.py OUT --tasks cheetah walker reacher
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from PIL import Image

GROUPS = ("horizon_1", "horizon_5", "horizon_25", "episode")
STRIP_STEPS = (1, 5, 10, 25, 50, 100)
"""Steps of the episode shown in the strip (GIF frame ``k`` is step ``k + 1``)."""


def figure(report: dict, group: str, who: str, region: str) -> str:
    values = report[group]
    return f"{values[f'{who}{region}psnr']:.2f} / {values[f'{who}{region}ssim']:.3f}"


def table(out: Path, tasks: list[str]) -> str:
    header = "| task, arm | region | " + " | ".join(GROUPS) + " |"
    lines = [header, "|" + "---|" * (len(GROUPS) + 2)]
    for task in tasks:
        reports = {
            arm: json.loads((out / f"{task}-{arm}.json").read_text()) for arm in ("paper", "body")
        }
        rows = [("paper's architecture", reports["paper"], ""), ("body maps", reports["body"], "")]
        rows.append(("copy previous real frame", reports["body"], "copy_prev_"))
        for region, label in (("", "full frame"), ("body_", "body region")):
            for name, report, who in rows:
                cells = " | ".join(figure(report, g, who, region) for g in GROUPS)
                lines.append(f"| {task}, {name} | {label} | {cells} |")
    return "\n".join(lines) + "\n"


def gif_frames(path: Path) -> list[np.ndarray]:
    with Image.open(path) as gif:
        frames = []
        for index in range(gif.n_frames):
            gif.seek(index)
            frames.append(np.asarray(gif.convert("RGB")))
    return frames


def strip(out: Path, task: str) -> Path:
    """Real, paper's architecture and body maps at :data:`STRIP_STEPS` of the first held-out
    episode (the GIFs' frames are real | generated | error side by side)."""
    paper, body = gif_frames(out / f"{task}-paper.gif"), gif_frames(out / f"{task}-body.gif")
    width = paper[0].shape[1] // 3
    rows = []
    for frames, part in ((paper, 0), (paper, 1), (body, 1)):
        row = [frames[step - 1][:, part * width : (part + 1) * width] for step in STRIP_STEPS]
        rows.append(np.concatenate(row, axis=1))
    path = out / f"{task}_strip.png"
    Image.fromarray(np.concatenate(rows, axis=0)).save(path)
    return path


def curves(out: Path, task: str) -> Path:
    """Held-out PSNR after 25 recurrent steps while training, both arms and the baseline."""
    import csv

    from s2p_gym.plot import Series, line_plot

    series = []
    for arm, label in (("paper", "paper's architecture"), ("body", "body maps")):
        with open(out / "runs" / f"{task}-{arm}" / "log.csv", newline="") as handle:
            rows = [row for row in csv.DictReader(handle) if row.get("holdout_psnr_h25")]
        series.append(
            Series(
                label,
                [int(row["step"]) for row in rows],
                [float(row["holdout_psnr_h25"]) for row in rows],
                reference=float(rows[-1]["copy_prev_psnr_h25"]),
            )
        )
    path = out / f"{task}_curves.png"
    line_plot(
        path,
        series,
        title=f"{task}: held-out PSNR after 25 recurrent steps (dashed: copy previous frame)",
        xlabel="gradient step",
        ylabel="PSNR (dB)",
    )
    return path


LATE_STEPS = (10, 100, 200, 300, 400)
"""Steps of the late strip, then the episode's last."""


def late_strip(out: Path, task: str, dataset: str) -> Path:
    """Real over generated across a whole held-out episode (recurrent from its first frame)."""
    from s2p_gym.data.loader import load_offline_data
    from s2p_gym.models.generator import S2PGenerator

    run = out / "runs" / f"{task}-body"
    generator = S2PGenerator.load(run)
    data = load_offline_data(dataset, progress=False)
    start = json.loads((run / "split.json").read_text())["holdout_episode_starts"][0]
    length = int((data.episode_start == start).sum())
    frames, states = data.frames[start : start + length], data.states[start : start + length]
    generated = generator.generate(states[1:], frames[0])
    steps = [step for step in LATE_STEPS if step < length - 1] + [length - 1]
    rows = [
        np.concatenate([images[step - 1] for step in steps], axis=1)
        for images in (frames[1:], generated)
    ]
    path = out / f"{task}_late_strip.png"
    image = Image.fromarray(np.concatenate(rows, axis=0))
    image.resize((image.width * 2, image.height * 2), Image.NEAREST).save(path)
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--tasks", nargs="+", default=["cheetah", "walker", "reacher"])
    parser.add_argument(
        "--late", nargs="*", default=[], help="One dataset id per task, for the late strips."
    )
    args = parser.parse_args()
    text = table(args.out, args.tasks)
    (args.out / "table.md").write_text(text)
    print(text)
    for task in args.tasks:
        print(f"wrote {strip(args.out, task)} and {curves(args.out, task)}")
    for task, dataset in zip(args.tasks, args.late, strict=False):
        print(f"wrote {late_strip(args.out, task, dataset)}")


if __name__ == "__main__":
    main()
