"""Checks s2p-gym's LPIPS and backbone layouts against the reference code (run by hand).

Needs the ``lpips`` and ``torchvision`` packages, neither a dependency of s2p-gym; no ImageNet
weights (none can be downloaded here): both sides get the same random backbone weights and the
``lpips`` package's own v0.1 linear weights, so the check covers the layout (torchvision's
module indices and shapes) and the maths (input scaling, channel normalisation, weighted
squared difference, spatial mean, sum over layers)::

    pip install --no-deps --target /tmp/lpips-check lpips torchvision==<the one matching torch>
    PYTHONPATH=/tmp/lpips-check python benchmarks/check_lpips_reference.py

A torchvision wheel built for another torch fails at import on its compiled operators; only its
model definitions are needed, so they are then loaded without the package's ``__init__``.
"""

from __future__ import annotations

import importlib.util
import sys
import tempfile
import types
import warnings
from pathlib import Path
from types import ModuleType

import torch

from s2p_gym.evaluation.lpips import LPIPS, LPIPS_BACKBONES
from s2p_gym.models.backbones import VGG19, TorchvisionFeatures, load_backbone_state_dict


def import_torchvision_models() -> ModuleType:
    """``torchvision.models``, falling back to its pure-Python sources (see the docstring)."""
    try:
        import torchvision.models as models

        return models
    except RuntimeError as error:
        spec = importlib.util.find_spec("torchvision")
        if spec is None or not spec.submodule_search_locations:
            raise
        print(f"torchvision's compiled ops do not load ({error}); using its model sources only")
        for name in [n for n in sys.modules if n == "torchvision" or n.startswith("torchvision.")]:
            del sys.modules[name]
        package = types.ModuleType("torchvision")
        package.__path__ = list(spec.submodule_search_locations)
        sys.modules["torchvision"] = package
        import torchvision.models as models

        package.models = models
        return models


def main() -> None:
    """Prints the largest differences; exits non-zero when one exceeds the tolerance."""
    models = import_torchvision_models()
    import lpips  # after torchvision is importable

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from lpips_reference_case import deterministic_lpips

    torch.manual_seed(0)
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for spec, constructor in (
            (VGG19, models.vgg19),
            *((s, getattr(models, s.name)) for s in LPIPS_BACKBONES.values()),
        ):
            reference = constructor().eval()
            path = Path(tmp) / spec.torchvision_file
            torch.save(reference.state_dict(), path)
            ours = TorchvisionFeatures(spec).eval()
            ours.load_state_dict(load_backbone_state_dict(spec, path))
            x = torch.randn(2, 3, 64, 64)
            with torch.no_grad():
                expected, taps = [], set(spec.taps)
                h = x
                for index, layer in enumerate(reference.features):
                    h = layer(h)
                    if index in taps:
                        expected.append(h.clone())
                got = ours(x)
            gap = max((a - b).abs().max().item() for a, b in zip(got, expected, strict=True))
            print(f"{spec.name} taps {spec.tap_names}: max |ours - torchvision| = {gap:.2e}")
            worst = max(worst, gap)
        for net, spec in LPIPS_BACKBONES.items():
            reference = lpips.LPIPS(net=net, pretrained=True, pnet_rand=True, verbose=False).eval()
            # lpips keeps torchvision's modules in slices under their original indices.
            backbone = {
                "features." + key.split(".", 1)[1]: value
                for key, value in reference.net.state_dict().items()
            }
            path = Path(tmp) / f"lpips_{spec.torchvision_file}"
            torch.save(backbone, path)
            lin = Path(lpips.__file__).parent / "weights" / "v0.1" / f"{net}.pth"
            with warnings.catch_warnings():  # a random backbone is the point here
                warnings.filterwarnings("ignore", message=".*is not torchvision's")
                ours = LPIPS.from_local(net, backbone=path, lin=lin)
            x = torch.rand(8, 3, 64, 64) * 2 - 1
            y = (x + 0.3 * torch.randn_like(x)).clamp(-1, 1)
            with torch.no_grad():
                expected = reference(x, y).flatten()
                got = ours(x, y)
            gap = (got - expected).abs().max().item()
            print(
                f"LPIPS {net}: distances {got[:3].tolist()} ... max |ours - lpips| = {gap:.2e} "
                f"(relative {gap / expected.abs().max().item():.1e})"
            )
            worst = max(worst, gap / expected.abs().max().item())
        # The deterministic case tests/test_lpips.py checks against these printed distances.
        for net in LPIPS_BACKBONES:
            ours, x, y = deterministic_lpips(net)
            reference = lpips.LPIPS(net=net, pretrained=True, pnet_rand=True, verbose=False).eval()
            reference.net.load_state_dict(
                {
                    key: ours.backbone.state_dict()["features." + key.split(".", 1)[1]]
                    for key in reference.net.state_dict()
                }
            )
            for layer, weight in enumerate(ours.lin):
                getattr(reference, f"lin{layer}").model[-1].weight.data.copy_(weight)
            with torch.no_grad():
                expected = reference(x, y).flatten()
                got = ours(x, y)
            gap = ((got - expected).abs().max() / expected.abs().max()).item()
            print(
                f"deterministic case {net}: lpips package {expected.tolist()!r}, "
                f"relative gap {gap:.1e}"
            )
            worst = max(worst, gap)
    print(f"worst difference {worst:.2e}")
    if worst > 1e-4:
        raise SystemExit("s2p-gym differs from the reference code.")


if __name__ == "__main__":
    main()
