"""Scale-out on this machine, side by side (docs/results/scaling.md):

1. a dataset build with one process, the local pool of 2 and a local Ray of 2 actors;
2. generator training images/s with 1 rank (1 thread), 1 rank (2 threads) and 2 torchrun
   ranks (1 thread each), at the same global batch;
3. an experiment sweep of 6 tiny latent-space IQL runs: one after another, on the local pool
   of 2 and through Ray with 2 actors.

Every measurement is a fresh command, so Ray's and torchrun's start-up costs are counted;
run it with every core free. The built dataset is the generator's and the sweep's data.

    MUJOCO_GL=egl python benchmarks/scaling.py --workdir /tmp/scaling \
        --json benchmarks/results/scaling.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from s2p_gym.devices import cpu_description
from s2p_gym.io import write_json

TASK_KIND = "cartpole-swingup-random"
DATASET = f"s2p/{TASK_KIND}"
# The generator at the project's CPU default size, briefly: enough steps for a steady rate.
GENERATOR_FLAGS = ["--batch-size", "16", "--precision", "fp32", "--checkpoint-every", "100000"]
GENERATOR_FLAGS += ["--sample-every", "100000", "--holdout-eval-episodes", "0"]


def run(command: list[str], env: dict[str, str]) -> float:
    """Runs ``command`` to completion; its wall-clock seconds."""
    start = time.perf_counter()
    result = subprocess.run(command, env=env, capture_output=True, text=True)
    if result.returncode != 0:
        sys.exit(f"{' '.join(command)} failed:\n{result.stderr[-3000:]}")
    return round(time.perf_counter() - start, 1)


def cli(ranks: int = 1) -> list[str]:
    if ranks == 1:
        return [sys.executable, "-m", "s2p_gym"]
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
            str(ranks), "-m", "s2p_gym"]  # fmt: skip


def builds(workdir: Path, env: dict[str, str], steps: int) -> list[dict]:
    rows = []
    for label, flags in (
        ("1 process", ["--workers", "1"]),
        ("local pool, 2 workers", ["--workers", "2"]),
        ("Ray, 2 actors", ["--workers", "2", "--executor", "ray"]),
    ):
        root = workdir / f"minari-{len(rows)}"
        build = [*cli(), "datasets", "build", TASK_KIND, "--steps", str(steps), *flags]
        wall = run(build, {**env, "MINARI_DATASETS_PATH": str(root)})
        card = json.loads(next(root.glob(f"s2p/{TASK_KIND}-v0/card.json")).read_text())
        rows.append({"executor": label, "wall_s": wall, "build_s": round(card["build_seconds"], 1)})
        print(rows[-1], flush=True)
    return rows


def generators(workdir: Path, env: dict[str, str], steps: int) -> list[dict]:
    rows = []
    for label, ranks, threads in (
        ("1 rank, 1 thread", 1, 1),
        ("1 rank, 2 threads", 1, 2),
        ("2 ranks (torchrun, gloo), 1 thread each", 2, 1),
    ):
        out = workdir / f"generator-{len(rows)}"
        train = [*cli(ranks), "train", "generator", "--dataset", DATASET, "--out", str(out)]
        train += ["--steps", str(steps), "--threads", str(threads), *GENERATOR_FLAGS]
        wall = run(train, {**env, "OMP_NUM_THREADS": str(threads)})
        summary = json.loads((out / "summary.json").read_text())
        rows.append(
            {
                "setting": label,
                "images_per_s": round(summary["images_per_s"], 1),
                "steps": summary["steps"],
                "wall_s": wall,
            }
        )
        print(rows[-1], flush=True)
    return rows


def sweeps(workdir: Path, env: dict[str, str], steps: int) -> list[dict]:
    from s2p_gym.models.latent import LatentModel, LatentModelConfig
    from s2p_gym.offline.latent_features import cached_features

    latent = workdir / "latent"
    sizes = {"feature_dim": 32, "z1_dim": 8, "z2_dim": 16, "hidden": 32}
    LatentModel(LatentModelConfig(action_dim=1, image_size=64, **sizes)).save(latent)
    cached_features(latent, DATASET)  # encoded once, before any timed sweep
    args = ["experiment", DATASET, "--latent-model", str(latent), "--variants", "real"]
    args += ["--seeds", "6", "--steps", str(steps), "--eval-every", str(steps)]
    args += ["--eval-episodes", "2", "--threads", "1"]
    rows = []
    for label, flags in (
        ("one after another", []),
        ("local pool, 2 workers", ["--workers", "2"]),
        ("Ray, 2 actors", ["--workers", "2", "--executor", "ray"]),
    ):
        out = workdir / f"sweep-{len(rows)}"
        wall = run([*cli(), *args, "--out", str(out), *flags], env)
        runs = json.loads((out / "results.json").read_text())["variants"]["real"]["runs"]
        rows.append({"executor": label, "runs": len(runs), "wall_s": wall})
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workdir", type=Path, required=True, help="scratch folder (new)")
    parser.add_argument("--json", type=Path, required=True, help="where the figures go")
    parser.add_argument("--build-steps", type=int, default=10_000)
    parser.add_argument("--generator-steps", type=int, default=60)
    parser.add_argument("--sweep-steps", type=int, default=2000)
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=False)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    env["S2P_GYM_FEATURE_CACHE"] = str(args.workdir / "feature-cache")
    record = {"machine": f"{os.cpu_count()} CPU cores", "cpu": cpu_description()}
    record["dataset"] = DATASET
    record["build"] = {
        "steps": args.build_steps,
        "rows": builds(args.workdir, env, args.build_steps),
    }
    env["MINARI_DATASETS_PATH"] = str(args.workdir / "minari-0")  # the first build's dataset
    os.environ.update(env)
    record["generator"] = {
        "flags": GENERATOR_FLAGS,
        "rows": generators(args.workdir, env, args.generator_steps),
    }
    record["sweep"] = {
        "steps": args.sweep_steps,
        "rows": sweeps(args.workdir, env, args.sweep_steps),
    }
    write_json(args.json, record)
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
