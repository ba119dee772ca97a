import numpy as np
import pytest
import torch

from s2p_gym.checkpoint import load_tensors
from s2p_gym.policies.sac import (
    Actor,
    ReplayBuffer,
    SACConfig,
    export_policy,
    load_actor,
    save_actor,
    snapshot_schedule,
    train,
)


def tiny_config(tmp_path, **overrides) -> SACConfig:
    values = dict(
        task="cartpole-swingup",
        out=str(tmp_path / "sac"),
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
    resumed = train(tiny_config(tmp_path, total_steps=400, resume=True))
    _, saved = load_tensors(out / "checkpoint", "learner")
    assert saved["step"] == 400 and resumed["total_steps"] == 400
    # The card names exactly the snapshots on disk, old schedule and new.
    assert resumed["snapshot_steps"] == [200, 250, 300]
    for step in resumed["snapshot_steps"]:
        assert (out / "policy" / f"snapshot_{step:07d}.safetensors").is_file()
    assert not (out / "checkpoint.tmp").exists() and not (out / "checkpoint.old").exists()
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
