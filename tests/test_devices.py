"""One device and precision rule for every command, tested on a CPU with CUDA faked."""

import dataclasses

import pytest
import torch
import tyro

from s2p_gym import devices
from s2p_gym.cli import COMMANDS, _load
from s2p_gym.config import ComputeConfig
from s2p_gym.devices import apply_precision, resolve_compute, resolve_device


@pytest.fixture
def gpus(monkeypatch):
    """``gpus(n, rank=0, ranks=1)``: this process sees ``n`` CUDA devices as local rank
    ``rank`` of ``ranks`` (torchrun's variables)."""

    def fake(count: int, rank: int = 0, ranks: int = 1) -> None:
        monkeypatch.setattr(torch.cuda, "is_available", lambda: count > 0)
        monkeypatch.setattr(torch.cuda, "device_count", lambda: count)
        monkeypatch.setenv("LOCAL_RANK", str(rank))
        monkeypatch.setenv("RANK", str(rank))
        monkeypatch.setenv("LOCAL_WORLD_SIZE", str(ranks))
        monkeypatch.setenv("WORLD_SIZE", str(ranks))
        devices._announced.clear()

    return fake


def test_auto_takes_the_local_ranks_gpu_when_there_is_one_per_rank(gpus):
    gpus(2, rank=1, ranks=2)
    assert resolve_device("auto") == resolve_device("cuda") == torch.device("cuda", 1)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    gpus(1)
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")


def test_more_ranks_than_gpus_runs_auto_on_the_cpu_with_a_message_and_refuses_cuda(gpus, capsys):
    gpus(1, rank=0, ranks=2)
    assert resolve_device("auto") == torch.device("cpu")
    assert "2 ranks on this machine share 1 CUDA device" in capsys.readouterr().err
    with pytest.raises(ValueError, match="--nproc_per_node 1"):
        resolve_device("cuda")
    gpus(2, rank=1, ranks=2)
    with pytest.raises(ValueError, match="local rank"):
        resolve_device("cuda:0")  # two ranks on one GPU: NCCL would refuse
    gpus(1)
    with pytest.raises(ValueError, match="1 CUDA device"):
        resolve_device("cuda:1")


def test_without_cuda_auto_is_the_cpu_and_cuda_fails_clearly(gpus, capsys):
    gpus(0)
    assert resolve_device("auto") == torch.device("cpu")
    assert "no CUDA device" in capsys.readouterr().err
    with pytest.raises(ValueError, match="no CUDA device"):
        resolve_device("cuda")
    with pytest.raises(ValueError, match="device must be"):
        ComputeConfig(device="gpu")
    with pytest.raises(ValueError, match="threads"):
        ComputeConfig(threads=0)


def compute_configs(config) -> list[ComputeConfig]:
    """The compute configs inside a command's config (itself, or nested fields)."""
    if isinstance(config, ComputeConfig):
        return [config]
    if not dataclasses.is_dataclass(config):
        return []
    return [c for f in dataclasses.fields(config) for c in compute_configs(getattr(config, f.name))]


COMPUTING = {
    "demo", "train generator", "train latent", "train eta", "train dynamics", "train sac",
    "evaluate generator", "evaluate dynamics", "augment", "zero-shot cheetah-jump",
    "zero-shot walker-run", "experiment",
}  # fmt: skip
"""The commands that run torch models."""


@pytest.mark.parametrize("words", sorted(COMPUTING))
def test_every_command_embeds_one_compute_config_defaulting_to_auto(words):
    command = next(c for c in COMMANDS if " ".join(c.words) == words)
    kind = _load(command.config)
    required = ["s2p/reacher-easy-random"] if words == "experiment" else []  # its dataset
    flags = ["--device", "cpu", "--threads", "2", "--precision", "fp32"]
    parsed = tyro.cli(kind, args=[*required, *flags])
    first = compute_configs(parsed)[0]
    assert (first.device, first.threads, first.precision) == ("cpu", 2, "fp32")
    default = compute_configs(tyro.cli(kind, args=required))[0]
    # SAC's small networks take one update per env step: its default device is the CPU.
    assert default.device == ("cpu" if words == "train sac" else "auto")
    assert default.precision == "auto"


def test_precision_sets_float32_matmuls_and_convolutions_and_says_so():
    torch.backends.cudnn.allow_tf32 = True  # torch's default on CUDA
    torch.backends.cuda.matmul.allow_tf32 = True
    try:
        for precision in ("fp32", "bf16"):
            described = apply_precision(precision)
            assert not torch.backends.cudnn.allow_tf32
            assert not torch.backends.cuda.matmul.allow_tf32
            assert torch.get_float32_matmul_precision() == "highest"
            assert described["autocast"] == ("bfloat16" if precision == "bf16" else None)
    finally:
        torch.backends.cudnn.allow_tf32 = True


def test_bf16_is_native_from_ampere_on(monkeypatch):
    for capability, native in (((7, 5), False), ((8, 0), True), ((9, 0), True)):
        monkeypatch.setattr(torch.cuda, "get_device_capability", lambda d, c=capability: c)
        assert devices.bf16_is_fast(torch.device("cuda", 0)) is native


def test_a_float32_command_records_fp32_and_a_run_resolves_auto_for_its_device(monkeypatch):
    monkeypatch.setattr(devices, "bf16_is_fast", lambda device: True)
    cpu = torch.device("cpu")
    config = ComputeConfig(device="cpu", precision="auto")
    assert resolve_compute(config, cpu).precision == "bf16"
    assert resolve_compute(config, cpu, autocasts=False).precision == "fp32"
    described = resolve_compute(ComputeConfig(device="cpu", threads=1)).describe()
    assert described["device"] == "cpu" and described["threads"] == 1
    assert described["precision"] == "bf16" and described["bf16_is_fast"] is True
