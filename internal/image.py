"""Colour transfer curves and image metrics.

Conventions: images are float arrays [..., H, W, 3] with values in [0, 1]. "Linear" means linear
radiance (what volume rendering accumulates); "sRGB" means the encoded values stored in PNGs.
Metrics (DESIGN.md section 7) are computed on 8-bit sRGB images: `quantize_srgb` first.
The colour curves work on numpy and jax arrays alike; the metrics are numpy.
"""

from typing import Any

import cv2
import jax.numpy as jnp
import numpy as np

Array = Any  # np.ndarray or jax.Array

_SRGB_THRESHOLD_LINEAR = 0.0031308
_SRGB_THRESHOLD_ENCODED = 0.04045


def _xnp(x: Array):
  return np if isinstance(x, (np.ndarray, float, int)) else jnp


def linear_to_srgb(linear: Array) -> Array:
  """Encodes linear radiance with the exact piecewise sRGB curve (IEC 61966-2-1)."""
  xnp = _xnp(linear)
  eps = xnp.finfo(xnp.float32).eps
  small = 12.92 * linear
  # The max() keeps the power's gradient finite where the other branch is selected.
  large = 1.055 * xnp.maximum(linear, eps) ** (1 / 2.4) - 0.055
  return xnp.where(linear <= _SRGB_THRESHOLD_LINEAR, small, large)


def srgb_to_linear(srgb: Array) -> Array:
  """Decodes sRGB values to linear radiance (inverse of `linear_to_srgb`)."""
  xnp = _xnp(srgb)
  eps = xnp.finfo(xnp.float32).eps
  small = srgb / 12.92
  large = ((xnp.maximum(srgb, eps) + 0.055) / 1.055) ** 2.4
  return xnp.where(srgb <= _SRGB_THRESHOLD_ENCODED, small, large)


def clipped_srgb(linear: np.ndarray) -> np.ndarray:
  """Linear radiance [..., 3] clipped to [0, 1] and sRGB-encoded, float64 (unquantised)."""
  return linear_to_srgb(np.clip(np.asarray(linear, np.float64), 0.0, 1.0))


def quantize_unit(values: np.ndarray) -> np.ndarray:
  """Values in [0, 1] (clipped) -> uint8 0..255, rounded."""
  return np.round(np.clip(values, 0.0, 1.0) * 255.0).astype(np.uint8)


def quantize_srgb(linear: np.ndarray) -> np.ndarray:
  """Linear radiance [..., 3] -> 8-bit sRGB as uint8, the form images are judged in."""
  return quantize_unit(clipped_srgb(linear))


def mse_to_psnr(mse: Array) -> Array:
  """PSNR in dB for signals in [0, 1]."""
  return -10.0 / np.log(10.0) * _xnp(mse).log(mse)


def psnr(image: np.ndarray, reference: np.ndarray) -> float:
  """PSNR in dB between two uint8 images (or floats in [0, 1])."""
  a, b = _as_unit_float(image), _as_unit_float(reference)
  return float(mse_to_psnr(np.mean((a - b) ** 2)))


def ssim(image: np.ndarray, reference: np.ndarray) -> float:
  """Mean SSIM (Wang et al. 2004) of two [H, W, 3] images, averaged over channels.

  Gaussian window of std 1.5 truncated at 11x11, K1 = 0.01, K2 = 0.03, data range 1, population
  (not sample) statistics, and only windows that lie fully inside the image: the settings of
  `skimage.metrics.structural_similarity(..., gaussian_weights=True, sigma=1.5,
  use_sample_covariance=False, data_range=1)`, which tests check it against.
  """
  a, b = _as_unit_float(image), _as_unit_float(reference)
  c1, c2 = 0.01**2, 0.03**2

  def blur(x):
    return cv2.GaussianBlur(x, (11, 11), 1.5, borderType=cv2.BORDER_REFLECT)

  mu_a, mu_b = blur(a), blur(b)
  var_a = blur(a * a) - mu_a**2
  var_b = blur(b * b) - mu_b**2
  cov = blur(a * b) - mu_a * mu_b
  ssim_map = ((2 * mu_a * mu_b + c1) * (2 * cov + c2)) / (
      (mu_a**2 + mu_b**2 + c1) * (var_a + var_b + c2))
  crop = 5  # Half the window: border windows would read reflected pixels.
  if min(ssim_map.shape[:2]) <= 2 * crop:  # Images under 11 pixels: every window is partial.
    return float(np.mean(ssim_map))
  return float(np.mean(ssim_map[crop:-crop, crop:-crop]))


def _as_unit_float(image: np.ndarray) -> np.ndarray:
  image = np.asarray(image)
  if image.dtype == np.uint8:
    return image.astype(np.float64) / 255.0
  return image.astype(np.float64)
