"""How well a state encoder reads the states behind real frames and behind imagined ones.

The pixel rungs of the Table 1 ladder train on a state encoder's features
(docs/results/offline-rl.md#the-ladder): whatever it reads wrong from an imagined frame reaches
the learner, beside a reward computed from the imagined state. Per state component, the
held-out-style R^2 and the mean absolute error (in the encoder's standardised units) of its
features against the states that made the frames: on every frame of the real dataset, and on
the imagined next frames of each augmented dataset (its ``synthetic`` transitions). The
features come from the experiments' cache (``cached_features``: encoded once per model and
dataset build). For reacher, whose target is part of the drawn scene, it also measures how far
the target an imagined next state implies (finger plus ``to_target``) lies from its start
state's: 0 in the real physics, where the target never moves within an episode.

python benchmarks/encoder_readout.py \
    --encoder benchmarks/results/table1/encoders/reacher-easy-random \
    --real s2p/reacher-easy-random-v0 \
    --imagined s2p/reacher-easy-random-oracle-ens-var-next-state-v0 \
        s2p/reacher-easy-random-s2p-ens-var-next-state-v0 \
    --json benchmarks/results/table1/diagnosis/reacher-easy-random_encoder_readout.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from s2p_gym.data.build import task_of_dataset
from s2p_gym.data.loader import load_offline_data
from s2p_gym.envs.pixel_env import S2PPixelEnv
from s2p_gym.envs.state_physics import physics_from_state
from s2p_gym.offline.latent_features import cached_features, load_representation
from s2p_gym.tasks import get_task


def component_names(task: str, latent_dim: int) -> list[str]:
    """``position[0]``, ...: the state layout's entries, then the periodic angles' cosines."""
    names = [f"{key}[{i}]" for key, size in get_task(task).state_layout for i in range(size)]
    return names + [f"cos[{i}]" for i in range(latent_dim - len(names))]


def readout(features: np.ndarray, targets: np.ndarray) -> dict[str, list[float]]:
    """Per component: R^2 of ``features`` against ``targets`` and their mean absolute error."""
    r2 = 1 - ((features - targets) ** 2).mean(0) / np.maximum(targets.var(0), 1e-12)
    return {"r2": r2.round(3).tolist(), "mae": np.abs(features - targets).mean(0).round(3).tolist()}


def target_shift(task: str, starts: np.ndarray, next_states: np.ndarray) -> dict | None:
    """Reacher: the distance (m) between the target each next state implies and its start's."""
    if task != "reacher-easy":
        return None
    env = S2PPixelEnv(task, obs_type="state")
    shift = np.array(
        [
            np.linalg.norm(physics_from_state(env, after)[1] - physics_from_state(env, before)[1])
            for before, after in zip(starts, next_states, strict=True)
        ]
    )
    env.close()
    return {"mean": float(shift.mean()), "p90": float(np.quantile(shift, 0.9))}


def frames_read(encoder_dir: str, dataset_id: str, task: str, imagined: bool) -> dict:
    """The readout of ``dataset_id``'s frames: all of them, or its imagined next frames."""
    encoder = load_representation(encoder_dir, device="cpu")
    features = cached_features(encoder_dir, dataset_id).features
    data = load_offline_data(dataset_id, progress=False, with_frames=False)
    if imagined:
        if data.synthetic is None or not data.synthetic.any():
            raise SystemExit(f"{dataset_id} holds no imagined transitions: pass it as --real.")
        frames = data.next_obs_index[data.synthetic]
    else:
        frames = np.arange(len(data.states))
    with torch.no_grad():
        targets = encoder.targets(torch.as_tensor(data.states[frames])).numpy()
    record = {"dataset": dataset_id, "frames": len(frames)}
    if imagined:
        starts = data.states[data.obs_index[data.synthetic]]
        record["target_shift"] = target_shift(task, starts, data.states[frames])
    return record | readout(features[frames], targets)


def markdown(task: str, rows: list[dict]) -> str:
    names = component_names(task, len(rows[0]["r2"]))
    lines = [
        "| frames | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for row in rows:
        cells = [f"{r2:.2f} ({mae:.2f})" for r2, mae in zip(row["r2"], row["mae"], strict=True)]
        lines.append(f"| {row['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--encoder", required=True, help="the state encoder's folder")
    parser.add_argument("--real", required=True, help="the real pixel dataset (versioned id)")
    parser.add_argument("--imagined", nargs="*", default=[], help="augmented datasets")
    parser.add_argument("--json", type=Path, help="write the readout here too")
    args = parser.parse_args()
    task = task_of_dataset(args.real).name
    rows = [frames_read(args.encoder, args.real, task, imagined=False) | {"label": "real, all"}]
    for dataset_id in args.imagined:
        row = frames_read(args.encoder, dataset_id, task, imagined=True)
        rows.append(row | {"label": f"imagined, {dataset_id}"})
    print("R^2 (mean absolute error, standardised) per state component\n")
    print(markdown(task, rows))
    for row in rows:
        if row.get("target_shift"):
            shift = row["target_shift"]
            print(f"{row['label']}: target shift {shift['mean']:.4f} m (p90 {shift['p90']:.4f})")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        record = {"encoder": args.encoder, "task": task, "rows": rows}
        args.json.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
