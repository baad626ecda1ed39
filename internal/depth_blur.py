"""Post-process blur of a sharp render driven by its rendered depth: the baseline many tools use.

Every pixel of the sharp image is a surface point at its rendered depth t. Under each of K kernel
samples (lens points, or times along the exposure) that point lands somewhere else in the image;
the pixel's linear-RGB colour is splatted there (bilinearly), and each output pixel is the
splatted colour divided by the weight it received (pixels that receive none keep their sharp
colour). Splatting ("scatter") rather than gathering keeps a sharp foreground edge from bleeding
the wrong way; what no post-process can do is show what the sharp view hides (disocclusions at
large blur), or blend the several surfaces a pixel sees (its depth is one number).

Conventions: images [H, W, 3] linear RGB, row 0 at the top; pixel coordinates (x, y) with pixel
centres at (i + 0.5, j + 0.5), x right, y down; camera frame OpenGL (x right, y up, looking down
-z); depth t along the optical axis; F, A and twists in scene units (DESIGN.md sections 3, 4).
Pure numpy, except the exact SE(3) exponential from se3_blur.
"""

import numpy as np

from internal import se3_blur


def fibonacci_lattice(num_points: int) -> np.ndarray:
  """A low-discrepancy point set [K, 2] in the unit square: ((i + 1/2)/K, frac(i (sqrt5-1)/2))."""
  i = np.arange(num_points)
  return np.stack([(i + 0.5) / num_points, np.mod(i * (np.sqrt(5.0) - 1) / 2, 1.0)], axis=-1)


def unit_lens_points(num_points: int, shape: str) -> np.ndarray:
  """Lens points [K, 2] of unit aperture (A = 1), lens-plane coordinates (x right, y up).

  'gaussian': Box-Muller of the lattice, u ~ N(0, I2) (radii rescaled so mean |u|^2 = 2 exactly,
  the second moment the kernel has); 'disk': uniform in the unit disk (radius sqrt of the first
  coordinate, so the second moment per axis is 1/4).
  """
  lattice = fibonacci_lattice(num_points)
  angle = 2 * np.pi * lattice[:, 1]
  if shape == 'gaussian':
    radius = np.sqrt(-2 * np.log1p(-lattice[:, 0]))
    radius *= np.sqrt(2 / np.mean(radius**2))
  elif shape == 'disk':
    radius = np.sqrt(lattice[:, 0])
  else:
    raise ValueError(f'unknown aperture shape {shape!r} (expected gaussian or disk)')
  return radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def pixel_grid(height: int, width: int) -> np.ndarray:
  """Pixel-centre coordinates [H, W, 2] (x, y)."""
  x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing='xy')
  return np.stack([x, y], axis=-1)


def lens_targets(depth: np.ndarray, focus: float, lens_points: np.ndarray, fx: float,
                 fy: float) -> np.ndarray:
  """Where each pixel's surface point is seen through each lens point.

  Through lens point a (camera frame, lens plane) with focus F, the point at depth t on the
  pixel's chief ray is seen along the direction shifted by -a (1/t - 1/F) in normalised image
  coordinates (the ray through a and the in-focus point o + F d is d - a/F).

  Args:
    depth: [H, W] rendered depth t (> 0).
    focus: F > 0.
    lens_points: [K, 2] lens points a (x right, y up), scene units.
    fx, fy: focal lengths in pixels.

  Returns:
    [K, H, W, 2] pixel coordinates (x, y).
  """
  defocus = 1 / np.maximum(depth, 1e-6) - 1 / focus  # [H, W]
  shift_x = -fx * lens_points[:, 0, None, None] * defocus
  shift_y = fy * lens_points[:, 1, None, None] * defocus  # Camera y up, pixel y down.
  grid = pixel_grid(*depth.shape)
  return grid[None] + np.stack([shift_x, shift_y], axis=-1)


def motion_targets(depth: np.ndarray, twist: np.ndarray, intrinsics: np.ndarray,
                   num_times: int) -> np.ndarray:
  """Where each pixel's surface point is seen at `num_times` exposure times (exact exponential).

  The camera is T0 exp(s xi^), s uniform in [-1/2, 1/2] (here the midpoints of `num_times`
  equal bins); a world point with camera-frame coordinates p at s = 0 has coordinates
  exp(-s xi^) p at time s, projected with the pinhole intrinsics.

  Args:
    depth: [H, W] rendered depth t (> 0).
    twist: [6] xi = (omega, v), rotation first, camera frame, per exposure (radians, scene units).
    intrinsics: [4] fx, fy, cx, cy in pixels.
    num_times: K.

  Returns:
    [K, H, W, 2] pixel coordinates (x, y); points that move behind the camera are sent far
    outside the image (they deposit nothing).
  """
  fx, fy, cx, cy = intrinsics
  grid = pixel_grid(*depth.shape)
  directions = np.stack([(grid[..., 0] - cx) / fx, -(grid[..., 1] - cy) / fy,
                         -np.ones(depth.shape)], axis=-1)
  points = depth[..., None] * directions  # [H, W, 3], camera frame.
  times = (np.arange(num_times) + 0.5) / num_times - 0.5
  moves = np.asarray(se3_blur.se3_exp(-times[:, None] * np.asarray(twist)[None]), np.float64)
  moved = np.einsum('kij,hwj->khwi', moves[:, :3, :3], points) + moves[:, None, None, :3, 3]
  z = -moved[..., 2]
  in_front = z > 1e-6
  z = np.where(in_front, z, 1.0)
  x = np.where(in_front, fx * moved[..., 0] / z + cx, -1e6)
  y = np.where(in_front, -fy * moved[..., 1] / z + cy, -1e6)
  return np.stack([x, y], axis=-1)


def splat(rgb: np.ndarray, targets: np.ndarray) -> np.ndarray:
  """Normalised bilinear splatting of every pixel's colour to its K target positions.

  Args:
    rgb: [H, W, 3] linear RGB.
    targets: [K, H, W, 2] pixel coordinates (x, y) per kernel sample.

  Returns:
    [H, W, 3]: the colour splatted into each pixel over the weight splatted into it; pixels that
    receive no weight keep their colour from `rgb`.
  """
  height, width = rgb.shape[:2]
  x = targets[..., 0] - 0.5  # Continuous column / row indices.
  y = targets[..., 1] - 0.5
  x0, y0 = np.floor(x), np.floor(y)
  fx, fy = x - x0, y - y0
  colours = np.broadcast_to(rgb, targets.shape[:1] + rgb.shape)
  weight_sum = np.zeros(height * width)
  colour_sum = np.zeros((3, height * width))
  for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                         (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
    column, row = x0 + dx, y0 + dy
    inside = (column >= 0) & (column < width) & (row >= 0) & (row < height)
    index = (row[inside] * width + column[inside]).astype(np.int64)
    weight_sum += np.bincount(index, weight[inside], minlength=height * width)
    for c in range(3):
      colour_sum[c] += np.bincount(index, weight[inside] * colours[..., c][inside],
                                   minlength=height * width)
  weight_sum = weight_sum.reshape(height, width)
  out = np.moveaxis(colour_sum.reshape(3, height, width), 0, -1)
  received = weight_sum > 1e-8
  return np.where(received[..., None], out / np.where(received, weight_sum, 1.0)[..., None], rgb)
