"""Generator speed on this machine (a benchmark, not a test).

Parameter counts; training images/s (one generator + two-scale discriminator step, batch 16,
hinge + L1 + feature matching, as ``s2p-gym train generator`` runs it); inference images/s of
recurrent ``generate`` at batch 1 and 256 trajectories; and the exact MAT shortcut against the
plain concatenated conv it replaces. 64 and 128 px, the CPU default config and the paper-wide
one (w 512 is StyleGAN's, 32..256 channels, MAT hidden 64).

    python benchmarks/generator_throughput.py --json benchmarks/results/generator_throughput.json
"""

from __future__ import annotations

import argparse
import time
from unittest import mock

import torch
import torch.nn.functional as F

from s2p_gym.io import write_json
from s2p_gym.models.discriminator import MultiScaleDiscriminator
from s2p_gym.models.generator import GeneratorConfig, S2PGenerator
from s2p_gym.models.losses import feature_matching_loss, hinge_d_loss, hinge_g_loss
from s2p_gym.models.norm import MAT

CONFIGS = {
    "cpu-default": dict(w_dim=128, base_channels=16, max_channels=128, mat_hidden=32),
    "paper-wide": dict(w_dim=512, base_channels=32, max_channels=256, mat_hidden=64),
}
STATE_DIM = 17  # cheetah


def timed(function, repeats: int) -> float:
    """Seconds per call, after one warm-up call."""
    function()
    start = time.perf_counter()
    for _ in range(repeats):
        function()
    return (time.perf_counter() - start) / repeats


def training_step(generator, discriminator, g_opt, d_opt, batch: int, size: int):
    state = torch.randn(batch, STATE_DIM)
    real = torch.rand(batch, 3, size, size) * 2 - 1
    prev = torch.rand(batch, 3, size, size) * 2 - 1

    def step():
        fake = generator(state, prev)
        d_loss = hinge_d_loss(discriminator(state, real), discriminator(state, fake.detach()))
        d_opt.zero_grad()
        d_loss.backward()
        d_opt.step()
        fake_out = discriminator(state, fake)
        with torch.no_grad():
            real_out = discriminator(state, real)
        g_loss = (
            10 * F.l1_loss(fake, real)
            + hinge_g_loss(fake_out)
            + 10 * feature_matching_loss(real_out, fake_out)
        )
        g_opt.zero_grad()
        g_loss.backward()
        g_opt.step()

    return step


def measure(name: str, size: int, repeats: int, batch: int = 16) -> dict:
    """The figures of one config at one image size."""
    generator = S2PGenerator(GeneratorConfig(state_dim=STATE_DIM, image_size=size, **CONFIGS[name]))
    discriminator = MultiScaleDiscriminator(STATE_DIM, base_channels=32)
    g_opt = torch.optim.Adam(generator.parameters(), 2e-4)
    d_opt = torch.optim.Adam(discriminator.parameters(), 2e-4)
    train_seconds = timed(
        training_step(generator, discriminator, g_opt, d_opt, batch, size), repeats
    )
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
        "train_images_per_s": batch / train_seconds,
        "generate_batch1_images_per_s": 4 / one,
        "generate_batch256_images_per_s": 256 * 4 / many,
        "forward16_seconds_fast_mat": fast,
        "forward16_seconds_plain_mat": plain,
        "mat_shortcut_speedup": plain / fast,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,128")
    parser.add_argument("--configs", default="cpu-default,paper-wide")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: default)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    rows = []
    for name in args.configs.split(","):
        for size in map(int, args.sizes.split(",")):
            row = measure(name, size, args.repeats)
            rows.append(row)
            if args.json:  # after every row: a long run that is stopped keeps what it measured
                write_json(args.json, {"threads": torch.get_num_threads(), "rows": rows})
            print(
                f"{name} {size}px: {row['parameters'] / 1e6:.2f}M params, train "
                f"{row['train_images_per_s']:.1f} img/s, generate b1 "
                f"{row['generate_batch1_images_per_s']:.1f} / b256 "
                f"{row['generate_batch256_images_per_s']:.1f} img/s, MAT shortcut "
                f"{row['mat_shortcut_speedup']:.2f}x",
                flush=True,
            )


if __name__ == "__main__":
    main()
