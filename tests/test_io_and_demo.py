import json
import os

import numpy as np
import pytest
from PIL import Image

from s2p_gym.cli import main
from s2p_gym.demo import DemoConfig, run_demo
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


def test_demo_writes_report_and_pictures(tmp_path):
    report = run_demo(DemoConfig(out=str(tmp_path), steps=5, task="cartpole-swingup"))
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["env_id"] == "S2P/CartpoleSwingup-v0" == report["env_id"]
    assert saved["real_steps_per_s"] > 0
    with Image.open(tmp_path / "rollout.gif") as gif:
        assert gif.n_frames == 6
    assert (tmp_path / "strip.png").stat().st_size > 0


def test_cli_tasks_and_demo(tmp_path, capsys):
    assert main(["tasks"]) == 0
    assert "S2P/CheetahJump-v0" in capsys.readouterr().out
    assert main(["demo", "--out", str(tmp_path), "--steps", "3", "--task", "reacher-easy"]) == 0
    assert (tmp_path / "report.json").exists()
