"""Tests for internal/camera_utils.py: pixel rays, projections, pose conventions, normalisation."""

import tracemalloc

import cv2
import hypothesis
import numpy as np
import pytest
from hypothesis import strategies as st

from internal import camera_utils

W, H = 9, 7
FX, FY, CX, CY = 11.0, 12.5, 4.5, 3.5  # The principal point is the centre of pixel (4, 3).
DISTORTION = np.array([0.08, -0.03, 0.004, -0.006])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  return q * np.linalg.det(q)


def random_camtoworld(rng: np.random.Generator) -> np.ndarray:
  return np.concatenate([random_rotation(rng), rng.normal(size=(3, 1))], axis=1)


def pixel_centres(width: int, height: int) -> np.ndarray:
  x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
  return np.stack([x, y], -1)


@pytest.mark.parametrize('distortion', [None, DISTORTION])
def test_pixel_directions_have_depth_minus_one(distortion):
  directions = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY, distortion)
  assert directions.shape == (H, W, 3)
  np.testing.assert_array_equal(directions[..., 2], -1.0)


@pytest.mark.parametrize('distortion', [None, DISTORTION])
def test_principal_pixel_maps_to_optical_axis(distortion):
  directions = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY, distortion)
  np.testing.assert_allclose(directions[3, 4], [0.0, 0.0, -1.0], atol=1e-12)


def test_pixel_directions_follow_opengl_axes():
  directions = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY)
  # Column i grows to the right (+x); row j grows down the image (-y in OpenGL).
  assert np.all(np.diff(directions[..., 0], axis=1) > 0)
  assert np.all(np.diff(directions[..., 1], axis=0) < 0)
  np.testing.assert_allclose(directions[0, 0, :2], [(0.5 - CX) / FX, -(0.5 - CY) / FY])


def test_project_points_inverts_pixel_rays():
  rng = np.random.default_rng(0)
  camtoworld = random_camtoworld(rng)
  rays = camera_utils.pixel_rays(camtoworld, FX, FY, CX, CY, W, H, near=0.1, far=10.0)
  depth = rng.uniform(0.5, 5.0, (H, W, 1))
  points = rays.origins.astype(np.float64) + depth * rays.directions
  pixels = camera_utils.project_points(points, camtoworld, FX, FY, CX, CY)
  np.testing.assert_allclose(pixels, pixel_centres(W, H), atol=1e-4)


def test_distorted_pixel_directions_reproject_with_opencv():
  directions = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY, DISTORTION)
  points_opencv = directions.reshape(-1, 3) * np.array([1.0, -1.0, -1.0]) * 2.5  # Depth 2.5.
  pixels, _ = cv2.projectPoints(
      points_opencv, np.zeros(3), np.zeros(3), camera_utils.intrinsic_matrix(FX, FY, CX, CY),
      DISTORTION)
  np.testing.assert_allclose(pixels.reshape(H, W, 2), pixel_centres(W, H), atol=1e-8)


def test_distortion_changes_directions():
  plain = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY)
  distorted = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY, DISTORTION)
  assert np.abs(plain - distorted).max() > 1e-3


def test_pinhole_radii_are_pixel_size_over_sqrt3():
  rays = camera_utils.pixel_rays(np.eye(4)[:3], 10.0, 10.0, CX, CY, W, H, 0.1, 10.0)
  np.testing.assert_allclose(rays.radii, 2 / np.sqrt(12) / 10.0, rtol=1e-6)
  rays = camera_utils.pixel_rays(np.eye(4)[:3], FX, FY, CX, CY, W, H, 0.1, 10.0)
  np.testing.assert_allclose(rays.radii, 2 / np.sqrt(12) / np.sqrt(FX * FY), rtol=1e-6)


def test_distorted_radii_match_neighbouring_direction_spacing():
  radii = camera_utils.pixel_radii_camera(W, H, FX, FY, CX, CY, DISTORTION)[..., 0]
  directions = camera_utils.pixel_directions_camera(W, H, FX, FY, CX, CY, DISTORTION)
  # Interior pixels: central differences of neighbouring directions give the footprint.
  dx = np.linalg.norm(directions[1:-1, 2:] - directions[1:-1, :-2], axis=-1) / 2
  dy = np.linalg.norm(directions[2:, 1:-1] - directions[:-2, 1:-1], axis=-1) / 2
  np.testing.assert_allclose(radii[1:-1, 1:-1], 2 / np.sqrt(12) * np.sqrt(dx * dy), rtol=2e-3)


def test_pixel_rays_shapes_dtypes_and_frames():
  rng = np.random.default_rng(1)
  camtoworld = random_camtoworld(rng)
  rays = camera_utils.pixel_rays(camtoworld, FX, FY, CX, CY, W, H, 0.5, 7.0, DISTORTION)
  for name, size in [('origins', 3), ('directions', 3), ('viewdirs', 3), ('radii', 1),
                     ('near', 1), ('far', 1)]:
    leaf = getattr(rays, name)
    assert leaf.shape == (H, W, size) and leaf.dtype == np.float32, name
  np.testing.assert_allclose(rays.origins, np.broadcast_to(camtoworld[:, 3], (H, W, 3)),
                             rtol=1e-6)
  np.testing.assert_allclose(np.linalg.norm(rays.viewdirs, axis=-1), 1.0, rtol=1e-6)
  # Camera-frame z of every world direction is -1: the dot with the camera's z axis.
  np.testing.assert_allclose(rays.directions @ camtoworld[:, 2], -1.0, rtol=1e-5)
  np.testing.assert_array_equal(rays.near, 0.5)
  np.testing.assert_array_equal(rays.far, 7.0)


@hypothesis.given(st.integers(0, 2**31 - 1))
@hypothesis.settings(max_examples=25, deadline=None)
def test_opencv_opengl_pose_round_trip(seed):
  camtoworld = random_camtoworld(np.random.default_rng(seed))
  world_to_camera = camera_utils.opengl_to_opencv_world_to_camera(camtoworld)
  np.testing.assert_allclose(
      camera_utils.opencv_to_opengl_camtoworld(world_to_camera), camtoworld, atol=1e-12)
  homogeneous = np.concatenate([world_to_camera, [[0, 0, 0, 1]]])
  np.testing.assert_allclose(
      camera_utils.opencv_to_opengl_camtoworld(homogeneous), camtoworld, atol=1e-12)


def test_opencv_world_to_camera_projects_like_project_points():
  rng = np.random.default_rng(2)
  camtoworld = random_camtoworld(rng)
  # Points in front of the OpenGL camera (negative camera z).
  points_camera = np.concatenate([rng.normal(size=(20, 2)), -rng.uniform(1, 4, (20, 1))], 1)
  points = points_camera @ camtoworld[:, :3].T + camtoworld[:, 3]
  world_to_camera = camera_utils.opengl_to_opencv_world_to_camera(camtoworld)
  opencv = points @ world_to_camera[:, :3].T + world_to_camera[:, 3]
  assert np.all(opencv[:, 2] > 0)  # OpenCV looks down +z.
  homogeneous = opencv @ camera_utils.intrinsic_matrix(FX, FY, CX, CY).T
  np.testing.assert_allclose(
      homogeneous[:, :2] / homogeneous[:, 2:],
      camera_utils.project_points(points, camtoworld, FX, FY, CX, CY), atol=1e-9)


def ring_of_cameras(rng: np.random.Generator, target: np.ndarray, n: int = 12):
  """Cameras around `target` in a tilted, scaled world frame, all looking at it."""
  world_from_rig = random_rotation(rng)
  angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
  positions = np.stack([3 * np.cos(angles), 3 * np.sin(angles), 1 + 0.3 * np.sin(3 * angles)], 1)
  poses = [camera_utils.look_at(p, np.zeros(3), [0, 0, 1]) for p in positions]
  poses = np.stack(poses)
  rotated = np.concatenate(
      [world_from_rig @ poses[:, :, :3], (poses[:, :, 3] @ world_from_rig.T)[..., None]], 2)
  rotated[:, :, 3] = 7.0 * rotated[:, :, 3] + target
  return rotated


def test_focus_point_is_where_optical_axes_meet():
  rng = np.random.default_rng(3)
  target = np.array([1.0, -2.0, 0.5])
  np.testing.assert_allclose(
      camera_utils.focus_point(ring_of_cameras(rng, target)), target, atol=1e-5)


def test_normalize_360_poses_centres_levels_and_scales():
  rng = np.random.default_rng(4)
  target = np.array([10.0, -20.0, 5.0])
  poses = ring_of_cameras(rng, target)
  normalized, transform, scale = camera_utils.normalize_360_poses(poses)
  centres = normalized[:, :, 3]
  assert np.abs(centres).max() == pytest.approx(1.0)
  mean_up = normalized[:, :, 1].mean(0)
  np.testing.assert_allclose(mean_up / np.linalg.norm(mean_up), [0, 0, 1], atol=1e-9)
  np.testing.assert_allclose(transform @ np.append(target, 1), [0, 0, 0, 1], atol=1e-5)
  np.testing.assert_allclose(np.linalg.det(transform[:3, :3]), scale**3, rtol=1e-9)
  for pose in normalized:  # Rotations stay orthonormal.
    np.testing.assert_allclose(pose[:, :3].T @ pose[:, :3], np.eye(3), atol=1e-9)


def test_normalize_360_poses_maps_depths_by_scale():
  rng = np.random.default_rng(5)
  poses = ring_of_cameras(rng, np.array([3.0, 1.0, -4.0]))
  normalized, transform, scale = camera_utils.normalize_360_poses(poses)
  depth = 2.7
  for pose, pose_n in zip(poses, normalized):
    on_axis = pose[:, 3] - depth * pose[:, 2]  # Depth `depth` along the optical axis (-z).
    mapped = transform[:3, :3] @ on_axis + transform[:3, 3]
    np.testing.assert_allclose(mapped, pose_n[:, 3] - depth * scale * pose_n[:, 2], atol=1e-9)
  np.testing.assert_allclose(
      camera_utils.transform_poses(transform, poses), normalized, atol=1e-12)


def test_orbit_path_circles_the_centre_looking_at_it():
  rng = np.random.default_rng(6)
  poses, _, _ = camera_utils.normalize_360_poses(ring_of_cameras(rng, np.zeros(3)))
  path = camera_utils.orbit_path(poses, 30)
  assert path.shape == (30, 3, 4)
  centre = camera_utils.focus_point(poses)
  for pose in path:  # The centre projects to the principal point.
    np.testing.assert_allclose(
        camera_utils.project_points(centre, pose, FX, FY, CX, CY), [CX, CY], atol=1e-6)
    np.testing.assert_allclose(pose[:, :3].T @ pose[:, :3], np.eye(3), atol=1e-9)
  offsets = path[:, :, 3] - centre
  heights = offsets[:, 2]
  np.testing.assert_allclose(heights, (poses[:, 2, 3] - centre[2]).mean(), atol=1e-6)
  radii = np.linalg.norm(offsets[:, :2], axis=-1)
  np.testing.assert_allclose(
      radii, np.linalg.norm(poses[:, :2, 3] - centre[:2], axis=-1).mean(), atol=1e-6)


def _cameras_at(elevations, azimuths, radius=4.0):
  positions = radius * np.stack([np.cos(elevations) * np.cos(azimuths),
                                 np.cos(elevations) * np.sin(azimuths), np.sin(elevations)], -1)
  return np.stack([camera_utils.look_at(p, np.zeros(3), [0, 0, 1]) for p in positions])


def test_view_balance_weights_are_equal_for_an_even_ring_and_favour_sparse_cameras():
  ring = _cameras_at(np.full(12, 0.3), np.linspace(0, 2 * np.pi, 12, endpoint=False))
  np.testing.assert_allclose(camera_utils.view_balance_weights(ring), np.full(12, 1 / 12),
                             rtol=1e-9)
  # 20 cameras crowded into a 20-degree arc, 4 spread over the rest of the ring.
  crowded = np.radians(np.linspace(0, 20, 20))
  sparse = np.radians([100.0, 170.0, 240.0, 310.0])
  weights = camera_utils.view_balance_weights(
      _cameras_at(np.full(24, 0.3), np.concatenate([crowded, sparse])))
  assert weights.sum() == pytest.approx(1.0)
  assert weights[20:].min() > 2.5 * weights[:20].max()
  # Uniform in elevation (the bundled scene's sphere): the wide low rings weigh more.
  rng = np.random.default_rng(0)
  elevations = rng.uniform(np.radians(15), np.radians(70), 400)
  weights = camera_utils.view_balance_weights(
      _cameras_at(elevations, rng.uniform(0, 2 * np.pi, 400)))
  low, high = elevations < np.radians(25), elevations > np.radians(60)
  assert weights[low].mean() > 1.5 * weights[high].mean()
  assert camera_utils.view_balance_weights(ring[:1]) == pytest.approx([1.0])
  duplicated = camera_utils.view_balance_weights(np.concatenate([ring, ring[:1]]))
  assert np.all(np.isfinite(duplicated)) and duplicated[0] < duplicated[1]


def test_view_balance_weights_are_the_inverse_kernel_density_of_the_axes():
  rng = np.random.default_rng(5)
  cameras = _cameras_at(rng.uniform(0.1, 1.2, 30), rng.uniform(0, 2 * np.pi, 30))
  axes = -cameras[:, :3, 2]
  angle = lambda a, b: np.arccos(np.clip(np.dot(a, b), -1, 1))
  angles = np.array([[angle(a, b) for b in axes] for a in axes])
  bandwidth = 2 * np.median([sorted(row)[1] for row in angles])
  density = np.array([sum(np.exp(-0.5 * (angles[i, j] / bandwidth) ** 2) for j in range(30))
                      for i in range(30)])
  want = (1 / density) / (1 / density).sum()
  np.testing.assert_allclose(camera_utils.view_balance_weights(cameras), want, rtol=1e-6)
  # Taken 7 cameras at a time (the last block shorter): the same weights.
  np.testing.assert_allclose(camera_utils.view_balance_weights(cameras, block_rows=7), want,
                             rtol=1e-6)


def test_view_balance_weights_of_many_cameras_never_hold_all_their_angles():
  """3000 cameras, 100 rows at a time: the peak of the memory allocated stays under a third
  of the 3000 x 3000 angles' 72 MB (a block kept alive for each row would reach it)."""
  rng = np.random.default_rng(1)
  axes = rng.normal(size=(3000, 3))
  cameras = np.zeros((3000, 3, 4))
  cameras[:, :3, 2] = axes / np.linalg.norm(axes, axis=-1, keepdims=True)
  tracemalloc.start()
  try:
    weights = camera_utils.view_balance_weights(cameras, block_rows=100)
    peak = tracemalloc.get_traced_memory()[1]
  finally:
    tracemalloc.stop()
  assert weights.shape == (3000,) and weights.sum() == pytest.approx(1.0)
  assert peak < 3000**2 * 8 / 3
