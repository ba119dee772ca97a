"""Shared fixtures: every test renders headlessly and keeps its files in a temp dir."""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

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


TINY_CARTPOLE = "s2p/cartpole-swingup-random"


@pytest.fixture(scope="session")
def tiny_cartpole_root(tmp_path_factory) -> Path:
    """A Minari root holding ``s2p/cartpole-swingup-random-v0`` at its smallest useful size (two
    125-step episodes, 16 px), built once per session: tests take copies (:func:`tiny_cartpole`)."""
    from s2p_gym.data.build import BuildConfig, build_dataset

    root = tmp_path_factory.mktemp("tiny_cartpole")
    previous = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        build_dataset(BuildConfig(name="cartpole-swingup-random", steps=250, image_size=16))
    finally:
        if previous is None:
            del os.environ["MINARI_DATASETS_PATH"]
        else:
            os.environ["MINARI_DATASETS_PATH"] = previous
    return root


@pytest.fixture
def tiny_cartpole(tiny_cartpole_root, tmp_path, monkeypatch) -> Path:
    """This test's own Minari root (``tmp_path / "minari"``, set as ``MINARI_DATASETS_PATH``)
    with a copy of the session's tiny ``s2p/cartpole-swingup-random`` in it, which the test may
    change or build beside."""
    root = tmp_path / "minari"
    shutil.copytree(tiny_cartpole_root, root, dirs_exist_ok=True)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture
def tiny_recipes(monkeypatch):
    """``tiny_recipes(steps=250, image_size=16)`` shrinks the recorded recipe of every dataset
    version for this test, so that first-load builds (which build a version's recipe, the
    paper's 50k steps) stay quick."""
    from s2p_gym.data import versions

    def shrink(**recipe) -> None:
        for name, rows in list(versions.VERSIONS.items()):
            shrunk = tuple(dataclasses.replace(row, **recipe) for row in rows)
            monkeypatch.setitem(versions.VERSIONS, name, shrunk)

    return shrink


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


@pytest.fixture
def tiny_cartpole_states(tiny_cartpole) -> Path:
    """:func:`tiny_cartpole`'s root with ``s2p/cartpole-swingup-random-states-v0`` built beside
    the pixel dataset: the same transitions (same seed), state observations only."""
    from s2p_gym.data.build import BuildConfig, build_dataset

    config = BuildConfig(name="cartpole-swingup-random", steps=250, image_size=16, states_only=True)
    build_dataset(config)
    return tiny_cartpole
