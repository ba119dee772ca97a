import argparse
import dataclasses
import json
import os

import numpy as np
import pytest
from PIL import Image

from s2p_gym.cli import main
from s2p_gym.io import atomic_path, frame_strip, save_gif


def test_atomic_path_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.bin"
    with pytest.raises(RuntimeError), atomic_path(target) as temp:
        temp.write_bytes(b"half")
        raise RuntimeError("interrupted")
    assert list(tmp_path.iterdir()) == []


def test_atomic_path_result_has_plain_file_permissions(tmp_path):
    with atomic_path(tmp_path / "out.bin") as temp:
        temp.write_bytes(b"data")
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "out.bin").stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_path_refuses_to_overwrite(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"keep")
    with pytest.raises(FileExistsError, match="--force"):
        atomic_path(target)
    assert target.read_bytes() == b"keep"


def test_gif_and_strip(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (5, 8, 8, 3), dtype=np.uint8)
    path = save_gif(tmp_path / "a.gif", frames, scale=2)
    with Image.open(path) as gif:
        assert gif.n_frames == 5 and gif.size == (16, 16)
    assert frame_strip(frames, max_frames=3).shape == (8, 24, 3)
    with pytest.raises(ValueError, match="uint8"):
        save_gif(tmp_path / "b.gif", frames.astype(np.float32))


TINY_DEMO = [
    "--episodes", "2", "--image-size", "16", "--generator-steps", "3",
    "--generator-batch-size", "4", "--dynamics-steps", "5", "--augment-transitions", "8",
    "--rollout-steps", "3", "--vector-envs", "4", "--throughput-steps", "4",
]  # fmt: skip


def test_demo_runs_the_whole_pipeline_and_writes_its_report(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *TINY_DEMO]) == 0
    report = json.loads((out / "report.json").read_text())
    for key in ("psnr", "ssim", "copy_prev_psnr", "synthetic_steps_per_s", "real_steps_per_s"):
        assert np.isfinite(report[key]), key
    assert report["synthetic_steps_per_s"] > 0 and report["real_steps_per_s"] > 0
    assert 0 < report["copy_prev_psnr"] < 100 and -1 <= report["ssim"] <= 1
    assert report["augmented_transitions"] == 8
    assert set(report["stage_seconds"]) >= {"dataset", "dynamics", "generator", "augmentation"}
    with Image.open(out / "real_vs_imagined.gif") as gif:
        assert gif.n_frames == 3 and gif.size == (2 * 3 * 16, 2 * 16)  # real | imagined | error
    augmented = out / "datasets" / "s2p" / "reacher-easy-random-s2p-v0"
    assert (augmented / "card.json").is_file()
    assert "report.json" in capsys.readouterr().out
    with pytest.raises(FileExistsError, match="--force"):
        main(["demo", "--out", str(out), *TINY_DEMO])


def test_cli_tasks(capsys):
    assert main(["tasks"]) == 0
    assert "S2P/CheetahJump-v0" in capsys.readouterr().out


def _all_subparsers(parser: argparse.ArgumentParser):
    """Yields every (sub)parser under ``parser``, depth first."""
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _all_subparsers(child)


def test_every_cli_flag_has_help_from_its_config_docstring() -> None:
    from s2p_gym.cli import build_parser

    missing = []
    for sub in _all_subparsers(build_parser()):
        for action in sub._actions:
            if not action.option_strings or action.dest == "help":
                continue
            text = action.help or ""
            # Flags made from a config field end with "(default: ...)"; the docstring precedes it.
            if not text or text.startswith("(default"):
                missing.append(f"{sub.prog} {action.option_strings[0]}")
    assert not missing, f"flags without help: {missing}"


def test_field_docstrings_reads_the_string_under_each_field() -> None:
    from s2p_gym.cli import field_docstrings
    from s2p_gym.training.generator import GeneratorTrainConfig

    docs = field_docstrings(GeneratorTrainConfig)
    assert docs["unroll"].startswith("Recurrent steps per chain")
    # Multi-line docstrings are folded into one line.
    assert "\n" not in docs["mapping_lr_multiplier"]
    assert set(docs) == {field.name for field in dataclasses.fields(GeneratorTrainConfig)}
