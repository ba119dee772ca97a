"""The state encoder: the second representation the offline learners can train in on pixels."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from s2p_gym.cli import main
from s2p_gym.data.loader import load_offline_data
from s2p_gym.models.latent import LatentModel, LatentModelConfig
from s2p_gym.models.state_encoder import (
    StateEncoder,
    StateEncoderArchitecture,
    StateEncoderConfig,
)
from s2p_gym.training.run import RunConfig
from s2p_gym.training.state_encoder import StateEncoderTrainConfig, held_out_scores, train

DATASET = "s2p/cartpole-swingup-random"
SMALL = {"channels": 8, "hidden": 32}


def small_encoder(state_dim: int = 5, frame_stack: int = 3) -> StateEncoder:
    torch.manual_seed(0)
    config = StateEncoderConfig(
        image_size=16, state_dim=state_dim, frame_stack=frame_stack, **SMALL
    )
    return StateEncoder(config).eval()


def small_run(tmp_path, name: str, steps: int, resume: bool = False) -> StateEncoderTrainConfig:
    run = RunConfig(out=str(tmp_path / name), resume=resume, device="cpu", threads=1)
    return StateEncoderTrainConfig(
        dataset=DATASET, steps=steps, batch_size=8, checkpoint_every=2, holdout_fraction=0.5,
        model=StateEncoderArchitecture(**SMALL), run=run,
    )  # fmt: skip


def test_the_encoder_reads_uint8_stacks_into_standardised_states_and_round_trips(tmp_path):
    encoder = small_encoder()
    states = np.random.default_rng(0).normal(3.0, 2.0, (100, 5))
    states[:, 4] = 7.0  # a component that never moved is centred, not blown up
    encoder.set_statistics(states)
    standard = encoder.targets(torch.from_numpy(states).float())
    assert abs(float(standard[:, :4].std(0, unbiased=False).mean()) - 1.0) < 1e-4
    assert float(standard[:, 4].abs().max()) == 0.0
    stacks = np.random.default_rng(1).integers(0, 256, (2, 9, 16, 16), dtype=np.uint8)
    assert encoder.encode(stacks).shape == (2, 5)
    with pytest.raises(ValueError, match="uint8 frame stacks of shape"):
        encoder.encode(stacks[:, :3])
    with pytest.raises(ValueError, match="uint8"):
        encoder.encode(stacks.astype(np.float32))
    encoder.save(tmp_path / "encoder")
    loaded = StateEncoder.load(tmp_path / "encoder")
    torch.testing.assert_close(loaded.encode(stacks), encoder.encode(stacks), rtol=0, atol=0)
    encoder.save(tmp_path / "half", half=True)  # the size to ship: the rounded model, in float32
    halved = StateEncoder.load(tmp_path / "half")
    assert next(halved.parameters()).dtype == torch.float32
    weight = next(encoder.parameters())
    torch.testing.assert_close(next(halved.parameters()), weight.half().float(), rtol=0, atol=0)
    sizes = [
        (tmp_path / name / "state_encoder.safetensors").stat().st_size
        for name in ("encoder", "half")
    ]
    assert sizes[1] < 0.6 * sizes[0]
    with pytest.raises(ValueError, match="power of two"):
        StateEncoderConfig(image_size=24, state_dim=5)


def test_training_reads_the_state_better_than_at_the_start_and_keeps_its_files(
    tmp_path, tiny_cartpole
):
    out = tmp_path / "encoder"
    small = [f"--{name}={value}" for name, value in SMALL.items()]
    common = ["train", "state-encoder", "--dataset", DATASET, "--out", str(out), *small]
    common += ["--batch-size", "16", "--lr", "1e-3", "--checkpoint-every", "75"]
    common += ["--threads", "1", "--holdout-fraction", "0.5"]
    assert main([*common, "--steps", "1"]) == 0
    early = StateEncoder.load(out)
    assert main([*common, "--steps", "150", "--resume"]) == 0
    log = [line.split(",") for line in (out / "log.csv").read_text().splitlines()]
    header, rows = log[0], log[1:]
    assert [row[0] for row in rows] == ["1", "75", "150"] and "r2_4" in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 150 and summary["latent_dim"] == 5
    assert len(summary["holdout_r2"]) == 5
    assert summary["holdout_mse"] == pytest.approx(float(rows[-1][header.index("holdout_mse")]))
    split = json.loads((out / "split.json").read_text())
    assert split["dataset"] == DATASET and len(split["holdout_episode_starts"]) == 1
    # Two tiny episodes teach nothing that carries to the held-out one; the frames trained on
    # are read far better than at the start.
    data = load_offline_data(DATASET, progress=False)
    trained = np.flatnonzero(~np.isin(data.episode_start, split["holdout_episode_starts"]))
    late = held_out_scores(StateEncoder.load(out), data, trained)["holdout_mse"]
    assert late < 0.8 * held_out_scores(early, data, trained)["holdout_mse"]
    assert StateEncoder.load(out).config.frame_stack == 3
    with pytest.raises(FileExistsError, match="--resume"):  # a finished run is not overwritten
        train(StateEncoderTrainConfig(dataset=DATASET, run=RunConfig(out=str(out))))


def test_an_interrupted_and_resumed_run_is_the_uninterrupted_run(tmp_path, tiny_cartpole):
    train(small_run(tmp_path, "straight", 6))
    train(small_run(tmp_path, "resumed", 3))  # stops between two checkpoints
    train(small_run(tmp_path, "resumed", 6, resume=True))
    straight = StateEncoder.load(tmp_path / "straight").state_dict()
    resumed = StateEncoder.load(tmp_path / "resumed").state_dict()
    for name, weights in straight.items():
        torch.testing.assert_close(resumed[name], weights, rtol=0, atol=0, msg=name)


def test_a_states_only_dataset_is_refused_with_the_pixel_id_to_use(tmp_path, tiny_cartpole_states):
    config = small_run(tmp_path, "states", 2)
    config.dataset = "s2p/cartpole-swingup-random-states"
    with pytest.raises(ValueError, match="without -states"):
        train(config)


def test_features_are_each_frames_stack_encoded_once_and_cached(
    tmp_path, tiny_cartpole, monkeypatch
):
    from s2p_gym.offline import latent_features
    from s2p_gym.offline.latent_features import cached_features, representation_kind

    encoder = small_encoder()
    encoder.save(tmp_path / "encoder")
    assert representation_kind(tmp_path / "encoder") == "state encoder"
    first = cached_features(tmp_path / "encoder", DATASET, tmp_path / "cache")
    data = load_offline_data(DATASET, progress=False)
    assert first.features.shape == (len(data.episode_start), 5)
    # An episode's first frames are encoded from the stack the loader gives them (the first
    # frame repeated): the stack a learner's batch and the evaluation see.
    frames = np.array([0, 1, 2, int(np.unique(data.episode_start)[1])])
    with torch.no_grad():
        expected = encoder.encode(data.stack_frames(frames, 3)).numpy()
    np.testing.assert_allclose(first.features[frames], expected, atol=1e-5)
    monkeypatch.setattr(latent_features, "encode_stacks", lambda *a, **k: 1 / 0)
    again = cached_features(tmp_path / "encoder", DATASET, tmp_path / "cache")
    assert again.folder == first.folder
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="holds no model.*train state-encoder"):
        cached_features(tmp_path / "empty", DATASET, tmp_path / "cache")
    latent = LatentModelConfig(action_dim=1, image_size=16, feature_dim=8, z1_dim=2, z2_dim=4)
    LatentModel(latent).save(tmp_path / "encoder")  # a latent model beside the encoder
    with pytest.raises(ValueError, match="both a latent model and a state encoder"):
        cached_features(tmp_path / "encoder", DATASET, tmp_path / "cache")


def test_both_representations_refuse_frames_they_were_not_trained_on(tiny_cartpole):
    from s2p_gym.offline.latent_features import encode_episodes, encode_stacks

    data = load_offline_data(DATASET, progress=False).resized(32)  # the models read 16 px
    latent = LatentModel(
        LatentModelConfig(action_dim=1, image_size=16, feature_dim=8, z1_dim=2, z2_dim=4)
    )
    with pytest.raises(ValueError, match=r"The state encoder reads 16 px.*data.resized\(16\)"):
        encode_stacks(small_encoder(), data, progress=False)
    with pytest.raises(ValueError, match=r"The latent model reads 16 px.*data.resized\(16\)"):
        encode_episodes(latent, data, progress=False)
    states_only = dataclasses.replace(data, frames_chw=None)
    with pytest.raises(ValueError, match="states only; the state encoder reads pixels"):
        encode_stacks(small_encoder(), states_only, progress=False)
    with pytest.raises(ValueError, match="states only; the latent model reads pixels"):
        encode_episodes(latent, states_only, progress=False)


def test_a_state_encoder_policy_acts_on_the_stacks_the_real_env_gives():
    from s2p_gym.offline.algorithms import BCConfig, make_algorithm
    from s2p_gym.offline.evaluation import evaluate_policy
    from s2p_gym.offline.latent_features import StateEncoderPolicy, acting_policy

    encoder = small_encoder()
    learner = make_algorithm("bc", (5,), 1, BCConfig(hidden=8))
    policy, frame_stack = acting_policy(encoder, learner)
    assert isinstance(policy, StateEncoderPolicy) and frame_stack == 3
    seen = []
    original_act = learner.act
    learner.act = lambda feature: seen.append(feature) or original_act(feature)
    result = evaluate_policy(
        policy, "cartpole-swingup", episodes=1, frame_stack=3, image_size=16, max_episode_steps=3
    )
    assert result["lengths"] == [3] and len(seen) == 3 and seen[0].shape == (5,)
    with pytest.raises(ValueError, match="state encoder gives"):
        StateEncoderPolicy(encoder, make_algorithm("bc", (12,), 1, BCConfig(hidden=8)))


def test_an_experiment_cell_runs_on_a_state_encoders_features(
    tmp_path, tiny_cartpole, monkeypatch, capsys
):
    monkeypatch.setenv("S2P_GYM_FEATURE_CACHE", str(tmp_path / "cache"))
    small_encoder().save(tmp_path / "encoder")
    out = tmp_path / "cell"
    args = ["experiment", DATASET, "--latent-model", str(tmp_path / "encoder"), "--seeds", "1"]
    args += ["--variants", "real", "--out", str(out), "--steps", "4", "--eval-every", "4"]
    args += ["--eval-episodes", "1", "--iql.hidden", "8"]
    assert main(args) == 0
    summary = json.loads((out / "real" / "seed0" / "summary.json").read_text())
    assert summary["obs_shape"] == [5]
    assert summary["metadata"]["representation"] == "state encoder"
    assert "pretrained state encoder" in (out / "results.md").read_text()
    # Another encoder saved in the same folder is another experiment: no seed mixes the two.
    other = small_encoder()
    with torch.no_grad():
        next(other.parameters()).add_(1.0)
    other.save(tmp_path / "encoder")
    assert main([*args, "--seeds", "2", "--resume"]) == 2
    assert "representation.sha256" in capsys.readouterr().err
    # The report needs the record, not the model (a machine that only writes it).
    shutil.rmtree(tmp_path / "encoder")
    (out / "results.md").unlink()
    assert main([*args, "--report-only"]) == 0
    assert "pretrained state encoder" in (out / "results.md").read_text()


def test_a_component_constant_over_the_scored_frames_has_no_r2(tiny_cartpole):
    data = load_offline_data(DATASET, progress=False)
    states = data.states.copy()
    states[:, 4] = 0.25
    data = dataclasses.replace(data, states=states)
    encoder = small_encoder()
    encoder.set_statistics(states)
    scores = held_out_scores(encoder, data, np.arange(40))
    assert np.isnan(scores["holdout_r2"][4]) and not np.isnan(scores["holdout_r2"][:4]).any()
    assert scores["holdout_r2_min"] == pytest.approx(min(scores["holdout_r2"][:4]), abs=1e-4)


def test_periodic_angles_are_predicted_as_sine_and_cosine_and_saved_with_the_model(tmp_path):
    architecture = StateEncoderArchitecture(periodic_angles=True, **SMALL)
    config = StateEncoderConfig.build(architecture, 16, 6, unbounded_angles=(0,))
    assert config.angle_components == (0,) and config.latent_dim == 7
    plain = StateEncoderConfig.build(StateEncoderArchitecture(**SMALL), 16, 6, (0,))
    assert plain.angle_components == () and plain.latent_dim == 6
    encoder = StateEncoder(config).eval()
    states = np.random.default_rng(0).normal(0.0, 3.0, (50, 6))
    encoder.set_statistics(states)
    wound = states.copy()
    wound[:, 0] += 2 * np.pi  # a full turn more: the same frame, the same targets
    targets = encoder.targets(torch.from_numpy(states).float())
    torch.testing.assert_close(targets, encoder.targets(torch.from_numpy(wound).float()))
    torch.testing.assert_close(targets[:, 0], torch.sin(torch.from_numpy(states[:, 0]).float()))
    torch.testing.assert_close(targets[:, 6], torch.cos(torch.from_numpy(states[:, 0]).float()))
    stacks = np.zeros((2, 9, 16, 16), np.uint8)
    assert encoder.encode(stacks).shape == (2, 7)
    encoder.save(tmp_path / "periodic")
    assert StateEncoder.load(tmp_path / "periodic").config == config
    # An encoder saved before the option reads back as one without periodic angles.
    saved = json.loads((tmp_path / "periodic" / "state_encoder.json").read_text())
    for key in ("periodic_angles", "angle_components"):
        del saved["config"][key]
    assert StateEncoderConfig.from_dict(saved["config"]).latent_dim == 6
    with pytest.raises(ValueError, match="distinct places in a state of 6"):
        StateEncoderConfig(image_size=16, state_dim=6, angle_components=(6,))


def test_training_takes_the_periodic_angles_of_the_datasets_task():
    from s2p_gym.training.state_encoder import _unbounded_angles

    periodic = StateEncoderArchitecture(periodic_angles=True)
    reacher = StateEncoderTrainConfig(dataset="s2p/reacher-easy-random-v0", model=periodic)
    assert _unbounded_angles(reacher) == (0,)
    folder = StateEncoderTrainConfig(dataset="runs/d/s2p/cheetah-run-mixed-v1", model=periodic)
    assert _unbounded_angles(folder) == (1,)
    assert _unbounded_angles(dataclasses.replace(reacher, model=StateEncoderArchitecture())) == ()
    with pytest.raises(ValueError, match="s2p dataset id or folder"):
        _unbounded_angles(dataclasses.replace(reacher, dataset="other/thing-v0"))
