"""Tests of internal/image.py."""

import jax.numpy as jnp
import numpy as np
import pytest
from skimage.metrics import structural_similarity

from internal import image


def test_srgb_round_trip_numpy_and_jax():
  x = np.linspace(0, 1, 1001)
  np.testing.assert_allclose(image.srgb_to_linear(image.linear_to_srgb(x)), x, atol=1e-7)
  y = jnp.linspace(0, 1, 1001)
  np.testing.assert_allclose(image.linear_to_srgb(image.srgb_to_linear(y)), y, atol=1e-5)


def test_srgb_known_values():
  np.testing.assert_allclose(image.linear_to_srgb(np.array([0.0, 0.0031308, 0.5, 1.0])),
                             [0.0, 0.0404500, 0.7353570, 1.0], atol=1e-6)


def test_psnr_of_a_known_error():
  a = np.zeros((4, 4, 3), np.uint8)
  b = np.full((4, 4, 3), 51, np.uint8)  # Error 0.2 everywhere -> 13.98 dB.
  assert image.psnr(a, b) == pytest.approx(-10 * np.log10(0.04))


@pytest.mark.parametrize('seed', range(3))
def test_ssim_matches_skimage(seed):
  rng = np.random.default_rng(seed)
  ref = (rng.random((40, 48, 3)) * 255).astype(np.uint8)
  ref = np.asarray(np.clip(ref.astype(float) * 0.5 + 60, 0, 255), np.uint8)
  noisy = np.clip(ref + rng.normal(0, 20, ref.shape), 0, 255).astype(np.uint8)
  expected = structural_similarity(noisy / 255.0, ref / 255.0, channel_axis=-1, data_range=1.0,
                                   gaussian_weights=True, sigma=1.5, use_sample_covariance=False)
  assert image.ssim(noisy, ref) == pytest.approx(expected, abs=2e-3)


def test_quantize_srgb_clips_and_rounds():
  lin = np.array([[-1.0, 0.0, 2.0]])
  np.testing.assert_array_equal(image.quantize_srgb(lin), [[0, 0, 255]])
