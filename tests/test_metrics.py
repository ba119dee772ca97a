import numpy as np
import pytest

from s2p_gym.evaluation.metrics import dilate, psnr, ssim


def constant(value: int, shape=(2, 32, 32, 3)) -> np.ndarray:
    return np.full(shape, value, dtype=np.uint8)


def test_psnr_known_values():
    np.testing.assert_allclose(psnr(constant(10), constant(11)), 20 * np.log10(255.0))
    np.testing.assert_allclose(psnr(constant(0), constant(255)), 0.0)
    assert (psnr(constant(7), constant(7)) == 100.0).all()


def test_ssim_of_constant_images_is_the_luminance_term():
    # With no variance anywhere, SSIM reduces to (2 xy + C1) / (x^2 + y^2 + C1).
    c1 = (0.01 * 255) ** 2
    expected = (2 * 100 * 120 + c1) / (100**2 + 120**2 + c1)
    np.testing.assert_allclose(ssim(constant(100), constant(120)), expected)
    np.testing.assert_allclose(ssim(constant(5), constant(5)), 1.0)


def test_ssim_falls_as_noise_grows():
    rng = np.random.default_rng(0)
    ramp = np.linspace(0, 255, 32).astype(np.uint8)
    image = np.broadcast_to(ramp[None, :, None, None], (1, 32, 32, 3)).copy()

    def noisy(amplitude: int) -> np.ndarray:
        noise = rng.integers(-amplitude, amplitude + 1, image.shape)
        return np.clip(image.astype(int) + noise, 0, 255).astype(np.uint8)

    scores = [ssim(image, noisy(amplitude))[0] for amplitude in (0, 5, 20, 80)]
    assert scores[0] == pytest.approx(1.0)
    assert scores == sorted(scores, reverse=True) and scores[-1] < 0.5


def test_metrics_check_inputs():
    with pytest.raises(ValueError, match="uint8"):
        psnr(constant(1).astype(np.float32), constant(1))
    with pytest.raises(ValueError, match="Shapes differ"):
        ssim(constant(1), constant(1, (2, 16, 16, 3)))


def test_matches_scikit_image_where_installed():
    metrics = pytest.importorskip("skimage.metrics")
    rng = np.random.default_rng(1)
    ramp = np.linspace(0, 255, 48).astype(np.uint8)
    image = np.broadcast_to(ramp[None, :, None], (48, 48, 3)).copy()
    noisy = np.clip(image.astype(int) + rng.integers(-30, 31, image.shape), 0, 255)
    noisy = noisy.astype(np.uint8)
    expected = metrics.structural_similarity(
        image,
        noisy,
        channel_axis=-1,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=True,
        data_range=255,
    )
    assert ssim(image, noisy)[0] == pytest.approx(expected, abs=1e-9)
    assert psnr(image, noisy)[0] == pytest.approx(
        metrics.peak_signal_noise_ratio(image, noisy, data_range=255)
    )


def test_region_metrics_score_only_the_region():
    rng = np.random.default_rng(1)
    target = rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    predicted = target.copy()
    region = np.zeros((2, 32, 32), bool)
    region[:, 10:20, 12:22] = True
    predicted[:, 10:20, 12:22] = 255 - predicted[:, 10:20, 12:22]  # wrong inside only
    # Outside the region the frames agree, so the full-frame error is the region's diluted.
    inside = psnr(predicted, target, region)
    error = (predicted.astype(float) - target.astype(float)) ** 2
    expected = 10 * np.log10(255**2 / error[:, 10:20, 12:22].mean(axis=(1, 2, 3)))
    np.testing.assert_allclose(inside, expected)
    assert (inside < psnr(predicted, target)).all()
    assert (ssim(predicted, target, region) < ssim(predicted, target)).all()
    # The whole frame as the region is the full-frame figure; an empty region scores nothing.
    everywhere = np.ones((2, 32, 32), bool)
    np.testing.assert_allclose(psnr(predicted, target, everywhere), psnr(predicted, target))
    np.testing.assert_allclose(ssim(predicted, target, everywhere), ssim(predicted, target))
    assert np.isnan(psnr(predicted, target, ~everywhere)).all()
    assert np.isnan(ssim(predicted, target, ~everywhere)).all()
    with pytest.raises(ValueError, match="bool region"):
        psnr(predicted, target, region[:, :16])


def test_dilate_grows_masks_by_whole_pixels():
    mask = np.zeros((1, 9, 9), bool)
    mask[0, 4, 4] = True
    assert dilate(mask, 0).sum() == 1
    assert dilate(mask, 2).sum() == 25 and dilate(mask, 2)[0, 2:7, 2:7].all()
    corner = np.zeros((1, 9, 9), bool)
    corner[0, 0, 0] = True
    assert dilate(corner, 1).sum() == 4  # clipped at the frame's edge
