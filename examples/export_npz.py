"""Export an s2p dataset's transitions, frame-stacked, to a plain ``.npz`` for any library.

    python examples/export_npz.py --dataset s2p/reacher-easy-random --out reacher.npz
    python examples/export_npz.py --dataset s2p/reacher-easy-random \
        --augmented s2p/reacher-easy-random-s2p --real-fraction 0.5 --samples 100000 --out mix.npz

The file holds ``obs``/``next_obs`` ``(N, 3k, H, W)`` uint8 (stacks as s2p-gym samples them),
``action``, ``reward``, ``terminal``, ``timeout``, ``state``/``next_state``, the
``episode``/``episode_step`` of each transition (-1 for a sampled mix) and ``synthetic`` (the
transition was imagined) where the data flags it; ``np.load(path)`` reads it without pickle,
and ``examples/train_npz_bc.py`` trains a CORL-style learner on it.
"""

from __future__ import annotations

import argparse

import s2p_gym  # noqa: F401  (resolves version-less dataset ids)
from s2p_gym.data.loader import load_offline_data
from s2p_gym.data.mixing import MixedSampler
from s2p_gym.offline.adapters import load_npz, to_npz

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--dataset", default="s2p/reacher-easy-random")
parser.add_argument("--augmented", default=None, help="an -s2p dataset to mix in")
parser.add_argument("--real-fraction", type=float, default=0.5, help="f of the mix")
parser.add_argument("--samples", type=int, default=None, help="transitions of the mix")
parser.add_argument("--out", default="reacher-easy-random.npz")
parser.add_argument("--frame-stack", type=int, default=3)
parser.add_argument("--compress", action="store_true", help="smaller file, slower to write")
parser.add_argument("--force", action="store_true", help="replace an existing file")
args = parser.parse_args()

source = load_offline_data(args.dataset)
if args.augmented:
    if args.samples is None:
        parser.error("a mix has no fixed set of transitions: pass --samples")
    source = MixedSampler(source, load_offline_data(args.augmented), args.real_fraction)
path = to_npz(
    source, args.out, args.frame_stack, args.samples, compress=args.compress, overwrite=args.force
)
arrays = load_npz(path)
for key, value in arrays.items():
    print(f"{key:>13}: {value.dtype} {value.shape}")
