"""The GPU check's stages, timed, into one JSON (run by ``benchmarks/gpu_check.sh``).

In one process, on ``--device``: ``check_env`` of the real pixel env (rendered by EGL where
``MUJOCO_GL=egl``), a small random dataset, a short generator and dynamics training (the
commands themselves), a synthetic vector env stepped in bf16 with those models, and 2k updates
of IQL on latent features the latent model encoded on the device. The JSON holds the device,
its precision settings, each stage's seconds and the rates: generator training images/s,
imagined frames/s, IQL updates/s.

python benchmarks/gpu_check.py --device cuda --out runs/gpu_check
python benchmarks/gpu_check.py --device cpu --tiny --out /tmp/gpu_check   # seconds, on a CPU
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

TASK = "cheetah-run"
TINY_TASK = "cartpole-swingup"
"""A task whose 250 random steps make two episodes: the smallest dataset that splits."""


@contextlib.contextmanager
def timed(stages: dict, name: str):
    """Records the seconds the block takes as ``stages[name]``."""
    print(f"[gpu_check] {name} ...", flush=True)
    start = time.perf_counter()
    yield
    stages[name] = round(time.perf_counter() - start, 3)


def command(*words: str) -> None:
    """Runs one ``s2p-gym`` command in this process; a non-zero status stops the check."""
    from s2p_gym.cli import main

    status = main([str(word) for word in words])
    if status != 0:
        raise SystemExit(f"gpu_check: `s2p-gym {' '.join(map(str, words))}` exited {status}.")


def check_pixel_env(env_id: str, size: int) -> None:
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, image_size=size)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def imagined_frames_per_s(
    run: Path, dataset: str, task: str, device, envs: int, steps: int
) -> float:
    """Frames/s of a synthetic vector env of ``envs`` stepped in bf16 on ``device``."""
    import torch

    from s2p_gym.data.loader import load_offline_data
    from s2p_gym.envs.synthetic_env import Imagination, SyntheticVectorEnv
    from s2p_gym.models.dynamics import DynamicsEnsemble
    from s2p_gym.models.generator import S2PGenerator

    data = load_offline_data(dataset, progress=False)
    imagination = Imagination(
        DynamicsEnsemble.load(run / "dynamics"),
        S2PGenerator.load(run / "generator"),
        data,
        task=task,
        precision="bf16",
        device=device,
    )
    vector = SyntheticVectorEnv(envs, imagination=imagination, horizon=10**9)
    vector.reset(seed=0)
    vector.action_space.seed(0)
    vector.step(vector.action_space.sample())  # warm-up
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    start = time.perf_counter()
    for _ in range(steps):
        vector.step(vector.action_space.sample())
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return steps * envs / (time.perf_counter() - start)


def latent_iql_updates_per_s(dataset: str, device, tiny: bool, updates: int) -> float:
    """IQL updates/s on latent features that an (untrained) latent model encoded on
    ``device`` from the dataset's frames."""
    import torch

    from s2p_gym.data.loader import load_offline_data
    from s2p_gym.models.latent import LatentModel, LatentModelConfig
    from s2p_gym.offline.algorithms import IQLConfig, make_algorithm
    from s2p_gym.offline.latent_features import encode_episodes

    data = load_offline_data(dataset, progress=False)
    sizes = {"feature_dim": 16, "z1_dim": 4, "z2_dim": 8, "hidden": 16} if tiny else {}
    torch.manual_seed(0)
    config = LatentModelConfig(
        action_dim=data.actions.shape[1], image_size=data.frames_chw.shape[-1], **sizes
    )
    model = LatentModel(config).to(device).eval()
    features = encode_episodes(model, data, progress=False)
    obs, next_obs = features[data.obs_index], features[data.next_obs_index]
    learner = make_algorithm(
        "iql", (config.latent_dim,), data.actions.shape[1], IQLConfig(), device
    )
    rng = np.random.default_rng(0)

    def batch() -> dict:
        rows = rng.integers(0, len(obs), 256)
        return {
            "latent": obs[rows],
            "next_latent": next_obs[rows],
            "action": data.actions[rows],
            "reward": data.rewards[rows],
            "terminal": data.terminals[rows],
        }

    learner.update(batch())  # warm-up
    start = time.perf_counter()
    for _ in range(updates):
        learner.update(batch())
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return updates / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--device", default="cuda")
    parser.add_argument("--out", default="runs/gpu_check")
    parser.add_argument("--tiny", action="store_true", help="toy sizes: seconds on a CPU")
    parser.add_argument("--workers", type=int, default=max(1, min(8, os.cpu_count() or 1)))
    args = parser.parse_args()

    import torch

    from s2p_gym.config import ComputeConfig
    from s2p_gym.devices import resolve_compute
    from s2p_gym.tasks import get_task

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    os.environ["MINARI_DATASETS_PATH"] = str(out / "datasets")
    compute = resolve_compute(ComputeConfig(device=args.device))  # cuda fails here without one
    device = compute.device
    spec = get_task(TINY_TASK if args.tiny else TASK)
    dataset = f"s2p/{spec.name}-random"
    size, steps = (16, 250) if args.tiny else (64, 5000)
    on = ["--device", args.device]
    if args.tiny:
        generator = ["--steps", "2", "--batch-size", "2", "--unroll", "2", "--w-dim", "8"]
        generator += ["--base-channels", "4", "--max-channels", "8", "--mat-hidden", "4"]
        generator += ["--no-pose-maps", "--holdout-fraction", "0.5", "--checkpoint-every", "2"]
        dynamics = ["--members", "2", "--hidden", "16", "--max-steps", "20"]
        envs, env_steps, updates = 4, 3, 20
    else:
        generator = ["--steps", "400", "--max-minutes", "2", "--checkpoint-every", "200"]
        dynamics = ["--max-steps", "2000", "--max-minutes", "1"]
        envs, env_steps, updates = 256, 20, 2000
    timings: dict = {}
    stages: dict = {}
    total = time.perf_counter()
    with timed(stages, "check_env"):
        check_pixel_env(spec.env_id, size)
    with timed(stages, "dataset"):
        command("datasets", "build", f"{spec.name}-random", "--steps", steps, "--image-size",
                size, "--workers", 1 if args.tiny else args.workers, "--force")  # fmt: skip
    timings["dataset_steps_per_s"] = steps / stages["dataset"]
    with timed(stages, "generator"):
        command("train", "generator", "--dataset", dataset, "--out", out / "generator",
                "--sample-every", 10**6, *generator, *on)  # fmt: skip
    summary = json.loads((out / "generator" / "summary.json").read_text())
    timings["generator_images_per_s"] = summary["images_per_s"]
    timings["generator_precision"] = summary["compute"]["precision"]
    with timed(stages, "dynamics"):
        command("train", "dynamics", "--dataset", dataset, "--out", out / "dynamics", *dynamics,
                *on)  # fmt: skip
    timings["dynamics_steps_per_s"] = json.loads((out / "dynamics" / "summary.json").read_text())[
        "steps_per_s"
    ]
    with timed(stages, "synthetic_bf16"):
        timings["synthetic_bf16_frames_per_s"] = imagined_frames_per_s(
            out, dataset, spec.name, device, envs, env_steps
        )
    timings["synthetic_vector_envs"] = envs
    with timed(stages, "latent_iql"):
        timings["latent_iql_updates_per_s"] = latent_iql_updates_per_s(
            dataset, device, args.tiny, updates
        )
    timings["latent_iql_updates"] = updates
    report = {
        "device": str(device),
        "gpu": torch.cuda.get_device_name(device) if device.type == "cuda" else None,
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "python": platform.python_version(),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "tiny": args.tiny,
        "compute": compute.describe(),
        "timings": timings,
        "stage_seconds": stages,
        "total_seconds": round(time.perf_counter() - total, 3),
    }
    path = out / "gpu_check.json"
    path.write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report["timings"], indent=2))
    print(f"[gpu_check] wrote {path}")


if __name__ == "__main__":
    main()
