"""Cameras, poses and rays (pure numpy; no I/O, no configuration).

Frames (DESIGN.md sections 1 and 6):
- Camera frame, OpenGL: x right, y up, looking down -z. Poses are camera-to-world matrices
  `camtoworld = [R | c]` [3, 4]: column j of R is camera axis j in world coordinates, c is the
  camera centre in world units.
- COLMAP/OpenCV camera frame: x right, y down, looking down +z; its poses are world-to-camera.
  The two camera frames differ by diag(1, -1, -1).
- Pixel coordinates (x, y): x along image columns, y along rows going down the image, the pixel
  of column i and row j covering [i, i + 1) x [j, j + 1), so its centre is (i + 0.5, j + 0.5)
  (the COLMAP convention; Blender's cx = W / 2 is the image centre in it).

Notation: fx, fy focal lengths and cx, cy principal point in pixels; distortion is OpenCV's
(k1, k2, p1, p2) acting on normalised image coordinates; d a ray direction whose camera-frame
z-component is -1, so the ray parameter t is depth along the optical axis; r the radius at t = 1
of the cone that covers a pixel.
"""

from typing import Any

import cv2
from flax import struct
import numpy as np

Array = Any  # np.ndarray or jax.Array

# Mip-NeRF's cone radius: the std of a uniform pixel footprint, 1/sqrt(12), times 2.
_RADIUS_PER_PIXEL = 2.0 / np.sqrt(12.0)
_OPENCV_FROM_OPENGL = np.diag([1.0, -1.0, -1.0])
# Run OpenCV's iterative undistortion to convergence rather than its default 5 iterations.
_UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@struct.dataclass
class Rays:
  """A bundle of rays, one per pixel; every leaf has the same leading shape [...].

  Attributes:
    origins: [..., 3] world-space ray origins (camera centres).
    directions: [..., 3] world-space directions, not normalised: camera-frame z is -1, so the
      ray parameter t is depth.
    viewdirs: [..., 3] unit-length `directions`.
    radii: [..., 1] radius at t = 1 of the cone covering the pixel (2/sqrt(12) * pixel size).
    near: [..., 1] depth where rendering starts.
    far: [..., 1] depth where rendering stops.
    cam_rotation: [..., 3, 3] camera-to-world rotation R of the ray's camera (its columns are the
      camera's x, y, z axes in world coordinates): the lens plane and the motion frame.
    lens: [..., 2] thin-lens parameters (F, A) in scene units, or None where no lens filter is
      used (internal/filters.py).
    motion: [..., 6] camera twist per exposure xi = (omega, v), camera frame, or None where no
      motion filter is used.
  """
  origins: Array
  directions: Array
  viewdirs: Array
  radii: Array
  near: Array
  far: Array
  cam_rotation: Array | None = None
  lens: Array | None = None
  motion: Array | None = None


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
  """The pinhole matrix K [3, 3] mapping OpenCV camera coordinates to homogeneous pixels."""
  return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _camera_directions_at(
    pixels: np.ndarray, fx: float, fy: float, cx: float, cy: float,
    distortion: Array | None = None) -> np.ndarray:
  """Camera-frame (OpenGL) directions with z = -1 through pixel coordinates [..., 2] (x, y).

  With `distortion` (OpenCV k1, k2, p1, p2) the pixels are undistorted by `cv2.undistortPoints`
  run to convergence.
  """
  pixels = np.asarray(pixels, np.float64)
  if distortion is None or not np.any(np.asarray(distortion)):
    x_cv = (pixels[..., 0] - cx) / fx
    y_cv = (pixels[..., 1] - cy) / fy
  else:
    normalised = cv2.undistortPoints(
        pixels.reshape(-1, 1, 2), intrinsic_matrix(fx, fy, cx, cy),
        np.asarray(distortion, np.float64), R=np.eye(3), P=np.eye(3),
        criteria=_UNDISTORT_CRITERIA).reshape(pixels.shape)
    x_cv, y_cv = normalised[..., 0], normalised[..., 1]
  return np.stack([x_cv, -y_cv, -np.ones_like(x_cv)], axis=-1)


def _pixel_grid(width: int, height: int) -> np.ndarray:
  """Pixel-centre coordinates [H, W, 2] (x, y): x = i + 0.5 for column i, y = j + 0.5 for row j."""
  x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing='xy')
  return np.stack([x, y], axis=-1)


def pixel_directions_camera(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float,
    distortion: Array | None = None) -> np.ndarray:
  """Camera-frame (OpenGL) directions [H, W, 3] through the pixel centres, with z = -1.

  Args:
    width, height: image size in pixels.
    fx, fy, cx, cy: intrinsics in pixels.
    distortion: optional [4] OpenCV (k1, k2, p1, p2); undistorted with `cv2.undistortPoints`.

  Returns:
    [H, W, 3] float64; row j of the result is image row j (top row first).
  """
  return _camera_directions_at(_pixel_grid(width, height), fx, fy, cx, cy, distortion)


def pixel_radii_camera(
    width: int, height: int, fx: float, fy: float, cx: float, cy: float,
    distortion: Array | None = None) -> np.ndarray:
  """Cone radii [H, W, 1] at t = 1 of every pixel, from the size of its footprint at depth 1.

  The footprint's width (height) is the distance between the directions through the middles of
  the pixel's left and right (top and bottom) edges, i.e. the distance between neighbouring pixel
  directions, so lens distortion is accounted for. The radius is 2/sqrt(12) times the geometric
  mean of width and height: 2/sqrt(12)/sqrt(fx fy) for a pinhole camera.
  """
  centres = _pixel_grid(width, height)
  half_x, half_y = np.array([0.5, 0.0]), np.array([0.0, 0.5])

  def at(pixels):
    return _camera_directions_at(pixels, fx, fy, cx, cy, distortion)

  size_x = np.linalg.norm(at(centres + half_x) - at(centres - half_x), axis=-1)
  size_y = np.linalg.norm(at(centres + half_y) - at(centres - half_y), axis=-1)
  return _RADIUS_PER_PIXEL * np.sqrt(size_x * size_y)[..., None]


def pixel_rays(
    camtoworld: Array, fx: float, fy: float, cx: float, cy: float, width: int, height: int,
    near: float, far: float, distortion: Array | None = None) -> Rays:
  """The chief rays of every pixel of one camera.

  Args:
    camtoworld: [3, 4] (or [4, 4]) OpenGL camera-to-world pose.
    fx, fy, cx, cy: intrinsics in pixels.
    width, height: image size in pixels.
    near, far: depth range of the rays, in world units.
    distortion: optional [4] OpenCV (k1, k2, p1, p2).

  Returns:
    Rays with float32 numpy leaves of shape [H, W, ...].
  """
  camtoworld = np.asarray(camtoworld, np.float64)
  rotation, centre = camtoworld[:3, :3], camtoworld[:3, 3]
  directions = pixel_directions_camera(width, height, fx, fy, cx, cy, distortion) @ rotation.T
  radii = pixel_radii_camera(width, height, fx, fy, cx, cy, distortion)
  shape = directions.shape[:-1]

  def f32(x):
    return np.ascontiguousarray(x, dtype=np.float32)

  return Rays(
      origins=f32(np.broadcast_to(centre, directions.shape)),
      directions=f32(directions),
      viewdirs=f32(directions / np.linalg.norm(directions, axis=-1, keepdims=True)),
      radii=f32(radii),
      near=f32(np.full(shape + (1,), near)),
      far=f32(np.full(shape + (1,), far)),
      cam_rotation=f32(np.broadcast_to(rotation, shape + (3, 3))))


def project_points(
    points_world: Array, camtoworld: Array, fx: float, fy: float, cx: float,
    cy: float) -> np.ndarray:
  """Pinhole projection of world points [..., 3] to pixel coordinates [..., 2] (x, y).

  The inverse of `pixel_directions_camera` without distortion: a point at any depth along the
  direction through a pixel centre projects to that centre.
  """
  camtoworld = np.asarray(camtoworld, np.float64)
  rotation, centre = camtoworld[:3, :3], camtoworld[:3, 3]
  points_camera = (np.asarray(points_world, np.float64) - centre) @ rotation  # R^T (p - c).
  depth = -points_camera[..., 2]
  x = fx * points_camera[..., 0] / depth + cx
  y = -fy * points_camera[..., 1] / depth + cy
  return np.stack([x, y], axis=-1)


def opencv_to_opengl_camtoworld(world_to_camera_opencv: Array) -> np.ndarray:
  """COLMAP/OpenCV world-to-camera [3, 4] or [4, 4] -> OpenGL camera-to-world [3, 4]."""
  world_to_camera = np.asarray(world_to_camera_opencv, np.float64)
  rotation, translation = world_to_camera[:3, :3], world_to_camera[:3, 3]
  centre = -rotation.T @ translation
  return np.concatenate([rotation.T @ _OPENCV_FROM_OPENGL, centre[:, None]], axis=1)


def opengl_to_opencv_world_to_camera(camtoworld: Array) -> np.ndarray:
  """OpenGL camera-to-world [3, 4] or [4, 4] -> OpenCV world-to-camera [3, 4] (for COLMAP)."""
  camtoworld = np.asarray(camtoworld, np.float64)
  rotation = camtoworld[:3, :3] @ _OPENCV_FROM_OPENGL  # OpenCV camera axes in world coordinates.
  centre = camtoworld[:3, 3]
  return np.concatenate([rotation.T, (-rotation.T @ centre)[:, None]], axis=1)


def look_at(position: Array, target: Array, up: Array) -> np.ndarray:
  """OpenGL camera-to-world [3, 4] of a camera at `position` [3] looking at `target` [3].

  The camera's y axis is the component of `up` [3] perpendicular to the viewing direction.
  """
  position = np.asarray(position, np.float64)
  backward = position - np.asarray(target, np.float64)
  backward /= np.linalg.norm(backward)
  right = np.cross(np.asarray(up, np.float64), backward)
  right /= np.linalg.norm(right)
  camera_up = np.cross(backward, right)
  return np.stack([right, camera_up, backward, position], axis=1)


def focus_point(camtoworlds: Array) -> np.ndarray:
  """The point [3] nearest, in least squares, to the optical axes of all cameras [N, 3, 4].

  Minimises sum_i |(I - a_i a_i^T)(p - c_i)|^2 over p, for centres c_i and unit axes a_i. When the
  axes are (nearly) parallel the problem is degenerate along them; a tiny pull towards the mean
  centre (weight 1e-6 relative) keeps the answer finite and otherwise changes nothing measurable.
  """
  camtoworlds = np.asarray(camtoworlds, np.float64)
  axes = -camtoworlds[:, :3, 2]
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  centres = camtoworlds[:, :3, 3]
  projectors = np.eye(3) - axes[:, :, None] * axes[:, None, :]  # [N, 3, 3]
  regulariser = 1e-6 * len(camtoworlds)
  lhs = projectors.sum(0) + regulariser * np.eye(3)
  rhs = (projectors @ centres[:, :, None]).sum(0)[:, 0] + regulariser * centres.mean(0)
  return np.linalg.solve(lhs, rhs)


def view_balance_weights(camtoworlds: Array, block_rows: int = 1024) -> np.ndarray:
  """Probabilities [N] of drawing each of N cameras [N, 3, 4] so that sparsely placed viewpoints
  get more training rays than crowded ones.

  Each camera's weight is inversely proportional to the Gaussian kernel density, at its optical
  axis, of all cameras' axes (unit vectors, the angle between two axes as the distance), with a
  bandwidth twice the median angle from a camera to its nearest neighbour: scale-free, and the
  same for every camera of an evenly spread rig (whose weights are then equal). The bandwidth
  follows the crowded cameras, so a dense cluster is evened out only at that scale (20 cameras
  in a 20-degree arc weigh under 1/2.5 of 4 spread over the rest of the ring, not 1/5). On the
  bundled scene (cameras uniform in elevation) the lowest 15% of the cameras get 27% of the
  weight. One camera: weight 1.

  The N x N angles are taken `block_rows` cameras at a time (memory O(block_rows N), so a
  capture of tens of thousands of images fits).
  """
  axes = -np.asarray(camtoworlds, np.float64)[:, :3, 2]
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  if len(axes) == 1:
    return np.ones(1)
  blocks = [slice(start, start + block_rows) for start in range(0, len(axes), block_rows)]
  cosines_from = lambda rows: np.clip(axes[rows] @ axes.T, -1.0, 1.0)  # [B, N]
  # The nearest neighbour has the second largest cosine of each row (the largest is the
  # camera's own, 1); arccos is decreasing, so only those B cosines need it. Copied out of its
  # block: a view would keep the whole [B, N] block alive.
  nearest = np.arccos(np.concatenate([np.partition(cosines_from(rows), -2, axis=1)[:, -2].copy()
                                      for rows in blocks]))
  angles_from = lambda rows: np.arccos(cosines_from(rows))
  # Duplicate cameras have a nearest angle of 0; a floor keeps the bandwidth positive.
  bandwidth = max(2 * float(np.median(nearest)), 1e-6)
  density = np.concatenate([np.exp(-0.5 * (angles_from(rows) / bandwidth) ** 2).sum(axis=1)
                            for rows in blocks])
  weights = 1 / density
  return weights / weights.sum()


def _perpendicular(a: np.ndarray) -> np.ndarray:
  """Some unit vector [3] perpendicular to a [3]."""
  perpendicular = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
  return perpendicular / np.linalg.norm(perpendicular)


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """The smallest rotation [3, 3] taking unit vector a [3] to unit vector b [3]."""
  axis = np.cross(a, b)
  sin, cos = np.linalg.norm(axis), float(np.dot(a, b))
  if sin < 1e-12:
    if cos > 0:
      return np.eye(3)
    # Half turn about any axis perpendicular to a.
    perpendicular = _perpendicular(a)
    return 2 * np.outer(perpendicular, perpendicular) - np.eye(3)
  axis /= sin
  cross = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
  return np.eye(3) + sin * cross + (1 - cos) * cross @ cross


def normalize_360_poses(camtoworlds: Array) -> tuple[np.ndarray, np.ndarray, float]:
  """Recentres, levels and rescales the poses of an inward-facing (360 degree) capture.

  With `centre` the `focus_point` of the cameras and `R_align` the smallest rotation taking the
  mean camera up axis (camera +y) to world +z, points map as `x_norm = scale R_align (x - centre)`,
  where `scale` puts every camera centre inside the cube [-1, 1]^3 (the largest centre coordinate
  becomes 1). Depths, near/far and focus depths in dataset units multiply by `scale`.

  Args:
    camtoworlds: [N, 3, 4] OpenGL camera-to-world poses in dataset units.

  Returns:
    camtoworlds_normalized: [N, 3, 4] poses in the normalised frame (rotations stay orthonormal).
    transform: [4, 4] maps homogeneous dataset points into the normalised frame (scale included).
    scale: normalised length per dataset length.
  """
  camtoworlds = np.asarray(camtoworlds, np.float64)
  centre = focus_point(camtoworlds)
  mean_up = camtoworlds[:, :3, 1].mean(0)
  rotation = _rotation_between(mean_up / np.linalg.norm(mean_up), np.array([0.0, 0.0, 1.0]))
  centres = (camtoworlds[:, :3, 3] - centre) @ rotation.T
  scale = 1.0 / max(float(np.abs(centres).max()), 1e-12)
  transform = np.eye(4)
  transform[:3, :3] = scale * rotation
  transform[:3, 3] = -scale * rotation @ centre
  return transform_poses(transform, camtoworlds), transform, scale


def transform_poses(transform: Array, camtoworlds: Array) -> np.ndarray:
  """Moves poses [N, 3, 4] by a similarity `transform` [4, 4] (rotation, translation, scale).

  Camera centres map as points; camera axes are rotated but keep unit length, so a depth t in
  the old frame is a depth (scale * t) in the new one.
  """
  transform = np.asarray(transform, np.float64)
  camtoworlds = np.asarray(camtoworlds, np.float64)
  scale = np.cbrt(np.linalg.det(transform[:3, :3]))
  rotation = transform[:3, :3] / scale
  centres = camtoworlds[:, :3, 3] @ transform[:3, :3].T + transform[:3, 3]
  return np.concatenate([rotation @ camtoworlds[:, :3, :3], centres[:, :, None]], axis=2)


def orbit_path(
    camtoworlds: Array, n_frames: int, center: Array | None = None,
    up: Array | None = None) -> np.ndarray:
  """A circle of cameras around the scene, all looking at its centre (for render videos).

  The circle lies in a plane perpendicular to `up`, at the cameras' mean height above `center` and
  their mean distance from the `up` axis through it; it starts at the first camera's azimuth.

  Args:
    camtoworlds: [N, 3, 4] OpenGL poses the path is fitted to.
    n_frames: number of poses on the path (the last one stops short of the first).
    center: [3] point looked at; default the cameras' `focus_point`.
    up: [3] axis of the orbit; default the mean camera up axis.

  Returns:
    [n_frames, 3, 4] OpenGL camera-to-world poses.
  """
  camtoworlds = np.asarray(camtoworlds, np.float64)
  center = focus_point(camtoworlds) if center is None else np.asarray(center, np.float64)
  up = camtoworlds[:, :3, 1].mean(0) if up is None else np.asarray(up, np.float64)
  up = up / np.linalg.norm(up)
  offsets = camtoworlds[:, :3, 3] - center
  heights = offsets @ up
  horizontal = offsets - heights[:, None] * up
  radius = float(np.linalg.norm(horizontal, axis=-1).mean())
  # The first camera's azimuth sets the orbit's in-plane basis (e1, e2).
  first = np.linalg.norm(horizontal[0])
  e1 = horizontal[0] / first if first > 1e-12 else _perpendicular(up)
  e2 = np.cross(up, e1)
  angles = 2 * np.pi * np.arange(n_frames) / n_frames
  positions = (center + heights.mean() * up
               + radius * (np.cos(angles)[:, None] * e1 + np.sin(angles)[:, None] * e2))
  return np.stack([look_at(p, center, up) for p in positions])
