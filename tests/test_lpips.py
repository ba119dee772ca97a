import numpy as np
import pytest
import torch
from lpips_reference_case import deterministic_lpips

from s2p_gym.evaluation import lpips as lpips_module
from s2p_gym.evaluation.lpips import LPIPS, find_lpips_lin_weights
from s2p_gym.models.backbones import (
    ALEXNET,
    VGG16,
    VGG19,
    TorchvisionFeatures,
    file_sha256,
    load_backbone_state_dict,
)

# torchvision's alexnet().features and vgg16().features parameters (the source of truth the
# pretrained files follow; benchmarks/check_lpips_reference.py compares against the code).
TORCHVISION_ALEXNET_FEATURES = {
    "features.0.weight": (64, 3, 11, 11),
    "features.3.weight": (192, 64, 5, 5),
    "features.6.weight": (384, 192, 3, 3),
    "features.8.weight": (256, 384, 3, 3),
    "features.10.weight": (256, 256, 3, 3),
}
TORCHVISION_VGG16_CONVS = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
TORCHVISION_VGG19_CONVS_TO_RELU5_1 = [0, 2, 5, 7, 10, 12, 14, 16, 19, 21, 23, 25, 28]


# The lpips package's distances for the deterministic weights and images below (lpips 0.1.4,
# printed by benchmarks/check_lpips_reference.py): the maths must match the reference code.
LPIPS_PACKAGE_DISTANCES = {
    "alex": [0.1693953275680542, 0.0982331857085228],
    "vgg": [0.10968410223722458, 0.11830033361911774],
}
# Relative tolerance against them: float32 sums round differently on other CPUs' kernels,
# and VGG's 13 convolutions compound it (2.2e-4 between the AVX-512 CPU that printed the
# reference and an AVX2 one; AlexNet's 5 stay within 1e-5).
LPIPS_RTOL = {"alex": 1e-5, "vgg": 1e-3}


def frames(seed: int, shape=(3, 32, 32, 3)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


def test_backbones_follow_torchvisions_layout():
    alexnet = TorchvisionFeatures(ALEXNET).state_dict()
    weights = {k: tuple(v.shape) for k, v in alexnet.items() if k.endswith("weight")}
    assert weights == TORCHVISION_ALEXNET_FEATURES
    for spec, convs in (
        (VGG16, TORCHVISION_VGG16_CONVS),
        (VGG19, TORCHVISION_VGG19_CONVS_TO_RELU5_1),
    ):
        keys = TorchvisionFeatures(spec).state_dict()
        assert sorted(int(k.split(".")[1]) for k in keys if k.endswith("weight")) == convs
    # Every tap is a ReLU, and the maps come out shallowest first at the tapped widths.
    model = TorchvisionFeatures(VGG16)
    assert all(isinstance(model.features[i], torch.nn.ReLU) for i in VGG16.taps)
    outputs = model(torch.rand(1, 3, 32, 32))
    assert [o.shape[1] for o in outputs] == model.tap_channels == [64, 128, 256, 512, 512]
    assert [o.shape[-1] for o in outputs] == [32, 16, 8, 4, 2]


@pytest.mark.parametrize("net", ["alex", "vgg"])
def test_lpips_matches_the_lpips_package(net):
    model, x, y = deterministic_lpips(net)
    np.testing.assert_allclose(
        model(x, y).numpy(), LPIPS_PACKAGE_DISTANCES[net], rtol=LPIPS_RTOL[net]
    )


def test_lpips_input_scaling_is_v0_1s():
    model = LPIPS("alex")
    assert model.shift.flatten().tolist() == pytest.approx([-0.030, -0.088, -0.188])
    assert model.scale.flatten().tolist() == pytest.approx([0.458, 0.448, 0.450])


def test_lpips_from_local_weights(fake_lpips_weights):
    backbone, lin = fake_lpips_weights("alex")
    with pytest.warns(UserWarning, match="not torchvision's alexnet-owt-7be5be79.pth"):
        model = LPIPS.from_local("alex", backbone=backbone, lin=lin)
    assert model.weights == lpips_module.LPIPSWeights(
        "alex", str(backbone), file_sha256(backbone), str(lin), imagenet=False
    )
    saved = torch.load(lin, weights_only=True)
    assert torch.equal(model.lin[2], saved["lin2.model.1.weight"])
    x, y = frames(0), frames(1)
    assert np.allclose(model.distance(x, x), 0.0)
    d = model.distance(x, y)
    assert d.shape == (3,) and (d > 0).all()
    np.testing.assert_allclose(model.distance(y, x), d, rtol=1e-5)
    # Nearer images are nearer: a little noise scores below unrelated frames.
    noise = np.random.default_rng(2).integers(-8, 9, x.shape)
    slightly = np.clip(x.astype(int) + noise, 0, 255).astype(np.uint8)
    assert (model.distance(x, slightly) < d).all()
    # Chunking does not change the figures.
    many_x, many_y = np.concatenate([x] * 30), np.concatenate([y] * 30)
    np.testing.assert_allclose(model.distance(many_x, many_y), np.tile(d, 30), rtol=1e-5)


def test_lpips_sums_the_weighted_squared_difference_of_unit_features_over_layers():
    model = LPIPS("vgg")
    for layer, weight in enumerate(model.lin):
        weight.fill_(0.1 * (layer + 1))
    x, y = torch.rand(2, 3, 32, 32) * 2 - 1, torch.rand(2, 3, 32, 32) * 2 - 1
    scaled = [(image - model.shift) / model.scale for image in (x, y)]
    expected = torch.zeros(2, dtype=torch.float64)
    features_x, features_y = (model.backbone(image) for image in scaled)
    for layer, (fx, fy) in enumerate(zip(features_x, features_y, strict=True)):
        ux = fx.double() / (fx.double().pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        uy = fy.double() / (fy.double().pow(2).sum(1, keepdim=True).sqrt() + 1e-10)
        expected += 0.1 * (layer + 1) * (ux - uy).pow(2).sum(1).mean(dim=(1, 2))
    torch.testing.assert_close(model(x, y).double(), expected, rtol=1e-4, atol=1e-7)


def test_lpips_says_what_is_missing(no_local_lpips, fake_lpips_weights, tmp_path):
    with pytest.raises(FileNotFoundError, match="alexnet-owt-7be5be79.pth.*pip install lpips"):
        LPIPS.from_local("alex")
    backbone, lin = fake_lpips_weights("alex")
    with pytest.raises(FileNotFoundError, match="linear weights"):
        LPIPS.from_local("alex", backbone=backbone)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        find_lpips_lin_weights("alex", tmp_path / "absent.pth")
    with pytest.raises(ValueError, match="one of"):
        LPIPS("squeeze")
    # The other net's files are refused.
    vgg_backbone, vgg_lin = fake_lpips_weights("vgg")
    with pytest.raises(ValueError, match="lacks alexnet entries"):
        LPIPS.from_local("alex", backbone=vgg_backbone, lin=lin)
    with pytest.raises(ValueError, match="lin1 weight of shape"):
        LPIPS.from_local("alex", backbone=backbone, lin=vgg_lin)
    negative = {k: -v for k, v in torch.load(lin, weights_only=True).items()}
    torch.save(negative, tmp_path / "negative.pth")
    with pytest.raises(ValueError, match="negative weights"):
        LPIPS.from_local("alex", backbone=backbone, lin=tmp_path / "negative.pth")
    state = torch.load(backbone, weights_only=True)
    state["features.0.weight"] = state["features.0.weight"][:, :, :5, :5]
    torch.save(state, tmp_path / "reshaped.pth")
    with pytest.raises(ValueError, match="alexnet expects"):
        load_backbone_state_dict(ALEXNET, tmp_path / "reshaped.pth")
    del state["features.10.bias"]
    torch.save(state, tmp_path / "partial.pth")
    with pytest.raises(ValueError, match="lacks alexnet entries"):
        load_backbone_state_dict(ALEXNET, tmp_path / "partial.pth")


def test_lpips_rejects_bad_frames():
    model = LPIPS("alex")
    with pytest.raises(ValueError, match="uint8"):
        model.distance(frames(0).astype(np.float32), frames(1).astype(np.float32))
    with pytest.raises(ValueError, match="one shape"):
        model.distance(frames(0), frames(1, (2, 32, 32, 3)))
    with pytest.raises(ValueError, match="one shape"):
        model(torch.zeros(1, 1, 32, 32), torch.zeros(1, 1, 32, 32))
    # AlexNet's pools need 31 px; smaller frames get a clear error, not a pooling one.
    assert ALEXNET.min_image_size == 31 and VGG16.min_image_size == VGG19.min_image_size == 16
    model.distance(frames(0, (1, 31, 31, 3)), frames(1, (1, 31, 31, 3)))
    with pytest.raises(ValueError, match="at least 31 px"):
        model.distance(frames(0, (1, 30, 30, 3)), frames(1, (1, 30, 30, 3)))
