"""Floating-point operations of one unit of training work, counted by PyTorch's FlopCounterMode
(matrix multiplies and convolutions, forward and backward; one multiply-add is 2 FLOPs).

The per-unit costs behind docs/results/scaling.md's accelerator estimates: no accelerator was
available to measure them, so an accelerator's time is these counts over its sustained rate.

- a generator training image: ``GeneratorTrainer.step`` (generator and two-scale
  discriminator, hinge + L1 + feature matching) at the paper's recipe (16 pairs), paper-wide
  at 128 px and the CPU default at 64 px;
- a latent-model step: the negative ELBO's forward and backward on 16 sequences of 8 frames;
- an offline-learner update at batch 128 on 288-d latents, at widths 1024 and 256.

    python benchmarks/flop_counts.py --json benchmarks/results/flop_counts.json
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from s2p_gym.io import write_json
from s2p_gym.models.discriminator import MultiScaleDiscriminator
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
from s2p_gym.models.latent import LatentModel, LatentModelConfig
from s2p_gym.offline.algorithms import CQLConfig, IQLConfig, make_algorithm
from s2p_gym.training.generator import GeneratorTrainConfig, GeneratorTrainer

STATE_DIM, ACTION_DIM, LATENT = 17, 6, 288  # cheetah; the paper's latent size
GENERATORS = {
    "paper-wide": dict(w_dim=512, base_channels=32, max_channels=256, mat_hidden=64),
    "cpu-default": dict(w_dim=128, base_channels=16, max_channels=128, mat_hidden=32),
}
PAPER_RECIPE = dict(batch_size=16, unroll=1, l1_weight=10.0, l2_weight=0.0)


def counted(function) -> int:
    with FlopCounterMode(display=False) as counter:
        function()
    return counter.get_total_flops()


def generator_flops_per_image(name: str, size: int) -> int:
    torch.manual_seed(0)
    generator = S2PGenerator(
        GeneratorConfig(state_dim=STATE_DIM, image_size=size, **GENERATORS[name])
    )
    config = GeneratorTrainConfig(
        **PAPER_RECIPE, adversarial_weight=1.0, feature_matching_weight=10.0
    )
    discriminator = MultiScaleDiscriminator(STATE_DIM, base_channels=32)
    trainer = GeneratorTrainer(config, generator, discriminator, None, "fp32")
    state = torch.randn(config.batch_size, STATE_DIM)
    real = torch.rand(config.batch_size, 3, size, size) * 2 - 1
    first = torch.rand(config.batch_size, 3, size, size) * 2 - 1
    return counted(lambda: trainer.step(state, real, first)) // config.batch_size


def latent_flops_per_step(size: int, batch: int = 16, length: int = 8) -> int:
    torch.manual_seed(0)
    model = LatentModel(LatentModelConfig(action_dim=ACTION_DIM, image_size=size))
    images = torch.rand(batch, length, 3, size, size) * 2 - 1
    actions = torch.rand(batch, length - 1, ACTION_DIM) * 2 - 1
    return counted(lambda: model.elbo(images, actions)["loss"].backward())


def learner_flops_per_update(algo: str, hidden: int, batch: int = 128) -> int:
    torch.manual_seed(0)
    config = {"iql": IQLConfig, "cql": CQLConfig}[algo](hidden=hidden)
    learner = make_algorithm(algo, (LATENT,), ACTION_DIM, config)
    rng = np.random.default_rng(0)
    data = {
        "latent": rng.normal(size=(batch, LATENT)).astype(np.float32),
        "next_latent": rng.normal(size=(batch, LATENT)).astype(np.float32),
        "action": rng.uniform(-1, 1, (batch, ACTION_DIM)).astype(np.float32),
        "reward": rng.normal(size=batch).astype(np.float32),
        "terminal": np.zeros(batch, bool),
    }
    return counted(lambda: learner.update(data))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    record = {
        "generator_gflops_per_image": {
            f"{name}, {size} px": generator_flops_per_image(name, size) / 1e9
            for name, size in (("paper-wide", 128), ("paper-wide", 64), ("cpu-default", 64))
        },
        "latent_gflops_per_step_16x8": {
            f"{size} px": latent_flops_per_step(size) / 1e9 for size in (64, 128)
        },
        "learner_gflops_per_update_batch128": {
            f"{algo}, width {hidden}": learner_flops_per_update(algo, hidden) / 1e9
            for algo in ("iql", "cql")
            for hidden in (1024, 256)
        },
    }
    print(json.dumps(record, indent=2))
    if args.json:
        write_json(args.json, record)


if __name__ == "__main__":
    main()
