"""The dynamics ensemble on a tiny linear system ``s' = A s + B a``, ``r = -||s||``.

Everything is built in memory (no Minari): one small ensemble is trained once per module.
"""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import tyro

from s2p_gym.data.episodes import split_episodes
from s2p_gym.data.loader import OfflineData
from s2p_gym.models.dynamics import (
    UNCERTAINTY_TYPES,
    DynamicsEnsemble,
    DynamicsPrediction,
    EnsembleConfig,
    gaussian_nll,
    penalized_reward,
)
from s2p_gym.training import dynamics as dynamics_training
from s2p_gym.training.dynamics import (
    DynamicsEvaluateConfig,
    DynamicsTrainConfig,
    episode_transitions,
    evaluate,
    evaluate_checkpoint,
    train,
    train_on_data,
)
from s2p_gym.training.run import RunConfig

NS, NA = 4, 2


def linear_data(episodes: int = 12, steps: int = 100, seed: int = 0) -> OfflineData:
    """States-only OfflineData of a stable linear system driven by uniform random actions."""
    rng = np.random.default_rng(seed)
    angle = 0.3
    rotation = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    a_matrix = 0.95 * np.kron(np.eye(2), rotation)
    b_matrix = 0.5 * rng.standard_normal((NS, NA))
    states, actions, rewards, episode_start, obs_index = [], [], [], [], []
    frame = 0
    for _ in range(episodes):
        s = rng.standard_normal(NS)
        episode = [s]
        for t in range(steps):
            a = rng.uniform(-1, 1, NA)
            actions.append(a)
            rewards.append(-np.linalg.norm(s))
            obs_index.append(frame + t)
            s = a_matrix @ s + b_matrix @ a
            episode.append(s)
        states.extend(episode)
        episode_start.extend([frame] * (steps + 1))
        frame += steps + 1
    count = len(actions)
    return OfflineData(
        frames_chw=None,
        states=np.asarray(states, np.float32),
        episode_start=np.asarray(episode_start, np.int64),
        obs_index=np.asarray(obs_index, np.int64),
        actions=np.asarray(actions, np.float32),
        rewards=np.asarray(rewards, np.float32),
        terminals=np.zeros(count, bool),
        timeouts=np.zeros(count, bool),
    )


def small_config(out: Path | None = None, resume: bool = False, **overrides):
    values = dict(
        model=EnsembleConfig(members=5, hidden=64, layers=3),
        batch_size=64,
        lr=3e-3,
        max_steps=600,
        patience=20,
        run=RunConfig(out=str(out or "unused"), resume=resume, device="cpu"),
    )
    values.update(overrides)
    return DynamicsTrainConfig(**values)


@pytest.fixture(scope="module")
def data() -> OfflineData:
    return linear_data()


@pytest.fixture(scope="module")
def split(data):
    train_starts, holdout_starts = split_episodes(data, 0.2, seed=0)
    return episode_transitions(data, train_starts), holdout_starts


@pytest.fixture(scope="module")
def model(data, split) -> DynamicsEnsemble:
    return train_on_data(data, small_config(), transitions=split[0])


def batch(data: OfflineData, rows: np.ndarray):
    frames = data.obs_index[rows]
    return data.states[frames], data.actions[rows], data.states[frames + 1], data.rewards[rows]


def holdout_nll(model: DynamicsEnsemble, data: OfflineData, rows: np.ndarray) -> float:
    s, a, s_next, r = (torch.from_numpy(x) for x in batch(data, rows))
    with torch.no_grad():
        mean, log_std = model(s, a)
        return gaussian_nll(mean, log_std, model.normalise_targets(s, s_next, r)).mean().item()


def test_config_round_trip_and_defaults():
    config = EnsembleConfig(17, 6)
    assert (config.members, config.hidden, config.layers) == (7, 256, 3)
    assert config.layer_decay == (2.5e-5, 5e-5, 7.5e-5, 1e-4)
    assert EnsembleConfig(17, 6, layers=4).layer_decay == (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)
    restored = EnsembleConfig.from_dict(json.loads(json.dumps(config.to_dict())))
    assert restored.to_dict() == config.to_dict() and restored.weight_decay is not None
    with pytest.raises(ValueError, match=r"unknown keys \['extra'\]"):
        EnsembleConfig.from_dict({**config.to_dict(), "extra": 1})
    with pytest.raises(ValueError, match="weight-decay"):
        EnsembleConfig(3, 1, layers=2, weight_decay=(1e-4,) * 4)


def test_training_lowers_the_nll(data, split, model):
    rows = episode_transitions(data, split[1])
    untrained = DynamicsEnsemble(model.config)
    untrained.set_statistics(*batch(data, split[0]))
    before, after = holdout_nll(untrained, data, rows), holdout_nll(model, data, rows)
    assert after < before - 1.0, (before, after)


def test_vectorised_forward_equals_a_loop_over_members(data):
    torch.manual_seed(0)
    model = DynamicsEnsemble(EnsembleConfig(NS, NA, members=3, hidden=16, layers=2))
    model.set_statistics(*batch(data, np.arange(300)))
    s, a = (torch.from_numpy(x) for x in batch(data, np.arange(20))[:2])
    with torch.no_grad():
        mean, log_std = model(s, a)
        x_shared = model.normalise_inputs(s, a)
        per_member_inputs = torch.randn(3, 20, NS + NA)
        mean_each, log_std_each = model.network(per_member_inputs)
    silu, softplus = torch.nn.functional.silu, torch.nn.functional.softplus
    high, low = model.max_logstd[0, 0].detach(), model.min_logstd[0, 0].detach()
    for i in range(3):
        cases = [
            (x_shared, mean[i], log_std[i]),
            (per_member_inputs[i], mean_each[i], log_std_each[i]),
        ]
        for x, expected_mean, expected_log_std in cases:
            with torch.no_grad():
                for layer in range(3):
                    x = x @ model.weights[layer][i] + model.biases[layer][i, 0]
                    if layer < 2:
                        x = silu(x)
            m, raw = x.chunk(2, dim=-1)
            ls = low + softplus(high - softplus(high - raw) - low)
            torch.testing.assert_close(m, expected_mean, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(ls, expected_log_std, rtol=1e-5, atol=1e-6)
    assert mean.shape == log_std.shape == (3, 20, NS + 1)


def test_uncertainty_grows_off_the_data(data, model):
    s, a = batch(data, np.arange(len(data)))[:2]
    rng = np.random.default_rng(1)
    # Far: random directions at 10x the largest state norm of the data.
    directions = rng.standard_normal(s.shape)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    far_s = (directions * 10 * np.linalg.norm(s, axis=1).max()).astype(np.float32)
    near, far = model.predict(s, a, rng), model.predict(far_s, a, rng)
    # Disagreement grows everywhere off the data...
    for kind in ("ens_var", "average"):
        assert np.mean(far.uncertainty[kind] > near.uncertainty[kind].max()) > 0.95, kind
    # ... the aleatoric std only on the whole: how a member's log-std extrapolates is not
    # constrained by the data (measured: the median grew for 7 of 8 training seeds).
    assert np.median(far.uncertainty["max_var"]) > 2 * np.median(near.uncertainty["max_var"])


def test_predict_types_shapes_and_seeding(data, model):
    s, a = batch(data, np.arange(7))[:2]
    first = model.predict(s, a, np.random.default_rng(3), deterministic=False)
    again = model.predict(s, a, np.random.default_rng(3), deterministic=False)
    assert isinstance(first.next_state, np.ndarray) and first.next_state.shape == (7, NS)
    assert first.reward.shape == first.member.shape == (7,)
    assert set(first.uncertainty) == set(UNCERTAINTY_TYPES)
    for field in ("next_state", "reward", "member"):
        np.testing.assert_array_equal(getattr(first, field), getattr(again, field))
    mean = model.predict(s, a, members=first.member)
    assert not np.array_equal(mean.next_state, first.next_state)  # sampling adds noise

    st, at = torch.from_numpy(s), torch.from_numpy(a)
    t1 = model.predict(st, at, torch.Generator().manual_seed(5), deterministic=False)
    t2 = model.predict(st, at, torch.Generator().manual_seed(5), deterministic=False)
    assert torch.is_tensor(t1.next_state) and t1.next_state.device == st.device
    assert torch.equal(t1.next_state, t2.next_state) and torch.equal(t1.member, t2.member)
    # The same member's mean is the same prediction whatever the input type.
    np.testing.assert_allclose(
        model.predict(st, at, members=2).next_state.numpy(),
        model.predict(s, a, members=2).next_state,
    )


def test_predict_rejects_bad_inputs(model):
    s, a = np.zeros((3, NS), np.float32), np.zeros((3, NA), np.float32)
    rng = np.random.default_rng(0)
    for states, actions, message in [
        (s, np.zeros((3, NA + 1), np.float32), "actions of shape"),
        (s, np.zeros((2, NA), np.float32), "actions of shape"),
        (np.zeros((3, NS + 1), np.float32), a, "states of shape"),
        (s[0], a[0], "states of shape"),
        (np.where(np.eye(3, NS, dtype=bool), np.nan, s), a, "NaN or inf"),
        (s, np.full_like(a, np.inf), "NaN or inf"),
    ]:
        with pytest.raises(ValueError, match=message):
            model.predict(states, actions, rng)
    with pytest.raises(ValueError, match="NaN or inf"):
        model.predict(torch.full((3, NS), float("nan")), torch.zeros(3, NA), rng)
    with pytest.raises(ValueError, match="random generator"):
        model.predict(s, a)
    with pytest.raises(ValueError, match="Member indices"):
        model.predict(s, a, members=model.members)
    with pytest.raises(TypeError):
        model.predict(s, torch.zeros(3, NA), rng)


def test_penalized_reward(model):
    s, a = np.ones((5, NS), np.float32), np.ones((5, NA), np.float32)
    prediction = model.predict(s, a, np.random.default_rng(0))
    for kind in UNCERTAINTY_TYPES:
        expected = prediction.reward - 2.0 * prediction.uncertainty[kind]
        np.testing.assert_allclose(penalized_reward(prediction, kind, 2.0), expected)
        np.testing.assert_allclose(prediction.penalized_reward(kind, 2.0), expected)
    u = prediction.uncertainty
    np.testing.assert_allclose(u["average"], 0.5 * (u["max_var"] + u["ens_var"]), rtol=1e-6)
    with pytest.raises(ValueError, match="Unknown uncertainty"):
        penalized_reward(prediction, "variance", 1.0)
    manual = DynamicsPrediction(np.ones(2), np.ones(2), np.zeros(2), {"max_var": np.ones(2)})
    np.testing.assert_allclose(penalized_reward(manual, "max_var", 0.5), 0.5)


def test_save_load_round_trip(tmp_path, data, model):
    model.set_elites([0, 2, 3])
    try:
        model.save(tmp_path)
        loaded = DynamicsEnsemble.load(tmp_path)
    finally:
        model.set_elites(range(model.members))
    assert loaded.elites.tolist() == [0, 2, 3]
    s, a = batch(data, np.arange(50))[:2]
    expected = model.predict(s, a, members=np.arange(50) % model.members)
    got = loaded.predict(s, a, members=np.arange(50) % model.members)
    np.testing.assert_array_equal(got.next_state, expected.next_state)
    np.testing.assert_array_equal(got.uncertainty["ens_var"], expected.uncertainty["ens_var"])
    drawn = loaded.predict(s, a, np.random.default_rng(0)).member
    assert set(drawn.tolist()) <= {0, 2, 3}
    meta = json.loads((tmp_path / "dynamics.json").read_text())
    assert meta["format"] == "s2p-dynamics-v1"
    meta["format"] = "other"
    (tmp_path / "dynamics.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="format"):
        DynamicsEnsemble.load(tmp_path)


def test_beats_the_no_change_baseline(data, split, model):
    results = evaluate(model, data, split[1], horizons=(1, 5))
    for h in ("1", "5"):
        entry = results["horizons"][h]
        assert entry["starts"] == len(split[1]) * (100 - int(h) + 1)
        for name in ("model", "model_ensemble_mean"):
            assert (
                entry[name]["state_rmse_standardised"]
                < 0.5 * entry["no_change"]["state_rmse_standardised"]
            ), (h, name, entry)
            assert entry[name]["reward_mae"] < entry["no_change"]["reward_mae"], (h, name)


def test_train_command_writes_its_outputs(tmp_path, data, monkeypatch):
    monkeypatch.setattr(dynamics_training, "load_offline_data", lambda *args, **kwargs: data)
    out = tmp_path / "run"
    config = small_config(out, dataset="synthetic/linear", max_steps=60, elites=3)
    summary = train(config)
    written = ["dynamics.safetensors", "dynamics.json", "split.json", "log.csv"]
    for name in [*written, "evaluation.json", "summary.json"]:
        assert (out / name).is_file(), name
    assert summary["steps"] == 60 and len(summary["elites"]) == 3
    assert summary["stop_reason"] == "max_steps" and summary["evaluation"].keys() == {"1", "5"}
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(summary))
    split = json.loads((out / "split.json").read_text())
    held_out = np.asarray(split["holdout_episode_starts"])
    assert split["train_transitions"] == len(data) - 100 * len(held_out)
    assert json.loads((out / "evaluation.json").read_text())["held_out"] is True
    with pytest.raises(FileExistsError):
        train(config)

    flags = ["--checkpoint", str(out), "--dataset", "synthetic/linear"]
    flags += ["--json", str(tmp_path / "e.json"), "--device", "auto"]  # the default, as a flag
    results = evaluate_checkpoint(tyro.cli(DynamicsEvaluateConfig, args=flags))
    assert results["held_out"] and results["episodes"] == len(held_out)
    assert results["compute"]["precision"] == "fp32"  # the ensemble runs in float32
    assert json.loads((tmp_path / "e.json").read_text())["horizons"].keys() == {"1", "5"}


def test_a_refused_resume_leaves_the_run_folder_untouched(tmp_path, data, monkeypatch):
    monkeypatch.setattr(dynamics_training, "load_offline_data", lambda *args, **kwargs: data)
    out = tmp_path / "run"
    train(small_config(out, dataset="synthetic/linear", max_steps=20))
    before = {path.name: path.read_bytes() for path in out.iterdir() if path.is_file()}
    other_split = small_config(out, True, dataset="synthetic/linear", evaluation_fraction=0.3)
    with pytest.raises(ValueError, match="resume it with the same dataset"):
        train(other_split)
    assert {path.name: path.read_bytes() for path in out.iterdir() if path.is_file()} == before


def test_configs_parse_with_the_flags_of_the_cli():
    config = tyro.cli(
        DynamicsTrainConfig,
        args=["--members", "3", "--max-steps", "50", "--horizons", "1", "2", "--elites", "2"],
    )
    assert (config.model.members, config.max_steps, config.horizons) == (3, 50, (1, 2))
    assert config.model.hidden == EnsembleConfig().hidden and config.max_epochs is None
    assert config.model.state_dim is None, "set from the data, not a flag"
    deeper = tyro.cli(DynamicsTrainConfig, args=["--layers", "4"]).model
    assert len(deeper.layer_decay) == 5, "the default decay follows --layers"
    evaluate_config = tyro.cli(DynamicsEvaluateConfig, args=["--json", "e.json"])
    assert evaluate_config.json == "e.json" and DynamicsEvaluateConfig().json is None
    for bad in [{"elites": 8}, {"horizons": ()}, {"max_steps": 0}]:
        with pytest.raises(ValueError):
            DynamicsTrainConfig(**bad)


def test_an_interrupted_fit_resumes_exactly(tmp_path, data, monkeypatch):
    """Checkpoints at epoch ends carry the optimiser, best snapshots, counters and RNG: a
    run stopped at a checkpoint and resumed ends where an uninterrupted one does."""
    monkeypatch.setattr(dynamics_training, "load_offline_data", lambda *args, **kwargs: data)
    settings = dict(dataset="synthetic/linear", max_steps=60, checkpoint_every=20)
    whole = train(small_config(tmp_path / "whole", **settings))

    class Interrupted(Exception):
        pass

    save_checkpoint = dynamics_training.Run.save_checkpoint

    def save_then_stop(run, step, write):
        save_checkpoint(run, step, write)
        raise Interrupted

    with monkeypatch.context() as patch:
        patch.setattr(dynamics_training.Run, "save_checkpoint", save_then_stop)
        with pytest.raises(Interrupted):
            train(small_config(tmp_path / "parts", **settings))
    (checkpoint,) = (tmp_path / "parts" / "checkpoints").iterdir()
    assert 20 <= int(checkpoint.name.split("_")[1]) < 60, "the first epoch end past step 20"
    resumed = train(small_config(tmp_path / "parts", resume=True, **settings))
    assert resumed["steps"] == whole["steps"] == 60
    for key in ("holdout_mse", "holdout_nll", "elites", "evaluation"):
        assert resumed[key] == whole[key], key
    a = DynamicsEnsemble.load(tmp_path / "whole").state_dict()
    b = DynamicsEnsemble.load(tmp_path / "parts").state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=key)
    whole_log = (tmp_path / "whole" / "log.csv").read_text().splitlines()
    parts_log = (tmp_path / "parts" / "log.csv").read_text().splitlines()
    assert len(parts_log) == len(whole_log)


def test_under_torchrun_another_rank_than_0_writes_nothing(tmp_path, monkeypatch):
    from s2p_gym.training import distributed

    for name in ("RANK", "LOCAL_RANK"):
        monkeypatch.setenv(name, "1")
    for name in ("WORLD_SIZE", "LOCAL_WORLD_SIZE"):
        monkeypatch.setenv(name, "2")
    monkeypatch.setattr(distributed, "init", lambda device: device)  # no process group
    data = linear_data(episodes=6, steps=30)
    monkeypatch.setattr(dynamics_training, "load_offline_data", lambda *args, **kwargs: data)
    out = tmp_path / "rank1"
    summary = train(small_config(out, dataset="synthetic/linear", max_steps=20, checkpoint_every=5))
    assert summary["steps"] == 20
    assert sorted(path.name for path in out.iterdir()) == []  # split, model, logs: rank 0's
