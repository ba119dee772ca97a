"""Generator speed on this machine (a benchmark, not a test).

Parameter counts; training images/s of ``s2p-gym train generator``'s own step
(:meth:`s2p_gym.training.generator.GeneratorTrainer.step`: one generator + two-scale
discriminator update, hinge + L1 + feature matching) for each training recipe; inference
images/s of recurrent ``generate`` at batch 1 and 256 trajectories; and the exact MAT shortcut
against the plain concatenated conv it replaces. 64 and 128 px, the CPU default config and the
paper-wide one (w 512 is StyleGAN's, 32..256 channels, MAT hidden 64).

Recipes: ``paper`` (16 teacher-forced pairs, float32), ``default-fp32`` (3 chains of 6
recurrent steps, float32) and ``default`` (the same in bfloat16 autocast, the CLI's choice on
CPUs with AMX / AVX-512 BF16).

    python benchmarks/generator_throughput.py --json benchmarks/results/generator_throughput.json
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import torch

from s2p_gym.io import write_json
from s2p_gym.models.discriminator import MultiScaleDiscriminator
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
from s2p_gym.models.norm import MAT
from s2p_gym.training.generator import GeneratorTrainConfig, GeneratorTrainer

CONFIGS = {
    "cpu-default": dict(w_dim=128, base_channels=16, max_channels=128, mat_hidden=32),
    "paper-wide": dict(w_dim=512, base_channels=32, max_channels=256, mat_hidden=64),
}
# The adversarial losses the recorded figures were measured with (discriminators included).
PAPER_LOSSES = dict(
    l1_weight=10.0, l2_weight=0.0, adversarial_weight=1.0, feature_matching_weight=10.0
)
RECIPES = {
    "paper": dict(batch_size=16, unroll=1, precision="fp32", **PAPER_LOSSES),
    "default-fp32": dict(batch_size=3, unroll=6, precision="fp32", **PAPER_LOSSES),
    "default": dict(batch_size=3, unroll=6, precision="bf16", **PAPER_LOSSES),
}
STATE_DIM = 17  # cheetah


def timed(function, repeats: int) -> float:
    """Seconds per call, after one warm-up call."""
    function()
    start = time.perf_counter()
    for _ in range(repeats):
        function()
    return (time.perf_counter() - start) / repeats


def training_images_per_s(generator, recipe: str, size: int, repeats: int) -> float:
    """Frames per second that ``GeneratorTrainer.step`` trains with ``recipe`` on random data."""
    settings = dict(RECIPES[recipe])
    precision = settings.pop("precision")
    config = GeneratorTrainConfig(**settings)
    discriminator = MultiScaleDiscriminator(STATE_DIM, base_channels=32)
    trainer = GeneratorTrainer(config, generator, discriminator, None, precision)
    frames = config.batch_size * config.unroll
    state = torch.randn(frames, STATE_DIM)
    real = torch.rand(frames, 3, size, size) * 2 - 1
    first = torch.rand(config.batch_size, 3, size, size) * 2 - 1
    seconds = timed(lambda: trainer.step(state, real, first), repeats)
    return frames / seconds


def measure(name: str, size: int, repeats: int, recipes: list[str], batch: int = 16) -> dict:
    """The figures of one config at one image size."""
    generator = S2PGenerator(GeneratorConfig(state_dim=STATE_DIM, image_size=size, **CONFIGS[name]))
    training = {
        f"train_images_per_s_{recipe}": training_images_per_s(generator, recipe, size, repeats)
        for recipe in recipes
    }
    generator.eval()
    first = (torch.rand(256, size, size, 3) * 255).byte().numpy()
    states = torch.randn(256, 4, STATE_DIM).numpy()
    one = timed(lambda: generator.generate(states[0], first[0]), repeats)
    many = timed(lambda: generator.generate(states, first), 1)
    # The same forward with MAT's plain concatenated conv instead of the shortcut.
    state, prev = torch.randn(batch, STATE_DIM), torch.rand(batch, 3, size, size) * 2 - 1
    with torch.inference_mode():
        fast = timed(lambda: generator(state, prev), repeats)
        with mock.patch.object(MAT, "shared_features", MAT.shared_features_reference):
            plain = timed(lambda: generator(state, prev), repeats)
    return {
        "config": name,
        "image_size": size,
        "parameters": generator.parameter_count(),
        **training,
        "generate_batch1_images_per_s": 4 / one,
        "generate_batch256_images_per_s": 256 * 4 / many,
        "forward16_seconds_fast_mat": fast,
        "forward16_seconds_plain_mat": plain,
        "mat_shortcut_speedup": plain / fast,
    }


def training(row: dict) -> list[tuple[str, float]]:
    """The training figures of a row."""
    return [(k, v) for k, v in row.items() if k.startswith("train_images_per_s_")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,128")
    parser.add_argument("--configs", default="cpu-default,paper-wide")
    parser.add_argument("--recipes", default=",".join(RECIPES))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    rows = []
    for name in args.configs.split(","):
        for size in map(int, args.sizes.split(",")):
            row = measure(name, size, args.repeats, args.recipes.split(","))
            rows.append(row)
            if args.json:  # after every row: a long run that is stopped keeps what it measured
                write_json(args.json, {"threads": torch.get_num_threads(), "rows": rows})
            print(
                f"{name} {size}px: {row['parameters'] / 1e6:.2f}M params, train img/s "
                + ", ".join(f"{k[len('train_images_per_s_') :]} {v:.1f}" for k, v in training(row))
                + ", generate b1 "
                f"{row['generate_batch1_images_per_s']:.1f} / b256 "
                f"{row['generate_batch256_images_per_s']:.1f} img/s, MAT shortcut "
                f"{row['mat_shortcut_speedup']:.2f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
