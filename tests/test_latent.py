"""The SLAC-style latent model of the offline-RL protocol and its pretraining run."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from s2p_gym.cli import main
from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.data.loader import load_offline_data
from s2p_gym.models.latent import LatentArchitecture, LatentModel, LatentModelConfig, conv_plan
from s2p_gym.training.latent import LatentTrainConfig, SequenceSampler, train
from s2p_gym.training.run import RunConfig

DATASET = "s2p/cartpole-swingup-random"
SMALL = {"feature_dim": 16, "z1_dim": 4, "z2_dim": 8, "hidden": 16}


def small_model(image_size: int = 16, action_dim: int = 2) -> LatentModel:
    torch.manual_seed(0)
    config = LatentModelConfig(action_dim=action_dim, image_size=image_size, **SMALL)
    return LatentModel(config).eval()


def test_conv_plan_is_the_papers_at_128_px_and_one_conv_shorter_at_64():
    assert [kernel for kernel, _, _ in conv_plan(128)] == [5, 3, 3, 3, 3, 4]
    assert [kernel for kernel, _, _ in conv_plan(64)] == [5, 3, 3, 3, 4]
    with pytest.raises(ValueError, match="power of two"):
        conv_plan(84)
    assert LatentModelConfig(action_dim=6).latent_dim == 288  # the paper's latent


def test_the_decoder_mirrors_the_encoder_and_the_elbo_has_both_terms():
    model = small_model(32)
    images = torch.rand(3, 4, 3, 32, 32) * 2 - 1
    actions = torch.randn(3, 3, 2)
    assert model.encode(images).shape == (3, 4, 16)
    result = model.elbo(images, actions)
    assert result["images"].shape == images.shape
    assert result["kl"] > 0 and result["reconstruction"] > 0
    assert result["loss"].item() == pytest.approx((result["kl"] + result["reconstruction"]).item())
    with pytest.raises(ValueError, match="one between each pair"):
        model.elbo(images, torch.randn(3, 4, 2))


def test_the_elbo_under_bfloat16_autocast_is_float32_and_near_the_float32_one():
    model = small_model(32)
    images, actions = torch.rand(3, 4, 3, 32, 32) * 2 - 1, torch.randn(3, 3, 2)
    torch.manual_seed(1)
    exact = model.elbo(images, actions)["loss"]
    torch.manual_seed(1)
    with torch.autocast("cpu", torch.bfloat16):
        mixed = model.elbo(images, actions)
    assert mixed["loss"].dtype == mixed["kl"].dtype == torch.float32
    assert mixed["loss"].item() == pytest.approx(exact.item(), rel=0.02)


def test_filtering_step_by_step_gives_the_sequences_features(tmp_path):
    model = small_model()
    images, actions = torch.rand(2, 5, 3, 16, 16) * 2 - 1, torch.randn(2, 4, 2)
    with torch.no_grad():
        sequence = model.filter(images, actions)
        latent = None
        for t in range(5):
            latent = model.filter_step(images[:, t], latent, None if t == 0 else actions[:, t - 1])
            torch.testing.assert_close(latent, sequence[:, t])
    model.save(tmp_path)
    with torch.no_grad():
        torch.testing.assert_close(LatentModel.load(tmp_path).filter(images, actions), sequence)


def test_training_lowers_the_held_out_loss_and_resumes(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    build_dataset(BuildConfig(name="cartpole-swingup-random", steps=375, image_size=16))
    data = load_offline_data(DATASET, progress=False)
    sampler = SequenceSampler(data, np.unique(data.episode_start), 4)
    images, actions = sampler.windows(sampler.ends[:2])
    # Window frames and actions line up with the dataset's transitions.
    first = sampler.ends[0] - 3
    np.testing.assert_array_equal(actions[0, 0].numpy(), data.actions[first])
    assert images.shape == (2, 4, 3, 16, 16) and images.min() >= -1

    out = tmp_path / "latent"
    small = [f"--{name.replace('_', '-')}={value}" for name, value in SMALL.items()]
    common = ["train", "latent", "--dataset", DATASET, "--out", str(out), "--batch-size", "4"]
    common += ["--sequence-length", "4", "--lr", "1e-3", "--checkpoint-every", "15", *small]
    common += ["--threads", "1", "--holdout-fraction", "0.34"]
    assert main([*common, "--steps", "15"]) == 0
    assert main([*common, "--steps", "30", "--resume", "--precision", "bf16"]) == 0
    log = [line.split(",") for line in (out / "log.csv").read_text().splitlines()]
    header, rows = log[0], log[1:]
    assert [row[0] for row in rows] == ["15", "30"]
    loss = header.index("holdout_neg_elbo_per_frame")
    assert float(rows[1][loss]) < float(rows[0][loss])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 30 and summary["latent_dim"] == 12
    assert (out / "samples" / "step_0000030.png").is_file()
    assert LatentModel.load(out).config.image_size == 16
    with pytest.raises(FileExistsError, match="--resume"):  # a finished run is not overwritten
        train(LatentTrainConfig(dataset=DATASET, run=RunConfig(out=str(out))))


def test_an_interrupted_and_resumed_run_is_the_uninterrupted_run(tmp_path, monkeypatch):
    """The checkpoints carry the batch and posterior-sample streams, and scoring the held-out
    sequences at each checkpoint leaves them untouched."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    build_dataset(BuildConfig(name="cartpole-swingup-random", steps=375, image_size=16))

    def config(out: str, steps: int, resume: bool = False) -> LatentTrainConfig:
        run = RunConfig(out=out, resume=resume, device="cpu", threads=1, precision="fp32")
        return LatentTrainConfig(
            dataset=DATASET, steps=steps, batch_size=2, sequence_length=3, checkpoint_every=2,
            holdout_fraction=0.34, model=LatentArchitecture(**SMALL), run=run,
        )  # fmt: skip

    train(config(str(tmp_path / "straight"), 6))
    train(config(str(tmp_path / "resumed"), 3))  # stops between two checkpoints' scorings
    train(config(str(tmp_path / "resumed"), 6, resume=True))
    straight = LatentModel.load(tmp_path / "straight").state_dict()
    resumed = LatentModel.load(tmp_path / "resumed").state_dict()
    for name, weights in straight.items():
        torch.testing.assert_close(resumed[name], weights, rtol=0, atol=0, msg=name)


def test_features_are_encoded_once_per_model_and_build_and_match_online_filtering(
    tmp_path, tiny_cartpole, monkeypatch
):
    from s2p_gym.offline import latent_features
    from s2p_gym.offline.latent_features import cached_features

    model = small_model(16, action_dim=1)
    model.save(tmp_path / "latent")
    cache = tmp_path / "cache"
    first = cached_features(tmp_path / "latent", DATASET, cache)
    data = load_offline_data(DATASET, progress=False)
    assert first.features.shape == (len(data.episode_start), 12)
    # A frame's cached feature is what filtering its episode online gives (the evaluation
    # encodes the real env's frames one by one with filter_step).
    start = int(np.unique(data.episode_start)[1])
    latent = None
    with torch.no_grad():
        for t in range(4):
            frame = torch.from_numpy(data.frames_chw[start + t][None]).float() / 127.5 - 1
            # The action taken in frame start + t - 1 (transitions are numbered apart from
            # frames: an episode has one frame more than transitions).
            taken = int(np.searchsorted(data.obs_index, start + t - 1))
            action = None if t == 0 else torch.from_numpy(data.actions[taken][None])
            latent = model.filter_step(frame, latent, action)
            np.testing.assert_allclose(latent[0].numpy(), first.features[start + t], atol=1e-5)
    obs, next_obs = first.transitions(data)
    np.testing.assert_array_equal(next_obs[0], first.features[1])
    # Reused, not recomputed ...
    monkeypatch.setattr(latent_features, "encode_episodes", lambda *a, **k: 1 / 0)
    again = cached_features(tmp_path / "latent", DATASET, cache)
    assert again.folder == first.folder
    np.testing.assert_array_equal(again.features, first.features)
    # A dataset named by its folder (a real100k build kept outside the Minari root) is the
    # same build, so the same entry.
    folder = tmp_path / "minari" / f"{DATASET}-v0"
    assert cached_features(tmp_path / "latent", str(folder), cache).folder == first.folder
    # ... but another model is another cache entry.
    other = small_model(16, action_dim=1)
    with torch.no_grad():
        next(other.parameters()).add_(1.0)
    other.save(tmp_path / "other")
    with pytest.raises(ZeroDivisionError):
        cached_features(tmp_path / "other", DATASET, cache)


def test_a_latent_policy_filters_the_real_envs_frames_as_the_data_was_encoded():
    from s2p_gym.offline.algorithms import BCConfig, make_algorithm
    from s2p_gym.offline.evaluation import evaluate_policy
    from s2p_gym.offline.latent_features import LatentPolicy

    model = small_model(16, action_dim=1)
    learner = make_algorithm("bc", (12,), 1, BCConfig(hidden=8))
    policy = LatentPolicy(model, learner)
    seen = []
    original = policy.latent
    policy.latent = lambda frame: seen.append(frame) or original(frame)
    taken = []
    original_act = learner.act
    learner.act = lambda latent: taken.append(original_act(latent)) or taken[-1]
    result = evaluate_policy(
        policy, "cartpole-swingup", episodes=2, frame_stack=1, image_size=16, max_episode_steps=4
    )
    assert result["lengths"] == [4, 4] and len(seen) == 8
    # The online latents of the second episode are the filter over its frames and actions.
    images = torch.from_numpy(np.stack(seen[4:]))[None].float() / 127.5 - 1
    actions = torch.from_numpy(np.stack(taken[4:7]).astype(np.float32))[None]
    with torch.no_grad():
        expected = model.filter(images, actions)[0, -1]
    np.testing.assert_allclose(policy._latent[0].numpy(), expected.numpy(), atol=1e-5)
    with pytest.raises(ValueError, match="latent model gives"):
        LatentPolicy(model, make_algorithm("bc", (5,), 1, BCConfig(hidden=8)))


def test_a_latent_learner_trains_on_cached_features_mixed_and_evaluates_in_the_real_env(
    tmp_path, tiny_cartpole
):
    from s2p_gym.data.mixing import MixedSampler
    from s2p_gym.offline.algorithms import IQLConfig
    from s2p_gym.offline.latent_features import LatentData, cached_features
    from s2p_gym.offline.train import OfflineTrainConfig, latent_evaluator
    from s2p_gym.offline.train import train as train_learner

    model = small_model(16, action_dim=1)
    model.save(tmp_path / "latent")
    data = load_offline_data(DATASET, progress=False)
    latent = LatentData(data, cached_features(tmp_path / "latent", DATASET, tmp_path / "cache"))
    batch = latent.sample(5, np.random.default_rng(0))
    assert batch["latent"].shape == (5, 12) and "pixels" not in batch
    imagined = dataclasses.replace(data, synthetic=np.ones(len(data), bool))
    mixed = MixedSampler(latent, LatentData(imagined, latent.features), real_fraction=0.5)
    assert mixed.sample(6, np.random.default_rng(0))["next_latent"].shape == (6, 12)
    config = OfflineTrainConfig(
        steps=6, batch_size=8, eval_every=6, eval_episodes=1, log_every=3, iql=IQLConfig(hidden=8)
    )
    run = RunConfig(out=str(tmp_path / "iql"), threads=1)
    with pytest.raises(ValueError, match="latent_evaluator"):
        train_learner(config, mixed, run, "cartpole-swingup")
    summary = train_learner(
        config,
        mixed,
        RunConfig(out=str(tmp_path / "iql-latent"), threads=1),
        "cartpole-swingup",
        evaluator=latent_evaluator(config, "cartpole-swingup", 0, model),
    )
    assert summary["steps"] == 6 and summary["obs_shape"] == [12]
    assert np.isfinite(summary["final_return_mean"])
    with pytest.raises(ValueError, match="encode this"):
        LatentData(data, np.zeros((3, 12), np.float32))


def test_an_experiment_cell_runs_in_a_latent_models_space(tmp_path, tiny_cartpole, monkeypatch):
    monkeypatch.setenv("S2P_GYM_FEATURE_CACHE", str(tmp_path / "cache"))
    small_model(16, action_dim=1).save(tmp_path / "latent")
    out = tmp_path / "cell"
    args = ["experiment", DATASET, "--latent-model", str(tmp_path / "latent"), "--seeds", "1"]
    args += ["--variants", "real", "real100k", "--real100k-dataset", DATASET, "--out", str(out)]
    args += ["--steps", "4", "--eval-every", "4", "--eval-episodes", "1", "--iql.hidden", "8"]
    assert main(args) == 0
    results = json.loads((out / "results.json").read_text())
    assert set(results["variants"]) == {"real", "real100k"}
    summary = json.loads((out / "real" / "seed0" / "summary.json").read_text())
    assert summary["obs_shape"] == [12] and summary["metadata"]["latent_model"]
    markdown = (out / "results.md").read_text()
    assert "latent space of the pretrained model" in markdown and "hidden 8" in markdown
    assert "feature_dim" not in markdown  # the pixel encoder's settings are not this run's
    # Encoded once: one cache entry for the dataset, shared by both variants.
    assert len(list((tmp_path / "cache").glob("*/*/features.json"))) == 1
