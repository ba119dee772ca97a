import ast
import dataclasses
import inspect
import json
import os
import textwrap
import typing

import numpy as np
import pytest
from PIL import Image

from s2p_gym.cli import COMMANDS, _load, find_command, main
from s2p_gym.io import atomic_path, frame_strip, save_gif, weights_sha256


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


def test_weights_sha256_names_weights_by_their_bytes(tmp_path):
    folder = tmp_path / "model"
    folder.mkdir()
    (folder / "a.safetensors").write_bytes(b"weights")
    (folder / "a.json").write_text("{}")  # a config is not weights
    digest = weights_sha256(folder)
    # A folder of one weights file, that file, and the stem that names it are one model.
    assert weights_sha256(folder / "a") == weights_sha256(folder / "a.safetensors") == digest
    moved = tmp_path / "elsewhere"
    folder.rename(moved)
    assert weights_sha256(moved) == digest
    (moved / "a.safetensors").write_bytes(b"retrained")
    assert weights_sha256(moved) != digest
    with pytest.raises(FileNotFoundError, match="No .safetensors weights"):
        weights_sha256(tmp_path / "missing")


def test_gif_and_strip(tmp_path):
    frames = np.random.default_rng(0).integers(0, 255, (5, 8, 8, 3), dtype=np.uint8)
    path = save_gif(tmp_path / "a.gif", frames, scale=2)
    with Image.open(path) as gif:
        assert gif.n_frames == 5 and gif.size == (16, 16)
        for index, frame in enumerate(frames):  # each frame's own palette: near exact
            gif.seek(index)
            shown = np.asarray(gif.convert("RGB"), np.int16)
            assert np.abs(shown - frame.repeat(2, axis=0).repeat(2, axis=1)).max() <= 8
    assert frame_strip(frames, max_frames=3).shape == (8, 24, 3)
    with pytest.raises(ValueError, match="uint8"):
        save_gif(tmp_path / "b.gif", frames.astype(np.float32))


TINY_DEMO = [
    "--episodes", "2", "--image-size", "16", "--generator-steps", "3",
    "--generator-batch-size", "4", "--keypoint-steps", "20", "--dynamics-steps", "5",
    "--augment-transitions", "8",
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
    assert main(["demo", "--out", str(out), *TINY_DEMO]) == 2
    assert "--force" in capsys.readouterr().err


def test_cli_tasks(capsys):
    assert main(["tasks"]) == 0
    assert "S2P/CheetahJump-v0" in capsys.readouterr().out


def _field_docstrings(config_class: type) -> dict[str, str]:
    """The string literal under each annotated field of a dataclass (or of the dataclass it
    inherits the field from), by field name."""
    docs = {}
    for base in reversed(config_class.__mro__):
        if dataclasses.is_dataclass(base):
            docs |= _own_field_docstrings(base)
    return docs


def _own_field_docstrings(config_class: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(config_class))
    except OSError:  # made by dataclasses.make_dataclass: each field holds a documented config
        hints = typing.get_type_hints(config_class)
        return {
            field.name: hints[field.name].__doc__ or ""
            for field in dataclasses.fields(config_class)
            if dataclasses.is_dataclass(hints[field.name])
        }
    body = ast.parse(source).body[0].body
    docs = {}
    for statement, following in zip(body, body[1:], strict=False):
        is_field = isinstance(statement, ast.AnnAssign)
        value = following.value if isinstance(following, ast.Expr) else None
        if is_field and isinstance(value, ast.Constant) and isinstance(value.value, str):
            docs[statement.target.id] = value.value
    return docs


def _configs_under(config_class: type):
    """``config_class`` and every dataclass nested in its fields, depth first."""
    yield config_class
    hints = typing.get_type_hints(config_class)
    for field in dataclasses.fields(config_class):
        if dataclasses.is_dataclass(hints[field.name]):
            yield from _configs_under(hints[field.name])


@pytest.mark.parametrize("command", COMMANDS, ids=lambda c: " ".join(c.words))
def test_every_command_parses_and_every_flag_has_help(command, capsys) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*command.words, "--help"])
    assert exit_info.value.code == 0
    assert command.help in capsys.readouterr().out
    config_class = _load(command.config)
    for config in _configs_under(config_class):
        docs = _field_docstrings(config)
        missing = [f.name for f in dataclasses.fields(config) if not docs.get(f.name, "").strip()]
        assert not missing, f"{config.__name__} fields without a docstring: {missing}"


def test_help_texts_are_unwrapped_paragraphs(capsys) -> None:
    """Field docstrings wrapped in the source read as one paragraph in ``--help``."""
    with pytest.raises(SystemExit):
        main(["datasets", "build", "--help"])
    assert "mixed, expert (e.g. walker-walk-mixed)" in " ".join(capsys.readouterr().out.split())


def test_command_table_lists_and_rejects(capsys) -> None:
    assert main(["--help"]) == 0
    listing = capsys.readouterr().out
    assert all(" ".join(c.words) in listing for c in COMMANDS)
    assert main(["train"]) == 2
    error = capsys.readouterr().err
    assert "train generator" in error and "datasets build" not in error
    assert main(["no-such-command"]) == 2
    assert find_command(["train", "generator", "--steps", "3"])[1] == ["--steps", "3"]


def test_bad_input_is_one_line_not_a_traceback(capsys, monkeypatch) -> None:
    assert main(["datasets", "build", "walker-walk-mixd"]) == 2
    error = capsys.readouterr().err
    assert error.startswith("s2p-gym datasets build: error:") and "'mixd' is not a kind" in error
    monkeypatch.setenv("S2P_GYM_TRACEBACK", "1")
    with pytest.raises(ValueError, match="mixd"):
        main(["datasets", "build", "walker-walk-mixd"])


def test_typed_flags_optional_choice_and_list() -> None:
    """Real optional and list types reach the config (no stand-in defaults, no comma strings)."""
    import tyro

    from s2p_gym.data.build import BuildConfig

    config = tyro.cli(BuildConfig, args=["walker-walk-mixed", "--policies", "p"])
    assert (config.name, config.policies) == ("walker-walk-mixed", "p")
    assert tyro.cli(BuildConfig, args=[]).policies is None


def test_demo_reruns_over_an_unfinished_demo_but_not_a_finished_one(tmp_path):
    from s2p_gym.demo import REPORT_FILE, DemoConfig, _prepare

    out = tmp_path / "demo"
    for model in ("dynamics", "generator"):
        (out / model / "checkpoints" / "step_000000001").mkdir(parents=True)
    _prepare(DemoConfig(out=str(out)))  # a crashed demo: its half-trained models go
    assert not (out / "dynamics").exists() and not (out / "generator").exists()
    (out / "generator").mkdir()
    _prepare(DemoConfig(out=str(out), generator=str(out / "generator")))  # a given one stays
    assert (out / "generator").exists()
    (out / REPORT_FILE).write_text("{}")
    with pytest.raises(FileExistsError, match="--force"):
        _prepare(DemoConfig(out=str(out)))


def test_the_demo_times_bf16_where_its_imagination_runs_natively(monkeypatch):
    import torch

    from s2p_gym import demo

    monkeypatch.setattr(demo, "bf16_is_fast", lambda device: device.type == "cuda")
    assert demo._fast_precisions(torch.device("cuda", 0)) == ["fp32", "bf16"]
    assert demo._fast_precisions(torch.device("cpu")) == ["fp32"]
