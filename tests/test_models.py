"""Fast checks of the S2P generator, discriminators and losses on tiny configurations."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
import torch

from s2p_gym.models import (
    MAT,
    GeneratorArchitecture,
    GeneratorConfig,
    MultiScaleDiscriminator,
    PerceptualLoss,
    PositionalEncoding,
    S2PGenerator,
    StateNormalizer,
    VGG19Features,
    feature_matching_loss,
    find_vgg19_weights,
    hinge_d_loss,
    hinge_g_loss,
    to_model_images,
    to_uint8_images,
)

STATE_DIM = 5
TINY = {
    "w_dim": 32,
    "mapping_layers": 2,
    "base_channels": 8,
    "max_channels": 32,
    "mat_hidden": 8,
}


def tiny_generator(image_size: int = 16, seed: int = 0, **overrides) -> S2PGenerator:
    torch.manual_seed(seed)
    config = GeneratorConfig(state_dim=STATE_DIM, image_size=image_size, **{**TINY, **overrides})
    return S2PGenerator(config).eval()


def random_inputs(batch: int, size: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    states = rng.normal(size=(batch, STATE_DIM)).astype(np.float32)
    images = rng.integers(0, 256, size=(batch, size, size, 3), dtype=np.uint8)
    return states, images


def test_image_conversions_round_trip():
    _, images = random_inputs(2, 6)
    tensor = to_model_images(images)
    assert tensor.shape == (2, 3, 6, 6) and tensor.dtype == torch.float32
    assert tensor.min() >= -1 and tensor.max() <= 1
    np.testing.assert_array_equal(to_uint8_images(tensor), images)
    np.testing.assert_array_equal(to_uint8_images(torch.full((1, 3, 2, 2), 5.0)), 255)
    with pytest.raises(ValueError):
        to_model_images(images.astype(np.float32))


@pytest.mark.parametrize(
    ("size", "start", "blocks"),
    [(64, 4, [8, 16, 32, 64]), (84, 6, [11, 21, 42, 84]), (128, 4, [8, 16, 32, 64, 128])],
)
@pytest.mark.parametrize(("image_encoder", "output_blend"), [(False, False), (True, True)])
def test_generator_shapes(size, start, blocks, image_encoder, output_blend):
    config = GeneratorConfig(state_dim=STATE_DIM, image_size=size, **TINY)
    assert config.start_size == start and config.block_sizes == blocks
    assert config.channels[-1] == 8 and max(config.channels) <= 32
    generator = tiny_generator(size, image_encoder=image_encoder, output_blend=output_blend)
    states, images = random_inputs(2, size)
    with torch.no_grad():
        out = generator(torch.from_numpy(states), to_model_images(images))
    assert out.shape == (2, 3, size, size)
    assert out.min() >= -1 and out.max() <= 1
    frames = generator.generate(np.stack([states, states]), images, batch_size=1)
    assert frames.shape == (2, 2, size, size, 3) and frames.dtype == np.uint8


@pytest.mark.parametrize("use_image", [True, False])
def test_mat_exact_trick_matches_plain_conv(use_image):
    torch.manual_seed(0)
    mat = MAT(6, 16, hidden_channels=8, use_image=use_image, spectral_norm=True).eval()
    x, w, image = torch.randn(2, 6, 7, 7), torch.randn(2, 16), torch.rand(2, 3, 12, 12) * 2 - 1
    fast = mat.shared_features(x, w, image)
    plain = mat.shared_features_reference(x, w, image)
    assert fast.shape == (2, 8, 7, 7)
    torch.testing.assert_close(fast, plain, atol=1e-5, rtol=0)
    assert mat(x, w, image).shape == x.shape


def test_positional_encoding():
    encoding = PositionalEncoding(10)
    assert encoding.output_dim(17) == 21 * 17
    assert encoding(torch.zeros(3, 17)).shape == (3, 357)
    out = PositionalEncoding(2)(torch.tensor([[0.25, 0.5]]))[0]
    expected = [0.25, 0.5]
    for k in range(2):
        angles = [2**k * math.pi * 0.25, 2**k * math.pi * 0.5]
        expected += [math.sin(a) for a in angles] + [math.cos(a) for a in angles]
    torch.testing.assert_close(out, torch.tensor(expected), atol=1e-6, rtol=0)


def test_state_normalizer_centres_but_does_not_scale_constant_components():
    normalizer = StateNormalizer(3)
    normalizer.set_statistics(np.array([1.0, 2.0, 0.0]), np.array([2.0, 0.0, 1e-9]))
    torch.testing.assert_close(normalizer.std, torch.tensor([2.0, 1.0, 1.0]))
    # A deviation of a component constant in the data stays in raw units, not 1e6 x it.
    out = normalizer(torch.tensor([[3.0, 2.5, -0.25]]))
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.5, -0.25]]))


def test_save_load_round_trip(tmp_path):
    generator = tiny_generator(16, seed=3)
    mean, std = np.arange(STATE_DIM, dtype=np.float32), np.full(STATE_DIM, 2.0, np.float32)
    generator.set_state_statistics(mean, std)
    # A training-mode forward moves the spectral-norm vectors away from their initial values.
    states, images = random_inputs(2, 16)
    generator.train()(torch.from_numpy(states), to_model_images(images))
    generator.eval()
    generator.save(tmp_path)
    assert (tmp_path / "generator.safetensors").is_file() and (
        tmp_path / "generator.json"
    ).is_file()
    loaded = S2PGenerator.load(tmp_path)
    assert loaded.config == generator.config
    np.testing.assert_array_equal(loaded.normalizer.mean.numpy(), mean)
    np.testing.assert_array_equal(loaded.normalizer.std.numpy(), std)
    with torch.no_grad():
        a = generator(torch.from_numpy(states), to_model_images(images))
        b = loaded(torch.from_numpy(states), to_model_images(images))
    assert torch.equal(a, b)
    with pytest.raises(FileNotFoundError):
        S2PGenerator.load(tmp_path / "missing")


def test_generate_is_recurrent_batched_and_zero_image():
    generator = tiny_generator(16, seed=1)
    rng = np.random.default_rng(1)
    states = rng.normal(size=(2, 3, STATE_DIM)).astype(np.float32)
    _, firsts = random_inputs(2, 16, seed=2)
    frames = generator.generate(states[0], firsts[0])
    assert frames.shape == (3, 16, 16, 3)
    # Manual loop of forward, feeding the float output back.
    with torch.no_grad():
        prev = to_model_images(firsts[:1])
        manual = []
        for t in range(3):
            prev = generator(torch.from_numpy(states[0, t : t + 1]), prev)
            manual.append(to_uint8_images(prev)[0])
    np.testing.assert_array_equal(frames, np.stack(manual))
    # Frame 1 depends on frame 0: conditioning step 1 on another image changes it.
    with torch.no_grad():
        other = generator(torch.from_numpy(states[0, 1:2]), to_model_images(firsts[1:2]))
    assert not np.array_equal(to_uint8_images(other)[0], frames[1])
    # Batched trajectories equal one trajectory at a time.
    batched = generator.generate(states, firsts, batch_size=2)
    looped = np.stack([generator.generate(states[i], firsts[i]) for i in range(2)])
    assert np.abs(batched.astype(int) - looped.astype(int)).max() <= 1
    zero = generator.generate(states[0], firsts[0], zero_image=True)
    assert not np.array_equal(zero, frames)
    assert not generator.training


def test_generate_rejects_bad_inputs():
    generator = tiny_generator(16)
    states = np.zeros((3, STATE_DIM), np.float32)
    image = np.zeros((16, 16, 3), np.uint8)
    bad_calls = {
        "state dim": (np.zeros((3, STATE_DIM + 1), np.float32), image),
        "nan": (np.full((3, STATE_DIM), np.nan, np.float32), image),
        "image size": (states, np.zeros((8, 8, 3), np.uint8)),
        "float image": (states, image.astype(np.float32)),
        "batch": (np.zeros((2, 3, STATE_DIM), np.float32), np.zeros((3, 16, 16, 3), np.uint8)),
        "batched image for one trajectory": (states, np.zeros((1, 16, 16, 3), np.uint8)),
    }
    for name, (s, i) in bad_calls.items():
        with pytest.raises(ValueError):
            generator.generate(s, i)
            pytest.fail(f"no error for {name}")
    with pytest.raises(ValueError):
        generator(torch.zeros(2, STATE_DIM), torch.zeros(3, 3, 16, 16))
    with pytest.raises(ValueError):
        GeneratorConfig(state_dim=STATE_DIM, modulation="spade")
    with pytest.raises(ValueError):
        GeneratorConfig(state_dim=STATE_DIM, image_size=4)


@pytest.mark.parametrize("overrides", [{"modulation": "sat"}, {"positional_encoding": False}])
def test_ablations_build_and_run(overrides):
    generator = tiny_generator(16, **overrides)
    states, images = random_inputs(2, 16)
    out = generator(torch.from_numpy(states), to_model_images(images))
    out.mean().backward()
    assert out.shape == (2, 3, 16, 16)
    if overrides.get("positional_encoding") is False:
        assert generator.mapping.in_dim == STATE_DIM
    else:
        assert generator.mapping.in_dim == 21 * STATE_DIM


@pytest.mark.parametrize("positional_encoding", [True, False])
def test_the_state_latent_keeps_the_states_magnitude(positional_encoding):
    # Standardised states s and 2 s are different states; the no-PE ablation must tell them apart
    # too, which a pixel norm on the bare state would not.
    generator = tiny_generator(16, positional_encoding=positional_encoding)
    assert generator.config.mapping_input_norm is positional_encoding
    states = torch.from_numpy(random_inputs(2, 16)[0])
    latents = [generator.latent(s) for s in (states, 2 * states)]
    assert (latents[0] - latents[1]).abs().max() > 1e-3
    # What the flag removes: with the pixel norm the bare-state mapping cannot see the scale.
    normalised = tiny_generator(16, positional_encoding=False, mapping_input_norm=True)
    same = [normalised.latent(s) for s in (states, 2 * states)]
    torch.testing.assert_close(same[0], same[1])


def test_discriminator_and_losses():
    torch.manual_seed(0)
    discriminator = MultiScaleDiscriminator(STATE_DIM, num_scales=2, base_channels=8, num_layers=2)
    outputs = discriminator(torch.randn(2, STATE_DIM), torch.rand(2, 3, 32, 32) * 2 - 1)
    assert len(outputs) == 2 and all(len(scale) == 4 for scale in outputs)
    assert all(scale[-1].shape[1] == 1 for scale in outputs)
    assert outputs[1][0].shape[-1] < outputs[0][0].shape[-1]

    real = [[torch.randn(2, 4, 3, 3), torch.full((2, 1, 3, 3), 1.5)] for _ in range(2)]
    fake = [[torch.randn(2, 4, 3, 3), torch.full((2, 1, 3, 3), -1.0)] for _ in range(2)]
    assert hinge_d_loss(real, fake).item() == 0.0
    assert hinge_d_loss(fake, real).item() == pytest.approx(2.0 + 2.5)
    assert hinge_g_loss(fake).item() == pytest.approx(1.0)
    assert feature_matching_loss(real, real).item() == 0.0
    assert feature_matching_loss(real, fake).item() > 0


def test_instance_norm_discriminator_standardises_inner_features():
    torch.manual_seed(0)
    kwargs = dict(num_scales=2, base_channels=8, num_layers=2)
    bare = MultiScaleDiscriminator(STATE_DIM, **kwargs)
    normed = MultiScaleDiscriminator(STATE_DIM, norm="instance", **kwargs)
    # Instance norm adds no parameters: the same weights load into either (hence the trainer's
    # check of the saved norm on resume).
    assert bare.state_dict().keys() == normed.state_dict().keys()
    normed.load_state_dict(bare.state_dict())
    state, image = torch.randn(2, STATE_DIM), torch.rand(2, 3, 32, 32) * 2 - 1
    # Hooks read what each instance norm hands to its LeakyReLU in the model's own forward.
    standardised = []
    for module in normed.discriminators[0].modules():
        if isinstance(module, torch.nn.InstanceNorm2d):
            module.register_forward_hook(lambda _m, _i, out: standardised.append(out))
    with torch.no_grad():
        outputs = [normed(state, image), bare(state, image)]
        assert len(standardised) == len(normed.discriminators[0].stages) - 2
        for x in standardised:
            mean, std = x.mean(dim=(2, 3)), x.std(dim=(2, 3), unbiased=False)
            torch.testing.assert_close(mean, torch.zeros_like(mean), atol=1e-4, rtol=0)
            torch.testing.assert_close(std, torch.ones_like(std), atol=1e-2, rtol=0)
        # The first conv stays bare, as in pix2pixHD: its outputs are not standardised.
        assert len(normed.discriminators[0].stages[0]) == 2
    assert [f.shape for f in outputs[0][0]] == [f.shape for f in outputs[1][0]]
    assert not torch.allclose(outputs[0][0][-1], outputs[1][0][-1])
    with pytest.raises(ValueError, match="norm must be one of"):
        MultiScaleDiscriminator(STATE_DIM, norm="batch")


def test_vgg_weights_load_or_fail_naming_where_to_put_them(tmp_path, monkeypatch):
    from safetensors.torch import save_file

    torch.manual_seed(0)
    source = VGG19Features()
    state = source.state_dict()
    assert "features.0.weight" in state and "features.28.weight" in state
    path = tmp_path / "vgg19.safetensors"
    save_file({key: value.contiguous() for key, value in state.items()}, str(path))
    assert find_vgg19_weights(path) == path
    loss = PerceptualLoss.from_local(path)
    assert loss is not None
    assert torch.equal(loss.vgg.features[28].weight, source.features[28].weight)
    images = torch.rand(1, 3, 16, 16) * 2 - 1
    assert loss(images, images).item() == 0.0
    assert loss(images, -images).item() > 0
    assert all(not p.requires_grad for p in loss.parameters())
    with pytest.raises(FileNotFoundError):
        find_vgg19_weights(tmp_path / "absent.pth")

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "empty_torch_home"))
    assert find_vgg19_weights() is None
    with pytest.raises(FileNotFoundError, match="--vgg-weights PATH"):
        PerceptualLoss.from_local()


def test_mapping_lr_multiplier_changes_the_step_size_not_the_function():
    states, images = random_inputs(4, 16)
    outputs, moved = [], []
    for multiplier in (0.01, 1.0):
        generator = tiny_generator(mapping_lr_multiplier=multiplier).train()
        layer = generator.mapping.layers[0]
        with torch.no_grad():
            outputs.append(generator(torch.from_numpy(states), to_model_images(images)))
        effective = (layer.weight * layer.weight_gain).detach().clone()
        optimizer = torch.optim.Adam(generator.mapping.parameters(), lr=1e-3)
        generator(torch.from_numpy(states), to_model_images(images)).square().mean().backward()
        optimizer.step()
        change = (layer.weight * layer.weight_gain).detach() - effective
        moved.append(change.abs().mean().item() / effective.abs().mean().item())
    # Same seed, same function at initialisation (the multiplier is a reparametrisation) ...
    torch.testing.assert_close(outputs[0], outputs[1])
    # ... but Adam moves the effective weights 100x further per step at multiplier 1.
    assert moved[1] / moved[0] == pytest.approx(100, rel=0.05)


def test_a_generator_config_loads_only_with_every_field():
    config = tiny_generator().config.to_dict()
    assert GeneratorConfig.from_dict(config) == tiny_generator().config
    with pytest.raises(ValueError, match="mapping_lr_multiplier"):
        GeneratorConfig(state_dim=3, mapping_lr_multiplier=0.0)
    del config["w_dim"], config["image_skips"]
    with pytest.raises(ValueError, match=r"missing keys \['image_skips', 'w_dim'\].*before 0.1.0"):
        GeneratorConfig.from_dict(config)
    with pytest.raises(ValueError, match=r"unknown keys \['width'\]"):
        GeneratorConfig.from_dict({**tiny_generator().config.to_dict(), "width": 3})


def test_generator_config_is_its_architecture_on_the_data():
    architecture = GeneratorArchitecture(w_dim=24, pe_frequencies=3, image_encoder=True)
    config = GeneratorConfig.build(architecture, state_dim=6, image_size=32)
    assert (config.state_dim, config.image_size) == (6, 32)
    for name in ("w_dim", "pe_frequencies", "image_encoder", "base_channels", "modulation"):
        assert getattr(config, name) == getattr(architecture, name), name
    # Unset, the mapping's input norm follows the positional encoding (and stays unset in the
    # architecture, so that a no-PE command line gets it off).
    assert architecture.mapping_input_norm is None and config.mapping_input_norm is True
    bare = GeneratorArchitecture(positional_encoding=False)
    assert GeneratorConfig.build(bare, 6, 32).mapping_input_norm is False
    # Keyword-only: GeneratorConfig(17, 64) would otherwise give w_dim=17 silently.
    with pytest.raises(TypeError):
        GeneratorConfig(6, 32)
    with pytest.raises(ValueError, match="GeneratorArchitecture.max_channels"):
        GeneratorArchitecture(base_channels=64, max_channels=32)


def test_precision_helpers(monkeypatch):
    from s2p_gym import devices
    from s2p_gym.devices import autocast, bf16_is_fast, resolve_precision

    cpu = torch.device("cpu")
    assert resolve_precision("fp32", cpu) == "fp32"
    assert resolve_precision("auto", cpu) == ("bf16" if bf16_is_fast(cpu) else "fp32")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp16", cpu)
    a = torch.randn(4, 4)
    for fast in (False, True):  # bf16 as asked, with a warning where it is emulated
        monkeypatch.setattr(devices, "bf16_is_fast", lambda device, fast=fast: fast)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            assert resolve_precision("bf16", cpu) == "bf16"
        assert any("emulated" in str(w.message) for w in caught) == (not fast)
        assert resolve_precision("auto", cpu) == ("bf16" if fast else "fp32")
    with autocast(cpu, "bf16"):
        assert (a @ a).dtype == torch.bfloat16
    with autocast(cpu, "fp32"):
        assert (a @ a).dtype == torch.float32
    described = devices.cpu_description()  # what benchmarks record beside their rates
    assert described["model"] and described["bf16_is_fast"] is True  # the patched answer


def test_losses_reduce_in_float32_under_bf16_outputs():
    real = [[torch.full((2, 1, 3, 3), 0.3, dtype=torch.bfloat16)]]
    fake = [[torch.full((2, 1, 3, 3), -0.2, dtype=torch.bfloat16)]]
    assert hinge_d_loss(real, fake).dtype == torch.float32
    assert hinge_g_loss(fake).dtype == torch.float32


def test_image_encoder_feeds_the_previous_image_to_the_first_feature_map():
    # With SAT the image reaches the generator only through the encoder.
    states, images = random_inputs(2, 16)
    other = 255 - images
    for image_encoder, depends in ((False, False), (True, True)):
        generator = tiny_generator(16, modulation="sat", image_encoder=image_encoder)
        with torch.no_grad():
            a = generator(torch.from_numpy(states), to_model_images(images))
            b = generator(torch.from_numpy(states), to_model_images(other))
        assert (not torch.equal(a, b)) is depends
    assert tiny_generator(16, image_encoder=True).image_encoder is not None


def test_output_blend_mixes_the_rgb_head_with_the_previous_image_through_its_mask():
    states, images = random_inputs(2, 16)
    state, previous = torch.from_numpy(states), to_model_images(images)
    blend = tiny_generator(16, output_blend=True)
    plain = tiny_generator(16, output_blend=False)  # same seed: the same weights but the mask
    assert plain.conv_mask is None
    with torch.no_grad():
        rgb = plain(state, previous)
        # A fresh model starts near copying (mask ~ sigmoid(-2) = 0.12).
        fresh = blend(state, previous)
        assert (fresh - previous).abs().mean() < 0.5 * (rgb - previous).abs().mean()
        # Spectral norm keeps the mask conv's weights at norm 1, so a bias of +-30 saturates it.
        blend.conv_mask.bias.fill_(-30.0)  # mask 0: the previous image
        torch.testing.assert_close(blend(state, previous), previous)
        blend.conv_mask.bias.fill_(30.0)  # mask 1: the RGB head alone
        torch.testing.assert_close(blend(state, previous), rgb)


def test_capsule_maps_cover_the_capsule_and_nothing_else():
    from s2p_gym.models.pose import capsule_maps

    # A horizontal capsule through the centre of a 16 px frame, 4 px long, 1.5 px radius.
    pixel = 2 / 16
    ends = torch.tensor([[[[-2 * pixel, 0.0], [2 * pixel, 0.0]]]])
    maps = capsule_maps(ends, torch.tensor([1.5 * pixel]), 16)[0, 0]
    centres = (torch.arange(16) + 0.5) * pixel - 1
    y, x = torch.meshgrid(centres, centres, indexing="ij")
    distance = torch.sqrt((x.abs() - 2 * pixel).clamp_min(0) ** 2 + y**2) / pixel
    # Coverage 1 well inside, 0 well outside, and in between within a pixel of the outline.
    assert (maps[distance < 1.0] == 1).all() and (maps[distance > 2.0] == 0).all()
    # Anti-aliased coverage sums to about the capsule's area: a 4 x 3 px box and a disc.
    assert maps.shape == (16, 16)
    assert maps.sum().item() == pytest.approx(4 * 3 + np.pi * 1.5**2, abs=1.0)
    # Row-major images: y is the row. The capsule is wider than it is tall.
    assert maps.sum(dim=1).count_nonzero() < maps.sum(dim=0).count_nonzero()
    with pytest.raises(ValueError, match="radii"):
        capsule_maps(ends, torch.tensor([0.1, 0.2]), 16)


def pose_generator(size: int = 16, **overrides) -> S2PGenerator:
    torch.manual_seed(0)
    config = GeneratorConfig(
        state_dim=STATE_DIM,
        image_size=size,
        pose_maps=True,
        body_geoms=2,
        image_encoder=True,
        image_skips=True,
        **TINY | overrides,
    )
    return S2PGenerator(config).eval()


def test_pose_maps_condition_the_generator_on_the_states_bodies(tmp_path):
    generator = pose_generator()
    assert generator.parameter_count() < sum(p.numel() for p in generator.parameters())
    assert not any(p.requires_grad for p in generator.keypoints.parameters())
    states, images = random_inputs(2, 16)
    state, previous = torch.from_numpy(states), to_model_images(images)
    condition = generator.conditioning(state, previous)
    assert condition.shape == (2, 3 + 2, 16, 16)
    torch.testing.assert_close(condition[:, :3], previous)
    # Moving the predicted capsules changes the output even with the same state latent.
    with torch.no_grad():
        before = generator(state, previous)
        generator.keypoints.set_radius(np.array([0.3, 0.3]))
        after = generator(state, previous)
    assert not torch.equal(before, after)
    generator.save(tmp_path)
    loaded = S2PGenerator.load(tmp_path)
    with torch.no_grad():
        torch.testing.assert_close(loaded(state, previous), after)
    frames = generator.generate(states[:, None], images, batch_size=2)
    assert frames.shape == (2, 1, 16, 16, 3)


def test_pose_options_check_their_partners():
    with pytest.raises(ValueError, match="image_skips"):
        GeneratorArchitecture(image_skips=True)
    with pytest.raises(ValueError, match="body_geoms"):
        GeneratorConfig(state_dim=3, pose_maps=True)
    with pytest.raises(ValueError, match="body_geoms"):
        GeneratorConfig(state_dim=3, body_geoms=4)
    architecture = GeneratorArchitecture(pose_maps=True)
    assert GeneratorConfig.build(architecture, 3, 16, body_geoms=4).body_geoms == 4
    assert GeneratorConfig.build(GeneratorArchitecture(), 3, 16, body_geoms=4).body_geoms == 0
    with pytest.raises(ValueError, match="no body maps"):
        tiny_generator(16).set_keypoints(pose_generator().keypoints)


def test_image_skips_carry_the_previous_image_to_full_resolution():
    # With SAT, no skips and an image encoder, I_{t-1} enters at the 4x4 map only; the skips
    # add it at every resolution, so a one-pixel change stays local at the output.
    states, images = random_inputs(1, 16)
    changed = images.copy()
    changed[0, 0, 0] = 255 - changed[0, 0, 0]
    spread = {}
    for skips in (False, True):
        generator = tiny_generator(16, modulation="sat", image_encoder=True, image_skips=skips)
        with torch.no_grad():
            a = generator(torch.from_numpy(states), to_model_images(images))
            b = generator(torch.from_numpy(states), to_model_images(changed))
        difference = (a - b).abs().sum(dim=1)[0]
        spread[skips] = difference[0, 0].item() / difference.sum().item()
    assert spread[True] > 2 * spread[False]
