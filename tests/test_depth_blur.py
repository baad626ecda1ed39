"""The depth-driven post-process baseline: its blur kernels against the closed-form ones."""

import cv2
import numpy as np
import pytest

from internal import depth_blur

SIZE = 65  # Odd, so the impulse sits on the centre pixel.
FOCAL = 80.0


def impulse_response(targets: np.ndarray) -> np.ndarray:
  """The blurred image [H, W] of one white pixel in the centre of a black image."""
  image = np.zeros((SIZE, SIZE, 3))
  image[SIZE // 2, SIZE // 2] = 1.0
  return depth_blur.splat(image, targets)[..., 0]


def spread(response: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
  """Total weight, centroid [2] (x, y) and per-axis variance [2] of an impulse response."""
  grid = depth_blur.pixel_grid(SIZE, SIZE)
  total = response.sum()
  centroid = np.einsum('hw,hwc->c', response, grid) / total
  variance = np.einsum('hw,hwc->c', response, (grid - centroid)**2) / total
  return total, centroid, variance


# Bilinear splatting of uniformly spread sub-pixel positions adds E[f (1 - f)] = 1/6 px^2.
SPLAT_VARIANCE = 1 / 6


@pytest.mark.parametrize('shape,second_moment', [('gaussian', 1.0), ('disk', 0.25)])
def test_lens_blur_of_a_point_has_the_thin_lens_spread(shape, second_moment):
  depth, focus, aperture = 2.0, 4.0, 0.08
  sigma_px = FOCAL * aperture * abs(1 / depth - 1 / focus)  # 3.2 px: the lens point's scale.
  points = aperture * depth_blur.unit_lens_points(1024, shape)
  targets = depth_blur.lens_targets(np.full((SIZE, SIZE), depth), focus, points, FOCAL, FOCAL)
  total, centroid, variance = spread(impulse_response(targets))
  np.testing.assert_allclose(total, 1.0, atol=1e-6)
  np.testing.assert_allclose(centroid, [SIZE / 2, SIZE / 2], atol=0.01)  # A finite point set.
  np.testing.assert_allclose(variance, second_moment * sigma_px**2 + SPLAT_VARIANCE, rtol=0.02)


def test_gaussian_lens_blur_of_a_plane_matches_a_gaussian_blur():
  rng = np.random.default_rng(0)
  texture = cv2.GaussianBlur(rng.uniform(size=(SIZE, SIZE, 3)), (0, 0), 1.0)
  depth, focus, aperture = 2.0, 4.0, 0.08
  sigma_px = FOCAL * aperture * abs(1 / depth - 1 / focus)
  points = aperture * depth_blur.unit_lens_points(1024, 'gaussian')
  targets = depth_blur.lens_targets(np.full((SIZE, SIZE), depth), focus, points, FOCAL, FOCAL)
  ours = depth_blur.splat(texture, targets)
  expected = cv2.GaussianBlur(texture, (0, 0), np.sqrt(sigma_px**2 + SPLAT_VARIANCE))
  interior = slice(16, -16)
  error = np.abs(ours - expected)[interior, interior]
  assert error.max() < 0.01, error.max()
  assert np.abs(texture - expected)[interior, interior].max() > 0.05  # The blur is visible.


def test_in_focus_or_zero_aperture_changes_nothing():
  rng = np.random.default_rng(1)
  texture = rng.uniform(size=(SIZE, SIZE, 3))
  points = 0.1 * depth_blur.unit_lens_points(64, 'disk')
  in_focus = depth_blur.lens_targets(np.full((SIZE, SIZE), 3.0), 3.0, points, FOCAL, FOCAL)
  np.testing.assert_allclose(depth_blur.splat(texture, in_focus), texture, atol=1e-12)
  still = depth_blur.motion_targets(np.full((SIZE, SIZE), 3.0), np.zeros(6),
                                    np.array([FOCAL, FOCAL, SIZE / 2, SIZE / 2]), 16)
  np.testing.assert_allclose(depth_blur.splat(texture, still), texture, atol=1e-9)


def test_translation_blur_of_a_point_is_a_streak_of_the_projected_length():
  depth, shift = 4.0, 0.45  # Streak length FOCAL * shift / depth = 9 px, along x only.
  twist = np.array([0, 0, 0, shift, 0, 0])
  intrinsics = np.array([FOCAL, FOCAL, SIZE / 2, SIZE / 2])
  targets = depth_blur.motion_targets(np.full((SIZE, SIZE), depth), twist, intrinsics, 900)
  total, centroid, variance = spread(impulse_response(targets))
  length = FOCAL * shift / depth
  np.testing.assert_allclose(total, 1.0, atol=1e-6)
  np.testing.assert_allclose(centroid, [SIZE / 2, SIZE / 2], atol=1e-3)
  np.testing.assert_allclose(variance[0], length**2 / 12 + SPLAT_VARIANCE, rtol=0.02)
  assert variance[1] < 1e-9


def test_rotation_about_the_optical_axis_blurs_along_circles():
  # A roll by theta moves a pixel at distance rho from the centre along an arc of length
  # rho theta; a point on the x axis streaks along y.
  theta, rho = 0.2, 20.0
  intrinsics = np.array([FOCAL, FOCAL, SIZE / 2 - rho, SIZE / 2])  # Impulse rho px right of c.
  targets = depth_blur.motion_targets(np.full((SIZE, SIZE), 3.0),
                                      np.array([0, 0, theta, 0, 0, 0]), intrinsics, 900)
  total, _, variance = spread(impulse_response(targets))
  np.testing.assert_allclose(total, 1.0, atol=1e-3)  # The flow is not a pure shift: not exact.
  np.testing.assert_allclose(variance[1], (rho * theta)**2 / 12 + SPLAT_VARIANCE, rtol=0.03)
  assert variance[0] < 0.1 * variance[1]
