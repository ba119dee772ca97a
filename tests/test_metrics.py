import numpy as np
import pytest

from s2p_gym.evaluation.metrics import psnr, ssim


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
