import copy
import dataclasses
import importlib.metadata
import json
import warnings

import numpy as np
import pytest
import torch

from s2p_gym.data.build import BuildConfig, build_dataset
from s2p_gym.data.episodes import pair_targets, split_episodes
from s2p_gym.data.loader import load_offline_data
from s2p_gym.evaluation.generator_quality import (
    EvaluateGeneratorConfig,
    evaluate_generator,
    local_lpips,
    mean_by_step,
    running_mean,
)
from s2p_gym.models.backbones import file_sha256
from s2p_gym.models.generator import GeneratorArchitecture, S2PGenerator
from s2p_gym.models.images import to_model_images
from s2p_gym.training.generator import (
    BODY_MAPS,
    GeneratorTrainConfig,
    GeneratorTrainer,
    build_trainer,
    chain_batch,
    chain_indices,
    holdout_curve_series,
    run_checkpoint,
    run_start_step,
    train,
    unrolled_frames,
)
from s2p_gym.training.run import RunConfig

DATASET = "s2p/cartpole-swingup-random"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A 3-episode cartpole dataset at 32 px, shared by the tests of this module."""
    root = tmp_path_factory.mktemp("minari")
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        build_dataset(BuildConfig(name="cartpole-swingup-random", steps=375, image_size=32))
        yield load_offline_data(DATASET, progress=False), root


def config_of(**values) -> GeneratorTrainConfig:
    """A training config from flat arguments, as the command line's flags name them."""
    names = {
        kind: {f.name for f in dataclasses.fields(kind)}
        for kind in (GeneratorArchitecture, RunConfig)
    }
    model = {k: v for k, v in values.items() if k in names[GeneratorArchitecture]}
    run = {k: v for k, v in values.items() if k in names[RunConfig]}
    rest = {k: v for k, v in values.items() if k not in model and k not in run}
    return GeneratorTrainConfig(model=GeneratorArchitecture(**model), run=RunConfig(**run), **rest)


def tiny(out, **overrides) -> GeneratorTrainConfig:
    values = dict(
        dataset=DATASET,
        out=str(out),
        steps=40,
        batch_size=4,
        unroll=2,
        w_dim=16,
        base_channels=8,
        max_channels=16,
        mat_hidden=8,
        checkpoint_every=20,
        sample_every=40,
        holdout_fraction=0.34,
        threads=1,
        # The paper's losses: the tests below were written for its adversarial recipe.
        l1_weight=10.0,
        l2_weight=0.0,
        adversarial_weight=1.0,
        keypoint_steps=200,
    )
    values.update(overrides)
    return config_of(**values)


def trainer_meta(run) -> dict:
    """The trainer.json of a run folder's newest checkpoint."""
    return json.loads((run_checkpoint(run) / "trainer.json").read_text())


def training_l1(generator: S2PGenerator, data, targets) -> float:
    with torch.inference_mode():
        state = torch.from_numpy(data.states[targets])
        fake = generator(state, to_model_images(data.frames[targets - 1]))
        return (fake - to_model_images(data.frames[targets])).abs().mean().item()


def test_mean_by_step_counts_only_the_episodes_that_long():
    means, episodes = mean_by_step([np.array([1.0, 2.0, 3.0]), np.array([3.0])])
    np.testing.assert_allclose(means, [2.0, 2.0, 3.0])
    np.testing.assert_array_equal(episodes, [2, 1, 1])
    with pytest.raises(ValueError, match="at least one episode"):
        mean_by_step([])


def test_running_mean_is_centred_and_shortens_at_the_ends():
    np.testing.assert_allclose(running_mean(np.array([0.0, 3.0, 6.0, 9.0]), 3), [1.5, 3, 6, 7.5])
    np.testing.assert_allclose(running_mean(np.arange(5.0), 1), np.arange(5.0))
    impulse = np.zeros(9)
    impulse[4] = 5.0
    np.testing.assert_allclose(running_mean(impulse, 5)[2:7], 1.0)  # odd: centred exactly
    with pytest.raises(ValueError, match="window"):
        running_mean(impulse, 0)


def test_split_holds_out_whole_episodes(dataset):
    data, _ = dataset
    train_starts, holdout = split_episodes(data, 0.34, seed=0)
    assert len(holdout) == 1 and len(train_starts) == 2
    targets = pair_targets(data, holdout)
    assert len(targets) == 125  # every frame of the episode but its first
    assert set(data.episode_start[targets]) == set(holdout)


def test_training_lowers_l1_and_resumes(dataset, tmp_path, monkeypatch):
    data, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    summary = train(tiny(out, steps=1, adversarial_weight=0.0))
    train_starts, _ = split_episodes(data, 0.34, seed=0)
    targets = pair_targets(data, train_starts)[::10]
    before = training_l1(S2PGenerator.load(out), data, targets)
    with pytest.raises(FileExistsError, match="--resume"):
        train(tiny(out))
    summary = train(tiny(out, steps=60, adversarial_weight=0.0, resume=True))
    after = training_l1(S2PGenerator.load(out), data, targets)
    assert summary["steps"] == 60 and after < before
    assert json.loads((out / "summary.json").read_text()) == summary
    assert {"steps", "images_per_s", "device", "losses", "precision"} <= set(summary)
    # One checkpoint, the newest, in checkpoints/; the drop-in model at the top of the run.
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["step_000000060"]
    assert trainer_meta(out)["step"] == 60
    assert not (out / "trainer.json").exists()
    assert (out / "samples" / "step_0000060.png").is_file()
    log = (out / "log.csv").read_text().splitlines()
    assert log[0].startswith("step,images_per_s,lr,l1,l2,holdout_psnr_h25,copy_prev_psnr_h25")
    assert len(log) == 1 + 4  # checkpoints at 1, then 20, 40, 60 after the resume
    assert (out / "curve.png").is_file()
    series = holdout_curve_series(out / "log.csv", 25, "run", step_offset=100)
    assert series.x == [101, 120, 140, 160] and len(series.y) == 4
    assert series.reference == float(log[-1].split(",")[-1])  # copy-prev, the last column


def test_chains_never_cross_an_episode_start(dataset):
    data, _ = dataset
    ends = pair_targets(data, np.unique(data.episode_start), predecessors=6)
    chains = chain_indices(ends, 6)
    assert chains.shape == (len(ends), 7)
    # Each chain lies inside one episode: every frame shares the end's episode start.
    assert (data.episode_start[chains] == data.episode_start[ends][:, None]).all()
    assert len(ends) == 3 * (126 - 6)  # 126-frame episodes lose their first 6 frames
    with pytest.raises(ValueError, match="predecessors"):
        pair_targets(data, np.unique(data.episode_start), predecessors=0)


def test_train_step_scores_each_generated_frame_against_its_own_target(dataset):
    from s2p_gym.models.generator import GeneratorConfig

    data, _ = dataset
    torch.manual_seed(0)
    generator = S2PGenerator(
        GeneratorConfig(
            state_dim=5, image_size=32, w_dim=16, base_channels=8, max_channels=16, mat_hidden=8
        )
    )
    chains = chain_indices(np.array([10, 50, 200]), 4)
    state, real, first, _ = chain_batch(data, chains, torch.device("cpu"))
    # Chain-major: row k * 4 + j is step j of chain k, the frame chains[k, j + 1].
    np.testing.assert_array_equal(state[4 * 2 + 1].numpy(), data.states[chains[2, 2]])
    torch.testing.assert_close(real[4 * 1 + 3], to_model_images(data.frames[chains[1, 4:5]])[0])
    torch.testing.assert_close(first[2], to_model_images(data.frames[chains[2, 0:1]])[0])
    with torch.no_grad():  # on a copy: a forward pass in training mode steps spectral norm
        reference = copy.deepcopy(generator)
        generated = unrolled_frames(reference, state.view(3, 4, -1), first).flatten(0, 1)
    expected_l1 = (generated - real).abs().mean().item()
    expected_l2 = (generated - real).square().mean().item()
    config = GeneratorTrainConfig(batch_size=3, unroll=4, adversarial_weight=0.0)
    losses = GeneratorTrainer(config, generator, None, None, "fp32").step(state, real, first)
    assert losses == {
        "l1": pytest.approx(expected_l1, rel=1e-5),
        "l2": pytest.approx(expected_l2, rel=1e-5),
    }


@pytest.mark.parametrize(("l1_weight", "l2_weight"), [(0.0, 3.0), (2.0, 5.0), (4.0, 0.0)])
def test_pixel_loss_weights_set_the_generator_gradient(dataset, l1_weight, l2_weight):
    from s2p_gym.models.generator import GeneratorConfig

    data, _ = dataset
    torch.manual_seed(0)
    generator = S2PGenerator(
        GeneratorConfig(
            state_dim=5, image_size=32, w_dim=16, base_channels=8, max_channels=16, mat_hidden=8
        )
    )
    state, real, first, _ = chain_batch(
        data, chain_indices(np.array([30, 90]), 3), torch.device("cpu")
    )
    reference = copy.deepcopy(generator)  # before the step: the same spectral-norm vectors
    config = GeneratorTrainConfig(
        batch_size=2, unroll=3, adversarial_weight=0.0, l1_weight=l1_weight, l2_weight=l2_weight
    )
    GeneratorTrainer(config, generator, None, None, "fp32").step(state, real, first)
    fake = unrolled_frames(reference, state.view(2, 3, -1), first).flatten(0, 1)
    loss = l1_weight * (fake - real).abs().mean() + l2_weight * (fake - real).square().mean()
    loss.backward()
    for (name, trained), expected in zip(
        generator.named_parameters(), reference.parameters(), strict=True
    ):
        torch.testing.assert_close(trained.grad, expected.grad, msg=name)


def test_the_default_loss_is_the_same_with_or_without_cached_vgg_weights(tmp_path, monkeypatch):
    """The perceptual term is on only when asked for by name, and refused without weights."""
    from s2p_gym.models.backbones import cached_weights_path
    from s2p_gym.models.generator import GeneratorConfig
    from s2p_gym.models.losses import VGG19, VGG19Features

    tiny_model = dict(w_dim=16, base_channels=8, max_channels=16, mat_hidden=8)
    model_config = GeneratorConfig(state_dim=5, image_size=16, **tiny_model)
    states = np.random.default_rng(0).normal(size=(8, 5)).astype(np.float32)
    cpu = torch.device("cpu")
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty"))
    with pytest.raises(FileNotFoundError, match="--vgg-weights"):
        build_trainer(config_of(perceptual_weight=10.0), model_config, states, cpu, "fp32")
    without = build_trainer(config_of(), model_config, states, cpu, "fp32")

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "cached"))
    weights = {k: v.contiguous() for k, v in VGG19Features().state_dict().items()}
    cached_weights_path(VGG19).parent.mkdir(parents=True)
    torch.save(weights, cached_weights_path(VGG19))
    with_cache = build_trainer(config_of(), model_config, states, cpu, "fp32")
    assert without.perceptual is None and with_cache.perceptual is None
    assert without.loss_weights == with_cache.loss_weights == {"l2_weight": 10.0}
    asked = build_trainer(config_of(perceptual_weight=10.0), model_config, states, cpu, "fp32")
    assert asked.perceptual is not None
    assert asked.loss_weights == {"l2_weight": 10.0, "perceptual_weight": 10.0}


def test_one_bf16_step_keeps_float32_weights(dataset, tmp_path, monkeypatch):
    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    summary = train(tiny(out, steps=1, precision="bf16", holdout_eval_episodes=0))
    assert summary["precision"] == "bf16" and np.isfinite(list(summary["losses"].values())).all()
    assert all(p.dtype == torch.float32 for p in S2PGenerator.load(out).parameters())


def test_unrolled_frames_are_the_recurrence_and_train_through_it():
    from s2p_gym.models.generator import GeneratorConfig

    torch.manual_seed(0)
    generator = S2PGenerator(
        GeneratorConfig(
            state_dim=5, image_size=16, w_dim=16, base_channels=8, max_channels=16, mat_hidden=8
        )
    ).eval()
    rng = np.random.default_rng(0)
    states = rng.normal(size=(2, 4, 5)).astype(np.float32)
    first = rng.integers(0, 256, size=(2, 16, 16, 3), dtype=np.uint8)
    with torch.no_grad():
        chained = unrolled_frames(generator, torch.from_numpy(states), to_model_images(first))
    assert chained.shape == (2, 4, 3, 16, 16)
    expected = generator.generate(states, first)
    from s2p_gym.models.images import to_uint8_images

    for k in range(4):
        np.testing.assert_array_equal(to_uint8_images(chained[:, k]), expected[:, k])
    # Backpropagation through time: the last frame's loss reaches the chain's start frame.
    start = to_model_images(first).requires_grad_()
    unrolled_frames(generator, torch.from_numpy(states), start)[:, -1].sum().backward()
    assert start.grad is not None and start.grad.abs().sum() > 0


def test_learning_rate_decays_linearly_at_the_end():
    config = GeneratorTrainConfig(steps=100, lr=1e-3, lr_decay_steps=40)
    rates = [config.learning_rate(step) for step in (0, 59, 60, 80, 99)]
    assert rates == pytest.approx([1e-3, 1e-3, 1e-3, 5e-4, 2.5e-5])
    assert GeneratorTrainConfig(steps=100, lr=1e-3).learning_rate(99) == 1e-3


@pytest.mark.parametrize(
    "overrides, message",
    [
        ({"unroll": 0}, "unroll must be >= 1"),
        ({"batch_size": 0}, "batch_size must be >= 1"),
        ({"lr": 0.0}, "lr must be > 0"),
        ({"steps": 10, "lr_decay_steps": 11}, "must be <= steps"),
        ({"precision": "fp16"}, "precision must be one of"),
        ({"self_conditioning": 0.5, "unroll": 3}, "--unroll 1"),
        ({"self_conditioning": 1.5, "unroll": 1}, r"self_conditioning must be in \[0, 1\]"),
        ({"pe_frequencies": -1}, "pe_frequencies must be >= 0"),
        ({"discriminator_norm": "batch"}, "discriminator_norm must be one of"),
        ({"l2_weight": -1.0}, "l2_weight must be a finite number >= 0"),
        ({"l1_weight": float("nan")}, "l1_weight must be a finite number >= 0"),
        ({"l2_weight": 0.0, "adversarial_weight": 0.0}, "nothing would train"),
        ({"perceptual_weight": -1.0}, "perceptual_weight must be a finite number >= 0"),
        ({"feature_matching_weight": 1.0}, "--adversarial-weight"),
    ],
)
def test_config_rejects_bad_arguments(overrides, message):
    with pytest.raises(ValueError, match=message):
        config_of(**overrides)


def test_config_builds_the_generator_it_names():
    config = config_of(pe_frequencies=4, image_encoder=True, output_blend=True)
    built = config.generator_config(state_dim=6, image_size=32)
    assert (built.pe_frequencies, built.image_encoder, built.output_blend) == (4, True, True)
    assert built.state_dim == 6 and built.image_size == 32
    assert built.mapping_lr_multiplier == config.model.mapping_lr_multiplier == 1.0


def test_command_line_flags_keep_their_names():
    import tyro

    args = "--dataset d --out o --resume --threads 2 --w-dim 64 --unroll 3 --init-from src"
    args += " --image-encoder --no-positional-encoding --pe-frequencies 4 --l2-weight 2.5"
    args += " --precision fp32 --discriminator-norm instance --image-size 32 --vgg-weights v"
    config = tyro.cli(GeneratorTrainConfig, args=args.split())
    assert (config.run.out, config.run.resume, config.run.threads) == ("o", True, 2)
    assert (config.model.w_dim, config.model.pe_frequencies) == (64, 4)
    assert config.model.image_encoder and not config.model.positional_encoding
    assert config.model.mapping_input_norm is None  # follows the encoding: off
    assert (config.unroll, config.init_from, config.l2_weight) == (3, "src", 2.5)
    assert (config.run.precision, config.discriminator_norm) == ("fp32", "instance")
    assert (config.image_size, config.vgg_weights) == (32, "v")
    defaults = tyro.cli(GeneratorTrainConfig, args=[])
    assert defaults.init_from is None and defaults.image_size is None
    assert defaults.vgg_weights is None
    # New runs get the body-map generator and the squared error; the paper's is a flag away.
    assert defaults.model == GeneratorArchitecture(**BODY_MAPS)
    assert (defaults.l1_weight, defaults.l2_weight, defaults.adversarial_weight) == (0, 10, 0)
    paper = "--no-pose-maps --no-image-encoder --no-image-skips --l1-weight 10 --l2-weight 0"
    paper = tyro.cli(GeneratorTrainConfig, args=[*paper.split(), "--adversarial-weight", "1"])
    assert paper.model == GeneratorArchitecture() and paper.adversarial_weight == 1
    evaluate = tyro.cli(
        EvaluateGeneratorConfig,
        args=[
            "--checkpoint",
            "c",
            "--horizons",
            "1",
            "5",
            "--gif-frames",
            "4",
            "--lpips-net",
            "none",
        ],
    )
    assert evaluate.horizons == (1, 5) and evaluate.gif_frames == 4
    assert evaluate.json is None and evaluate.lpips_lin is None


@pytest.mark.parametrize("horizons", [(), (0, 5), (1, "x"), (-1,)])
def test_evaluation_rejects_bad_horizons_before_loading_anything(horizons):
    # The checkpoint does not exist: the error must come from the config, not from loading.
    with pytest.raises(ValueError, match="positive ints"):
        EvaluateGeneratorConfig(checkpoint="/nonexistent", horizons=horizons)


def test_evaluation_checks_its_lpips_arguments_before_loading_anything(tmp_path):
    from s2p_gym.evaluation.generator_quality import LPIPS_NETS
    from s2p_gym.evaluation.lpips import LPIPS_BACKBONES

    assert set(LPIPS_NETS) == {*LPIPS_BACKBONES, "none"}  # the flag's choices: every backbone
    with pytest.raises(ValueError, match="lpips_net must be 'none' or one of"):
        EvaluateGeneratorConfig(checkpoint="/nonexistent", lpips_net="squeeze")
    # A weights file the user named must exist; no checkpoint or dataset is opened.
    with pytest.raises(FileNotFoundError, match="absent.pth does not exist"):
        EvaluateGeneratorConfig(checkpoint="/nonexistent", lpips_lin=str(tmp_path / "absent.pth"))


def test_evaluation_skips_lpips_only_where_the_user_did_not_ask_for_it(fake_lpips_weights):
    backbone, lin = fake_lpips_weights("alex")
    config = EvaluateGeneratorConfig(lpips_backbone=str(backbone), lpips_lin=str(lin))
    # Frames too small for AlexNet: an error for weights the user named...
    with pytest.raises(ValueError, match="at least 31 px, these are 16 px"):
        local_lpips(config, image_size=16)
    # ...a recorded reason where only the default places were searched (they are empty here).
    model, why_not = local_lpips(EvaluateGeneratorConfig(), image_size=16)
    assert model is None and "at least 31 px" in why_not
    model, why_not = local_lpips(EvaluateGeneratorConfig(), image_size=64)
    assert model is None and "alexnet-owt-7be5be79.pth" in why_not
    model, why_not = local_lpips(EvaluateGeneratorConfig(lpips_net="none"), image_size=64)
    assert model is None and "skipped" in why_not


def test_evaluation_takes_horizons_as_ints():
    assert EvaluateGeneratorConfig(horizons=[1, np.int64(5), 25]).horizons == (1, 5, 25)


def test_resume_refuses_another_architecture(dataset, tmp_path, monkeypatch):
    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    train(tiny(out, steps=1, adversarial_weight=0.0, holdout_eval_episodes=0))
    split = (out / "split.json").read_text()
    with pytest.raises(ValueError, match="mapping_lr_multiplier: saved 1.0, asked 0.01"):
        train(tiny(out, steps=2, mapping_lr_multiplier=0.01, resume=True))
    with pytest.raises(ValueError, match="other episodes"):
        train(tiny(out, steps=2, seed=3, resume=True))
    assert (out / "split.json").read_text() == split  # refusals leave the run as it was
    # An L1-only start may go on with discriminators: they start fresh and are saved from then.
    summary = train(tiny(out, steps=2, resume=True, holdout_eval_episodes=0))
    assert summary["steps"] == 2 and {"d", "adv"} <= set(summary["losses"])
    assert "d_opt" in trainer_meta(out)
    # Its discriminators have spectral norm alone: instance-norm ones would load the same
    # tensors without error and compute another function.
    with pytest.raises(ValueError, match="discriminator_norm: saved 'none', asked 'instance'"):
        train(tiny(out, steps=3, resume=True, discriminator_norm="instance"))
    # Without discriminators in the new run there is nothing of theirs to load.
    tuned = tmp_path / "tuned"
    settings = dict(steps=1, adversarial_weight=0.0, holdout_eval_episodes=0)
    train(tiny(tuned, init_from=str(out), discriminator_norm="instance", **settings))


def test_runs_record_every_build_of_their_dataset_and_warn_on_another(
    dataset, tmp_path, monkeypatch
):
    data, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    installed = list(data.requirements)
    assert any(r.startswith("mujoco==") for r in installed)
    out = tmp_path / "generator"
    settings = dict(steps=1, adversarial_weight=0.0, holdout_eval_episodes=0)
    train(tiny(out, **settings))
    split_path = out / "split.json"
    split = json.loads(split_path.read_text())
    assert split["trained_on_requirements"] == [installed]
    # As if the run had trained on the dataset built under another MuJoCo.
    other = ["s2p-gym", "mujoco==0.0.1", "dm-control==0.0.1"]
    split["trained_on_requirements"] = [other]
    split_path.write_text(json.dumps(split))
    differ = r"mujoco==0\.0\.1.*episodes differ"
    tuned = tmp_path / "tuned"
    with pytest.warns(UserWarning, match=differ):
        train(tiny(tuned, init_from=str(out), **settings))
    # The fine-tune's weights carry both builds, so scoring it warns as well.
    lineage = json.loads((tuned / "split.json").read_text())["trained_on_requirements"]
    assert lineage == [other, installed]
    evaluate = dict(dataset=DATASET, horizons=(1,), max_episodes=1, gif_frames=5)
    with pytest.warns(UserWarning, match=differ):
        report = evaluate_generator(EvaluateGeneratorConfig(checkpoint=str(tuned), **evaluate))
    assert report["training_dataset_requirements"] == [other, installed]
    # Resuming keeps what the run first trained on instead of overwriting it.
    with pytest.warns(UserWarning, match=differ):
        train(tiny(out, **(settings | dict(steps=2, resume=True))))
    assert json.loads(split_path.read_text())["trained_on_requirements"] == [other, installed]


def test_resume_takes_the_generator_saved_with_the_trainer_state(dataset, tmp_path, monkeypatch):
    """A crash between writing generator.* and trainer.* must not pair weights of one step with
    optimiser moments of another: resume reads the trainer file's own copy of the weights."""
    from safetensors.torch import load_file

    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    settings = dict(adversarial_weight=0.0, holdout_eval_episodes=0, checkpoint_every=1)
    train(tiny(out, steps=1, **settings))
    saved = {
        k[len("generator.") :]: v
        for k, v in load_file(str(run_checkpoint(out) / "trainer.safetensors")).items()
        if k.startswith("generator.")
    }
    # Simulate the crash: generator.safetensors now holds other weights than the trainer's.
    stray = S2PGenerator.load(out)
    with torch.no_grad():
        for parameter in stray.parameters():
            parameter.add_(1.0)
    stray.save(out)
    train(tiny(out, steps=2, resume=True, **settings))
    resumed = S2PGenerator.load(out).state_dict()
    # One Adam step moves each weight by about lr (2e-4); the stray copy is 1.0 away.
    parameters = [name for name, _ in stray.named_parameters()]
    assert parameters
    for name in parameters:
        assert (resumed[name] - saved[name]).abs().max() < 1e-2, name


def test_init_from_starts_a_new_run_from_another_runs_weights(dataset, tmp_path, monkeypatch):
    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    source, tuned = tmp_path / "source", tmp_path / "tuned"
    settings = dict(holdout_eval_episodes=0, checkpoint_every=1)
    train(tiny(source, steps=3, **settings))
    with pytest.raises(FileNotFoundError, match="no trainer.json"):
        train(tiny(tuned, steps=1, init_from=str(tmp_path / "missing"), **settings))
    with pytest.raises(ValueError, match="Cannot start from .*w_dim: saved 16, asked 8"):
        train(tiny(tuned, steps=1, w_dim=8, init_from=str(source), **settings))
    # A learning rate of 1e-12 moves each weight by ~1e-12: the new run holds the source's.
    train(tiny(tuned, steps=1, lr=1e-12, unroll=3, init_from=str(source), **settings))
    # Parameters only: spectral norm's power-iteration buffers move at every forward pass.
    started = dict(S2PGenerator.load(tuned).named_parameters())
    for name, value in S2PGenerator.load(source).named_parameters():
        assert torch.allclose(started[name], value, atol=1e-6), name
    saved = trainer_meta(tuned)
    assert saved["step"] == 1 and saved["config"]["init_from"] == str(source)
    # On a shared step axis the fine-tune's log starts where its source stopped.
    assert run_start_step(source) == 0 and run_start_step(tuned) == 3
    assert holdout_curve_series(tuned / "log.csv", 25, "tuned", 3) is None  # no scores logged
    # The discriminators come along too; a fresh run of the same seed holds other weights.
    from safetensors.torch import load_file

    source_d, tuned_d = (
        load_file(str(run_checkpoint(run) / "trainer.safetensors")) for run in (source, tuned)
    )
    fresh = tmp_path / "fresh"
    train(tiny(fresh, steps=1, lr=1e-12, **settings))
    fresh_d = load_file(str(run_checkpoint(fresh) / "trainer.safetensors"))
    d_names = [n for n in source_d if n.startswith("d.") and not n.endswith(("_u", "_v"))]
    assert d_names
    assert all(torch.allclose(tuned_d[n], source_d[n], atol=1e-6) for n in d_names)
    assert not all(torch.allclose(fresh_d[n], source_d[n], atol=1e-6) for n in d_names)


def test_self_conditioning_feeds_generated_frames(dataset):
    from s2p_gym.models.generator import GeneratorConfig
    from s2p_gym.training.generator import _self_condition

    data, _ = dataset
    generator = S2PGenerator(
        GeneratorConfig(
            state_dim=5, image_size=32, w_dim=16, base_channels=8, max_channels=16, mat_hidden=8
        )
    )
    index = np.array([1, 2, 50, 127, 128])  # 1 and 127 follow an episode's first frame
    real = to_model_images(data.frames[index - 1])
    mixed = _self_condition(generator, data, index, real, 1.0, np.random.default_rng(0))
    changed = [not torch.equal(mixed[i], real[i]) for i in range(len(index))]
    assert changed == [False, True, True, False, True]
    untouched = _self_condition(generator, data, index, real, 0.0, np.random.default_rng(0))
    assert torch.equal(untouched, real)


def test_adversarial_training_runs_and_evaluation_reports(
    dataset, tmp_path, monkeypatch, fake_lpips_weights
):
    data, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    summary = train(
        tiny(
            out,
            steps=4,
            self_conditioning=0.5,
            unroll=1,
            precision="fp32",
            feature_matching_weight=2.0,
        )
    )
    assert np.isfinite(list(summary["losses"].values())).all()
    assert summary["precision"] == "fp32"
    assert {"d", "adv", "fm", "l1"} <= set(summary["losses"])
    expected_weights = {"l1_weight": 10.0, "adversarial_weight": 1.0}
    assert summary["loss_weights"] == expected_weights | {"feature_matching_weight": 2.0}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        report = evaluate_generator(
            EvaluateGeneratorConfig(
                checkpoint=str(out), dataset=DATASET, horizons=(1, 5), stride=20, gif_frames=10
            )
        )
    assert not [w for w in caught if "episodes differ" in str(w.message)]
    assert report["held_out"] and report["episodes"] == 1
    # The figures name the simulator that made the scored episodes and the training ones.
    mujoco = f"mujoco=={importlib.metadata.version('mujoco')}"
    assert mujoco in report["dataset_requirements"]
    assert report["training_dataset_requirements"] == [report["dataset_requirements"]]
    assert report["training_dataset"] == DATASET
    saved = json.loads((out / "generator.json").read_text())
    assert report["generator_config"] == saved["config"]
    for group in ("episode", "horizon_1", "horizon_5"):
        figures = report[group]
        assert {"psnr", "ssim", "copy_prev_psnr", "copy_first_psnr"} <= set(figures)
        assert 0 < figures["psnr"] < 100 and -1 <= figures["ssim"] <= 1
    assert report["episode"]["frames"] == 125
    # Per step of the episode, averaged over episodes: the mean of the steps is the episode's.
    by_step = report["episode_by_step"]
    names = ("psnr", "ssim", "copy_prev_psnr", "copy_prev_ssim", "copy_first_psnr")
    assert {len(by_step[name]) for name in names} == {125}
    assert by_step["episodes"] == [1] * 125
    assert np.mean(by_step["psnr"]) == pytest.approx(report["episode"]["psnr"], abs=1e-2)
    assert (out / "evaluation_by_step.png").is_file()
    assert (out / "evaluation.json").is_file()
    from PIL import Image

    with Image.open(out / "evaluation.gif") as gif:
        assert gif.n_frames == 10  # --gif-frames: the first 10 frames of the episode
    # At horizon 1 the previous frame is the start frame: both baselines coincide.
    horizon_1 = report["horizon_1"]
    assert horizon_1["copy_prev_psnr"] == pytest.approx(horizon_1["copy_first_psnr"])
    # No LPIPS weights on disk: no LPIPS figures, and the JSON says what was missing.
    assert report["lpips"] is None and "lpips" not in report["episode"]
    assert any("LPIPS is not computed" in reason for reason in report["not_computed"])
    assert any(reason.startswith("FID") for reason in report["not_computed"])

    backbone, lin = fake_lpips_weights("alex")
    with pytest.warns(UserWarning, match="not torchvision's"):
        with_lpips = evaluate_generator(
            EvaluateGeneratorConfig(
                checkpoint=str(out),
                dataset=DATASET,
                horizons=(1,),
                stride=20,
                gif_frames=2,
                lpips_backbone=str(backbone),
                lpips_lin=str(lin),
                json=str(tmp_path / "with_lpips.json"),
            )
        )
    assert with_lpips["lpips"] == {
        "net": "alex",
        "backbone": str(backbone),
        "backbone_sha256": file_sha256(backbone),
        "lin": str(lin),
        "imagenet": False,
    }
    assert not any(reason.startswith("LPIPS") for reason in with_lpips["not_computed"])
    for group in ("episode", "horizon_1"):
        figures = with_lpips[group]
        assert all(figures[f"{b}lpips"] > 0 for b in ("", "copy_prev_", "copy_first_"))
        assert figures["psnr"] == pytest.approx(report[group]["psnr"])
    horizon_1 = with_lpips["horizon_1"]
    assert horizon_1["copy_prev_lpips"] == pytest.approx(horizon_1["copy_first_lpips"])
    assert len(with_lpips["episode_by_step"]["lpips"]) == 125


def test_a_time_budget_stops_training_with_a_checkpoint(dataset, tmp_path, monkeypatch):
    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    out = tmp_path / "generator"
    summary = train(tiny(out, steps=1000, adversarial_weight=0.0, max_minutes=1e-6))
    assert summary["steps"] == 1 and trainer_meta(out)["step"] == 1
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["step_000000001"]


def test_pose_maps_fit_their_keypoints_once_and_evaluation_scores_the_body_region(
    dataset, tmp_path, monkeypatch
):
    from s2p_gym.envs.body_geometry import env_for_dataset

    _, root = dataset
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    # The physics states read with the data are those that made its frames.
    data = load_offline_data(DATASET, progress=False, with_physics=True)
    env = env_for_dataset(DATASET, image_size=32)
    np.testing.assert_array_equal(
        env.render_physics_state(data.physics[7], data.scene[7]), data.frames[7]
    )
    env.close()

    out = tmp_path / "pose"
    options = dict(pose_maps=True, image_encoder=True, image_skips=True, adversarial_weight=0)
    train(tiny(out, steps=4, checkpoint_every=2, **options))
    fit = json.loads((out / "keypoints.json").read_text())
    assert fit["geoms"] == ["cart", "pole_1"]
    assert fit["holdout_frames"] > 0 and np.isfinite(fit["holdout_error_px_mean"])
    saved = S2PGenerator.load(out)
    assert saved.config.pose_maps and saved.config.body_geoms == 2
    keypoints = {k: v.clone() for k, v in saved.keypoints.state_dict().items()}
    # The image losses never move the keypoint network, and a resumed run keeps its fit.
    written = (out / "keypoints.json").stat().st_mtime_ns
    train(tiny(out, steps=6, checkpoint_every=2, resume=True, **options))
    assert (out / "keypoints.json").stat().st_mtime_ns == written
    for name, value in S2PGenerator.load(out).keypoints.state_dict().items():
        torch.testing.assert_close(value, keypoints[name])

    report = evaluate_generator(
        EvaluateGeneratorConfig(checkpoint=str(out), dataset=DATASET, horizons=(1,), stride=20)
    )
    assert 0 < report["body_region"]["mean_fraction_of_frame"] < 0.5
    episode = report["episode"]
    for prefix in ("", "copy_prev_", "copy_first_"):
        assert 0 < episode[f"{prefix}body_psnr"] < 100
        assert -1 <= episode[f"{prefix}body_ssim"] <= 1
    # What changes between frames is the bodies: copying the previous frame is worse there.
    assert episode["copy_prev_body_psnr"] < episode["copy_prev_psnr"]
    assert "body_psnr" not in report["episode_by_step"]
    bare = evaluate_generator(
        EvaluateGeneratorConfig(
            checkpoint=str(out),
            dataset=DATASET,
            horizons=(1,),
            stride=20,
            body_region=False,
            json=str(tmp_path / "bare.json"),
        )
    )
    assert bare["body_region"] is None and "body_psnr" not in bare["episode"]
    assert bare["episode"]["psnr"] == pytest.approx(episode["psnr"])
