import json
import shutil

import numpy as np
import pytest
import torch
import tyro

from s2p_gym.checkpoint import load_tensors
from s2p_gym.models.actor_critic import Actor, load_actor, save_actor
from s2p_gym.policies.sac import (
    ReplayBuffer,
    SACConfig,
    export_policy,
    snapshot_schedule,
    train,
)
from s2p_gym.training.run import RunConfig


def tiny_config(tmp_path, resume=False, **overrides) -> SACConfig:
    values = dict(
        task="cartpole-swingup",
        run=RunConfig(out=str(tmp_path / "sac"), resume=resume, device="cpu", threads=1),
        total_steps=300,
        learning_starts=200,
        batch_size=32,
        hidden_size=32,
        snapshots=2,
        checkpoint_every=250,
        eval_every=250,
        eval_episodes=1,
    )
    values.update(overrides)
    return SACConfig(**values)


def test_train_writes_policies_and_resumes(tmp_path):
    summary = train(tiny_config(tmp_path))
    out = tmp_path / "sac"
    assert summary["snapshot_steps"] == [200, 250]
    for stem in ("expert", "snapshot_0000200", "snapshot_0000250"):
        assert (out / "policy" / f"{stem}.safetensors").is_file()
    assert (out / "policy" / "card.json").is_file()
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny_config(tmp_path))
    # A continuation killed after the 300 checkpoint had taken a snapshot at 350.
    for suffix in (".safetensors", ".json"):
        shutil.copy(
            out / "policy" / f"snapshot_0000250{suffix}",
            out / "policy" / f"snapshot_0000350{suffix}",
        )
    resumed = train(tiny_config(tmp_path, total_steps=400, resume=True))
    assert [path.name for path in (out / "checkpoints").iterdir()] == ["step_000000400"]
    _, saved = load_tensors(out / "checkpoints" / "step_000000400", "learner")
    assert saved["step"] == 400 and resumed["total_steps"] == 400
    assert json.loads((out / "summary.json").read_text()) == resumed
    assert resumed["steps"] == 400 and resumed["device"] == "cpu"
    # The card names exactly the snapshots on disk, old schedule and new, none of the cut
    # continuation's.
    assert resumed["snapshot_steps"] == [200, 250, 300]
    assert not (out / "policy" / "snapshot_0000350.json").exists()
    for step in resumed["snapshot_steps"]:
        assert (out / "policy" / f"snapshot_{step:07d}.safetensors").is_file()
    rows = (out / "eval.csv").read_text().splitlines()
    assert [row.split(",")[0] for row in rows[1:]] == ["250", "300", "400"]

    shipped = export_policy(out, tmp_path / "shipped" / "cartpole-swingup")
    original, _ = load_actor(out / "policy" / "expert")
    half, _ = load_actor(shipped / "expert")
    state = np.linspace(-1, 1, 5).astype(np.float32)
    np.testing.assert_allclose(half.act(state, True), original.act(state, True), atol=1e-2)
    assert (shipped / "card.json").read_text() == (out / "policy" / "card.json").read_text()
    with pytest.raises(FileExistsError, match="--force"):
        export_policy(out, shipped)
    (shipped / "snapshot_0000001.safetensors").write_bytes(b"of an older run")
    export_policy(out, shipped, overwrite=True)  # replaced whole: nothing of the old export
    assert sorted(p.name for p in shipped.iterdir()) == sorted(
        p.name for p in (out / "policy").iterdir()
    )
    assert [p.name for p in shipped.parent.iterdir()] == ["cartpole-swingup"]


def test_actor_round_trip_and_bounds(tmp_path):
    torch.manual_seed(0)
    actor = Actor(5, 2, 16)
    save_actor(actor, tmp_path / "actor")
    loaded, config = load_actor(tmp_path / "actor")
    state = np.linspace(-1, 1, 5).astype(np.float32)
    np.testing.assert_array_equal(actor.act(state, True), loaded.act(state, True))
    actions, log_prob = actor.sample(torch.randn(64, 5))
    assert actions.abs().max() <= 1 and torch.isfinite(log_prob).all()
    assert config == {"state_dim": 5, "action_dim": 2, "hidden_size": 16}


def test_replay_buffer_save_load(tmp_path):
    buffer = ReplayBuffer(10, 3, 1)
    for i in range(4):
        buffer.add(np.full(3, i), [0.5], float(i), np.full(3, i + 1), 0.0)
    buffer.save(tmp_path / "replay.npz")
    restored = ReplayBuffer(10, 3, 1)
    restored.load(tmp_path / "replay.npz")
    assert restored.size == 4 and restored.position == 4
    np.testing.assert_array_equal(restored.next_state[:4], buffer.next_state[:4])


def test_snapshot_schedule_is_even():
    config = SACConfig(total_steps=10_000, learning_starts=1000, snapshots=3)
    assert snapshot_schedule(config) == [1000, 4000, 7000]
    # A run stopped at 8k of a 13k schedule: that schedule's snapshots up to where it stopped.
    stopped = SACConfig(
        total_steps=8_000, learning_starts=1000, snapshots=3, snapshot_schedule_steps=13_000
    )
    assert snapshot_schedule(stopped) == [1000, 5000]
    with pytest.raises(ValueError, match="snapshot_schedule_steps"):
        SACConfig(total_steps=8_000, learning_starts=1000, snapshot_schedule_steps=500)


def test_config_parses_with_the_flags_of_the_cli():
    config = tyro.cli(
        SACConfig,
        args=["--task", "walker-walk", "--total-steps", "20000", "--out", "o", "--resume"],
    )
    assert (config.task, config.total_steps) == ("walker-walk", 20_000)
    assert (config.run.out, config.run.resume, config.run.threads) == ("o", True, 1)
    default = SACConfig().run
    assert default.out == "runs/sac/{task}"  # named after the task the run trains
    assert default.filled(task="walker-walk").out == "runs/sac/walker-walk"
    for bad, message in [
        ({"total_steps": 100, "learning_starts": 100}, "learning_starts"),
        ({"batch_size": 0}, "batch_size"),
        ({"run": RunConfig(device="cuda")}, "--device cpu"),
    ]:
        with pytest.raises(ValueError, match=message):
            SACConfig(**bad)


def test_the_multi_tensor_updates_are_the_per_parameter_arithmetic_and_survive_a_resume():
    from s2p_gym.checkpoint import optimizer_from_tensors, optimizer_to_tensors
    from s2p_gym.models.actor_critic import TwinCritic, adam, polyak_update

    torch.manual_seed(0)
    nets = [TwinCritic(3, 1, 8) for _ in range(2)]
    nets[1].load_state_dict(nets[0].state_dict())
    optimizers = [adam(nets[0].parameters(), 1e-2), torch.optim.Adam(nets[1].parameters(), 1e-2)]
    targets = [TwinCritic(3, 1, 8) for _ in range(2)]
    targets[1].load_state_dict(targets[0].state_dict())
    for _ in range(3):
        state, action = torch.randn(4, 3), torch.randn(4, 1)
        for net, optimizer in zip(nets, optimizers, strict=True):
            optimizer.zero_grad()
            sum(q.sum() for q in net(state, action)).backward()
            optimizer.step()
        polyak_update(targets[0], nets[0], 0.1)
        with torch.no_grad():
            for kept, param in zip(targets[1].parameters(), nets[1].parameters(), strict=True):
                kept.lerp_(param, 0.1)
    for ours, loop in zip([nets[0], targets[0]], [nets[1], targets[1]], strict=True):
        for a, b in zip(ours.parameters(), loop.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    # A checkpoint of the per-parameter loop resumes on the multi-tensor path.
    tensors, meta = optimizer_to_tensors(optimizers[1], "opt")
    assert meta["param_groups"][0]["foreach"] is None
    optimizer_from_tensors(optimizers[0], "opt", tensors, meta)
    assert optimizers[0].param_groups[0]["foreach"] is True
    torch.testing.assert_close(
        optimizers[0].state_dict()["state"][0]["exp_avg"],
        optimizers[1].state_dict()["state"][0]["exp_avg"],
    )


def test_a_run_out_of_time_stops_between_episodes_and_resumes_bit_for_bit(tmp_path):
    straight = tiny_config(tmp_path / "straight", checkpoint_every=1000)
    train(straight)
    cut = tiny_config(tmp_path / "cut", checkpoint_every=1000)
    cut.run.max_minutes = 1e-9  # out of time at once: the first episode end is the stop
    stopped = train(cut)
    episode = 125  # cartpole-swingup: 1000 physics steps at action repeat 8
    assert stopped["stopped"] and stopped["steps"] == episode
    assert not (tmp_path / "cut" / "sac" / "policy" / "expert.json").exists()
    train(tiny_config(tmp_path / "cut", checkpoint_every=1000, resume=True))
    for name in ("expert", "snapshot_0000200", "snapshot_0000250"):
        ours, _ = load_actor(tmp_path / "cut" / "sac" / "policy" / name)
        reference, _ = load_actor(tmp_path / "straight" / "sac" / "policy" / name)
        for a, b in zip(ours.parameters(), reference.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
