"""Training-time held-out curves of several generator runs on one plot.

Each run folder's ``log.csv`` holds the held-out PSNR after ``--horizon`` recurrent steps at
every checkpoint (what ``curve.png`` shows for one run). A run begun with ``--init-from`` is
drawn from the step its source had reached, so a fine-tune continues its source's line.
Dashed lines: copying the previous real frame, per run.

    python benchmarks/plot_generator_curves.py --out docs/images/generator_walker_walk_curves.png \
        runs/generator/walker-walk-random runs/generator/walker-walk-random-pe6 \
        "L = 6, then 18-step chains=runs/generator/walker-walk-random-pe6-long"
"""

from __future__ import annotations

import argparse
from pathlib import Path

from s2p_gym.plot import line_plot
from s2p_gym.training.generator import holdout_curve_series, run_checkpoint, run_start_step


def _parse_run(argument: str) -> tuple[str, Path]:
    """``LABEL=FOLDER`` or a bare ``FOLDER`` (labelled by its name)."""
    label, _, folder = argument.rpartition("=")
    path = Path(folder)
    try:
        run_checkpoint(path)
    except FileNotFoundError as error:
        raise SystemExit(str(error)) from None
    if not (path / "log.csv").is_file():
        raise SystemExit(f"{path} is not a generator run folder (needs log.csv).")
    return label or path.name, path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="Run folders, each optionally LABEL=FOLDER.")
    parser.add_argument("--out", required=True, help="PNG to write.")
    parser.add_argument("--horizon", type=int, default=25, help="The log's scoring horizon.")
    parser.add_argument("--title", default="", help="Plot title (default: names the horizon).")
    arguments = parser.parse_args()

    series = []
    for label, path in map(_parse_run, arguments.runs):
        line = holdout_curve_series(
            path / "log.csv", arguments.horizon, label, run_start_step(path)
        )
        if line is None:
            raise SystemExit(f"{path}/log.csv has no held-out scores at {arguments.horizon} steps.")
        series.append(line)
    title = arguments.title or (
        f"Held-out PSNR after {arguments.horizon} recurrent steps "
        "(dashed: copy the previous real frame)"
    )
    line_plot(Path(arguments.out), series, title=title, xlabel="gradient step", ylabel="PSNR (dB)")
    print(f"wrote {arguments.out}")


if __name__ == "__main__":
    main()
