"""Shared fixtures: every test renders headlessly and keeps its files in a temp dir."""

from __future__ import annotations

import pytest

import s2p_gym  # noqa: F401  (registers the ids)
from s2p_gym.tasks import TASKS


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread per test: the suite's tensors are tiny, and other jobs may share the
    cores (where more threads make small ops much slower)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(params=sorted(TASKS), ids=sorted(TASKS))
def task_name(request) -> str:
    """Each task of the table in turn."""
    return request.param


@pytest.fixture
def no_local_lpips(tmp_path, monkeypatch):
    """Hides any LPIPS weights this machine has: an empty torch cache and no lpips package."""
    from s2p_gym.evaluation import lpips

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty_torch_home"))
    monkeypatch.setattr(lpips, "installed_lpips_package", lambda: None)


@pytest.fixture
def fake_lpips_weights(tmp_path, no_local_lpips):
    """A factory of LPIPS weight files laid out as the real ones (torchvision's backbone state
    dict, the lpips package's ``lin<l>.model.1.weight``), with random values: ``(net) ->
    (backbone_path, lin_path)``."""
    import torch

    from s2p_gym.evaluation.lpips import LPIPS

    def write(net: str = "alex") -> tuple:
        torch.manual_seed(0)
        model = LPIPS(net)
        backbone = tmp_path / f"{net}_backbone.pth"
        # torchvision's files also hold the classifier: the loader must drop it.
        state = dict(model.backbone.state_dict(), **{"classifier.1.weight": torch.zeros(4, 4)})
        torch.save(state, backbone)
        lin = tmp_path / f"{net}_lin.pth"
        torch.save(
            {
                f"lin{layer}.model.1.weight": torch.rand(1, channels, 1, 1)
                for layer, channels in enumerate(model.backbone.tap_channels)
            },
            lin,
        )
        return backbone, lin

    return write
