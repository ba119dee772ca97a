"""The run scaffold shared by every trainer: refuse or resume, crash-safe checkpoints, logs."""

import csv
import json
import os

import pytest

from s2p_gym.training.run import CHECKPOINTS, OLD_LAYOUT_MARKERS, Run, RunConfig


def _write(marker="state.json", payload="{}"):
    def write(folder):
        (folder / "weights.bin").write_bytes(b"w")
        (folder / marker).write_text(payload)

    return write


def test_fresh_run_then_refuses_then_resumes_from_newest(tmp_path):
    run = Run(RunConfig(out=str(tmp_path / "r")), "test", "state.json")
    assert run.checkpoint is None
    run.save_checkpoint(5, _write(payload='{"step": 5}'))
    run.save_checkpoint(10, _write(payload='{"step": 10}'))
    folders = sorted(p.name for p in (tmp_path / "r" / CHECKPOINTS).iterdir())
    assert folders == ["step_000000010"], "older checkpoints are deleted after the new one"
    with pytest.raises(FileExistsError, match="--resume"):
        Run(RunConfig(out=str(tmp_path / "r")), "test", "state.json")
    resumed = Run(RunConfig(out=str(tmp_path / "r"), resume=True), "test", "state.json")
    assert json.loads((resumed.checkpoint / "state.json").read_text()) == {"step": 10}


def test_failed_writer_keeps_previous_checkpoint(tmp_path):
    run = Run(RunConfig(out=str(tmp_path)), "test", "state.json")
    run.save_checkpoint(1, _write(payload='{"step": 1}'))

    def crash(folder):
        (folder / "state.json").write_text('{"step": 2}')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run.save_checkpoint(2, crash)
    assert run.latest_checkpoint().name == "step_000000001"
    assert [p.name for p in (tmp_path / CHECKPOINTS).iterdir()] == ["step_000000001"]


def test_writer_without_marker_is_an_error(tmp_path):
    run = Run(RunConfig(out=str(tmp_path)), "test", "state.json")
    with pytest.raises(RuntimeError, match="state.json"):
        run.save_checkpoint(1, lambda folder: (folder / "other").write_text("x"))
    assert run.latest_checkpoint() is None


def test_dead_staging_folders_are_removed_live_ones_kept(tmp_path):
    root = tmp_path / CHECKPOINTS
    dead = root / ".staging-999999999-step_000000003"
    live = root / f".staging-{os.getpid()}-step_000000004"
    for folder in (dead, live):
        folder.mkdir(parents=True)
    Run(RunConfig(out=str(tmp_path)), "test", "state.json")
    assert not dead.exists() and live.exists()


@pytest.mark.parametrize("old", OLD_LAYOUT_MARKERS)
def test_a_run_folder_of_the_layout_before_0_1_0_is_refused_naming_the_release(tmp_path, old):
    if old.endswith(".json"):
        (tmp_path / old).write_text("{}")
    else:
        (tmp_path / old).mkdir()
    for resume in (False, True):
        with pytest.raises(ValueError, match=f"before 0.1.0 \\(it holds {old}"):
            Run(RunConfig(out=str(tmp_path), resume=resume), "test", "state.json")
    assert sorted(path.name for path in tmp_path.iterdir()) == [old], "nothing written"


def test_steps_log_and_summary(tmp_path):
    run = Run(RunConfig(out=str(tmp_path), device="cpu", threads=1), "test", "state.json")
    seen = []
    for step in run.steps(5, initial=2):
        seen.append(step)
        run.postfix(loss=0.5)
        run.log("log", {"step": step, "loss": 0.5})
    assert seen == [3, 4, 5]
    with open(tmp_path / "log.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert [row["step"] for row in rows] == ["3", "4", "5"]
    summary = run.finish({"loss": 0.5})
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    assert summary["steps"] == 5 and summary["device"] == "cpu" and summary["steps_per_s"] > 0
    compute = summary["compute"]  # what the precision did on this device
    assert compute["precision"] == run.precision in ("fp32", "bf16") and compute["threads"] == 1
    assert compute["autocast"] == ("bfloat16" if run.precision == "bf16" else None)
    assert compute["tf32_matmul"] is compute["tf32_conv"] is False


def test_a_float32_trainer_records_fp32_whatever_the_precision_asked(tmp_path):
    config = RunConfig(out=str(tmp_path), device="cpu", precision="bf16")
    run = Run(config, "test", "state.json", autocasts=False)
    assert run.precision == "fp32" and run.finish({})["compute"]["autocast"] is None


@pytest.mark.parametrize("bad", [{"out": ""}, {"threads": 0}])
def test_run_config_checks_inputs(bad):
    with pytest.raises(ValueError):
        RunConfig(**bad)


def test_steps_without_total_count_the_step_broken_out_of(tmp_path):
    run = Run(RunConfig(out=str(tmp_path), device="cpu"), "test", "state.json")
    for step in run.steps(None, initial=3):
        if step == 7:
            break
    assert run.finish({})["steps"] == 7


def test_max_minutes_stops_after_the_first_step_past_the_deadline(tmp_path, monkeypatch):
    import s2p_gym.training.run as run_module

    clock = iter(range(0, 10_000, 30))  # every call half a minute later
    monkeypatch.setattr(run_module.time, "perf_counter", lambda: float(next(clock)))
    run = Run(RunConfig(out=str(tmp_path), max_minutes=1.0), "test", "state.json")
    finals = [(step, run.final_step) for step in run.steps(100)]
    assert finals[-1][1] and not any(final for _, final in finals[:-1])
    assert finals[-1][0] < 100  # stopped early, on a step the trainer checkpoints
    with pytest.raises(ValueError, match="max_minutes"):
        RunConfig(max_minutes=0)


def test_only_rank_zero_writes_the_logs(tmp_path, monkeypatch):
    from s2p_gym.training import distributed

    monkeypatch.setattr(distributed, "is_main", lambda: False)
    run = Run(RunConfig(out=str(tmp_path), device="cpu"), "test", "state.json")
    for step in run.steps(2):
        run.log("train", {"step": step, "loss": 0.5})
    assert not (tmp_path / "train.csv").exists()


def test_default_run_folders_are_named_after_what_they_train_on():
    from s2p_gym.data.ids import dataset_name
    from s2p_gym.policies.sac import SACConfig
    from s2p_gym.training.dynamics import DynamicsTrainConfig
    from s2p_gym.training.generator import GeneratorTrainConfig

    assert dataset_name("s2p/cheetah-run-mixed-v0") == "cheetah-run-mixed"
    assert dataset_name("runs/d100k/s2p/walker-walk-expert-v1/") == "walker-walk-expert"
    for config in (DynamicsTrainConfig(), GeneratorTrainConfig()):
        filled = config.run.filled(dataset=dataset_name("s2p/walker-walk-expert"))
        assert filled.out.endswith("/walker-walk-expert") and "reacher" not in config.run.out
    assert (
        SACConfig(task="walker-walk").run.filled(task="walker-walk").out == "runs/sac/walker-walk"
    )
