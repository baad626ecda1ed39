r"""Renders the "stilllife" synthetic scene (Blender format) and its blur ground truth (Mitsuba 3).

Run from the repository root:

  python -m scripts.make_synthetic_scene --out data/stilllife

Scene. A bounded still life (every surface within radius 1.36 of the origin, world z up): five
textured objects at different distances from the cameras, standing on a textured disk. The
materials are Lambertian, so the light field is view-independent. Lighting is a directional
"sun" plus an unoccluded ambient term, rendered as two passes whose linear radiance is summed:
  - sun pass: `direct` integrator, the sun as the only emitter (a delta light: one deterministic
    shadow ray per sample, so there is no light-sampling noise);
  - ambient pass: `path` integrator with max_depth 1, every surface emitting AMBIENT * albedo
    (the same texture); this is the reflected radiance of an unoccluded uniform ambient light.
The only Monte Carlo noise left is the pixel (box filter) integral at edges and texture
boundaries, and the aperture / exposure integral of the ground truth. There is no environment
light, so rays that miss the scene have alpha 0 (transparent background).

Cameras. Our poses are camera-to-world 4x4 matrices in the OpenGL convention (camera x right,
y up, looking down -z). Mitsuba's sensors look down +z of their local frame, and the image's
top-left pixel sees local direction (+x, +y): local x points to the LEFT of the image, y up.
So a Mitsuba local frame is ours rotated by 180 degrees about y (x -> -x, z -> -z):

  to_world_mitsuba = camtoworld_opengl @ diag(-1, 1, -1, 1).

Pixel (column i, row j) of the output image covers [i, i+1] x [j, j+1], row 0 at the top; a
camera-frame point (x, y, z), z < 0, projects to column u = W/2 + f x/(-z), row v = H/2 - f y/(-z)
(continuous coordinates), f = (W/2) / tan(camera_angle_x/2). tests/test_synthetic_scene.py
checks this on a render.

Images. Mitsuba renders linear RGBA with premultiplied alpha (`hdrfilm`, pixel_format rgba,
box reconstruction filter of one pixel: each pixel is the average over its square). We store
8-bit RGBA PNGs with STRAIGHT alpha and sRGB-encoded colour: rgb = srgb(lin_premult / alpha).
Loaders decode sRGB and composite in linear RGB: lin = lin_rgb*alpha + bg_lin*(1-alpha).

Ground truth (test views only, under gt/, parameters in gt/settings.json). F is depth along the
optical axis, A the aperture, in world units:
  - thinlens_disk: Mitsuba `thinlens` sensor. Its focus plane is perpendicular to the optical
    axis at depth focus_distance (thinlens.cpp: focus_p = near_p * (focus_distance / near_p.z)),
    so focus_distance = F (also checked numerically in the tests); the lens point is uniform in
    the disk of radius aperture_radius = A.
  - gaussian_aperture: average of pinhole renders with the camera centre moved to c + R a,
    a = A (u1, u2, 0) in camera axes, u from a quasi-random Gaussian set, and the principal point
    shifted so that the plane at depth F does not move in the image (see
    `principal_point_offset`).
  - motion: average of pinhole renders at poses T0 exp(s xi^) (internal.se3_blur), s on a
    stratified grid of [-1/2, 1/2], xi = (omega, v) in the camera frame, rotation first.
  - gaussian_aperture_motion (depth of field and camera motion together): the average over
    i = 0..n-1 of pinhole renders where render i first moves the camera, T_i = T0 exp(s_i xi^)
    = [[R_i, c_i], [0, 1]], and then offsets the lens IN THE MOVED CAMERA: centre c_i + R_i a_i,
    a_i = A (u_i1, u_i2, 0), principal point shifted so that the plane at depth F in front of
    T_i does not move in its image (every ray of pixel p passes through c_i + F d_i(p), d_i(p)
    the chief direction of p in T_i, camera-frame z = -1). This is the order of the Monte Carlo
    renderer (internal.filters.perturb_in_order: MotionFilter, perturb_order 0, moves the chief
    ray and the camera axes; LensFilter, perturb_order 1, then draws the lens point in the moved
    camera's lens plane). u_i is lens point i of gaussian_aperture (`gaussian_lens_points`); the
    exposure time of render i is the stratified midpoint number bitrev(i) (`dof_motion_times`:
    the base-2 digit reversal of i; n is a power of 4, so this is a permutation), i.e.
    (u_i1's radial stratum i, time stratum bitrev(i)) is the Hammersley set: every
    radius-stratum x time-stratum elementary box of n cells holds exactly one render, and the
    marginals are exactly those of the gaussian_aperture and motion kinds (A = 0 gives the
    motion kind's set of poses, xi = 0 the gaussian_aperture kind's renders).
    `--only_gt NAMES` renders just the named settings into an existing scene (see `only_gt`).
"""

import argparse
import dataclasses
import json
import math
import os
import shlex
import sys
import tempfile
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import cv2
import numpy as np

from internal import errors

MITSUBA_VARIANT = 'scalar_rgb'  # The llvm variants crash on these machines.

# Shading: radiance = albedo * (AMBIENT + SUN_WEIGHT * max(cos, 0) * visibility).
AMBIENT = 0.35
SUN_WEIGHT = 0.65
SUN_DIRECTION = (-0.45, -0.3, -1.0)  # Direction the light travels (world).

CAMERA_ANGLE_X = 0.6911112070083618  # Blender's default horizontal field of view (radians).
CAMERA_RADIUS = 4.0
ELEVATION_RANGE_DEG = (15.0, 70.0)
BACKGROUND = (1.0, 1.0, 1.0)
FLOOR_RADIUS = 1.25  # World units; the floor is a disk at z = 0.


def _mi():
  """Imports Mitsuba with the scalar_rgb variant (imported lazily: tests skip without it)."""
  import mitsuba as mi  # pylint: disable=g-import-not-at-top
  if mi.variant() != MITSUBA_VARIANT:
    mi.set_variant(MITSUBA_VARIANT)
  return mi


# ------------------------------------------------------------------------------------------------
# Camera math (numpy, OpenGL convention).
# ------------------------------------------------------------------------------------------------

_OPENGL_TO_MITSUBA = np.diag([-1.0, 1.0, -1.0, 1.0])


def opengl_to_mitsuba(camtoworld: np.ndarray) -> np.ndarray:
  """Mitsuba sensor `to_world` for an OpenGL camera-to-world pose.

  Args:
    camtoworld: [4, 4] or [3, 4] camera-to-world matrix, OpenGL axes (x right, y up, -z forward).

  Returns:
    [4, 4] matrix for Mitsuba's sensor `to_world` (local +z forward, +x image-left, +y up).
  """
  c2w = np.eye(4)
  c2w[:3, :] = np.asarray(camtoworld, np.float64)[:3, :]
  return c2w @ _OPENGL_TO_MITSUBA


def focal_px(camera_angle_x: float, width: int) -> float:
  """Focal length in pixels for a horizontal field of view (radians) and image width (px)."""
  return 0.5 * width / math.tan(0.5 * camera_angle_x)


def project_points(camtoworld: np.ndarray, points: np.ndarray, camera_angle_x: float,
                   width: int, height: int) -> Tuple[np.ndarray, np.ndarray]:
  """Pinhole projection of world points into an image, principal point at the image centre.

  Args:
    camtoworld: [4, 4] or [3, 4] OpenGL camera-to-world pose.
    points: [N, 3] world points.
    camera_angle_x: horizontal field of view (radians).
    width: image width (px).
    height: image height (px).

  Returns:
    uv: [N, 2] continuous pixel coordinates (column, row); pixel (i, j) covers [i, i+1) x [j, j+1),
      row 0 at the top.
    depth: [N] depth along the optical axis (positive in front of the camera).
  """
  c2w = np.asarray(camtoworld, np.float64)
  rot, centre = c2w[:3, :3], c2w[:3, 3]
  p_cam = (np.asarray(points, np.float64) - centre) @ rot  # R^T (p - c), row vectors.
  depth = -p_cam[:, 2]
  f = focal_px(camera_angle_x, width)
  u = 0.5 * width + f * p_cam[:, 0] / depth
  v = 0.5 * height - f * p_cam[:, 1] / depth
  return np.stack([u, v], axis=-1), depth


def principal_point_offset(lens_xy: np.ndarray, focus_depth: float, camera_angle_x: float,
                           width: int, height: int) -> Tuple[float, float]:
  """Mitsuba `principal_point_offset_x/y` keeping the plane at depth F fixed for a moved centre.

  A camera moved by a = (a_x, a_y) in its own x/y axes must map pixel p to the ray through the
  chief ray's in-focus point o + F d, i.e. direction d - a/F (camera frame, d_z = -1). Mitsuba's
  offsets (fractions of the image size) shift the ray through pixel (u, v) to normalized
  camera coordinates x/(-z) = (u - W/2 + ox W) / f and y/(-z) = -(v - H/2 + oy H) / f (measured
  with Mitsuba 3.9; checked in tests), hence ox = -a_x f / (F W) and oy = a_y f / (F H).

  Args:
    lens_xy: [2] lens point (a_x, a_y) in camera x/y axes (world units).
    focus_depth: F, depth of the in-focus plane (world units).
    camera_angle_x: horizontal field of view (radians).
    width: image width (px).
    height: image height (px).

  Returns:
    (principal_point_offset_x, principal_point_offset_y) for Mitsuba's perspective sensor.
  """
  f = focal_px(camera_angle_x, width)
  return (float(-lens_xy[0] * f / (focus_depth * width)),
          float(lens_xy[1] * f / (focus_depth * height)))


def look_at_opengl(eye: np.ndarray, target: np.ndarray, up: np.ndarray) -> np.ndarray:
  """OpenGL camera-to-world pose at `eye` looking at `target` with `up` projecting to image up.

  Args:
    eye: [3] camera centre (world).
    target: [3] point on the optical axis (world).
    up: [3] world up direction.

  Returns:
    [4, 4] camera-to-world matrix.
  """
  eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
  z = eye - target
  z /= np.linalg.norm(z)
  x = np.cross(up, z)
  x /= np.linalg.norm(x)
  y = np.cross(z, x)
  c2w = np.eye(4)
  c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = x, y, z, eye
  return c2w


def sample_hemisphere_poses(rng: np.random.Generator, n: int, radius: float = CAMERA_RADIUS,
                            elevation_deg: Tuple[float, float] = ELEVATION_RANGE_DEG
                            ) -> np.ndarray:
  """Cameras on the upper hemisphere looking at the origin, up = +z world.

  Args:
    rng: random generator.
    n: number of poses.
    radius: distance from the origin (world units).
    elevation_deg: (min, max) elevation above the z = 0 plane (degrees), uniform in elevation.

  Returns:
    [n, 4, 4] camera-to-world poses (OpenGL).
  """
  azimuth = rng.uniform(0.0, 2.0 * np.pi, n)
  elevation = np.deg2rad(rng.uniform(*elevation_deg, n))
  eyes = radius * np.stack([np.cos(elevation) * np.cos(azimuth),
                            np.cos(elevation) * np.sin(azimuth), np.sin(elevation)], -1)
  return np.stack([look_at_opengl(e, np.zeros(3), np.array([0.0, 0.0, 1.0])) for e in eyes])


def gaussian_lens_points(n: int) -> np.ndarray:
  """Deterministic 2-D standard-normal point set (Box-Muller of a Fibonacci lattice).

  The radii are rescaled so the set's second moment is exactly 1 per axis (its mean is ~0 by
  symmetry of the lattice), so the averaged image has exactly the intended per-axis variance.

  Args:
    n: number of points (>= 1).

  Returns:
    [n, 2] points u with mean(u u^T) = I (up to the lattice's small off-diagonal terms).
  """
  i = np.arange(n)
  u1 = (i + 0.5) / n
  u2 = np.mod(i * 0.5 * (np.sqrt(5.0) - 1.0), 1.0)
  r = np.sqrt(-2.0 * np.log1p(-u1))
  r *= np.sqrt(2.0 / np.mean(r**2))
  return np.stack([r * np.cos(2 * np.pi * u2), r * np.sin(2 * np.pi * u2)], axis=-1)


def stratified_times(n: int) -> np.ndarray:
  """Midpoints of n equal strata of [-1/2, 1/2] (exposure times s)."""
  return (np.arange(n) + 0.5) / n - 0.5


def bit_reversal_permutation(n: int) -> np.ndarray:
  """The base-2 digit reversal of 0..n-1 over log2(n) bits (n a power of 2): a permutation.

  Raises:
    ValueError: if n is not a power of 2.
  """
  if n < 1 or n & (n - 1):
    raise ValueError(f'bit_reversal_permutation needs a power of 2, got {n}')
  bits = n.bit_length() - 1
  i = np.arange(n)
  out = np.zeros(n, np.int64)
  for k in range(bits):
    out |= ((i >> k) & 1) << (bits - 1 - k)
  return out


def dof_motion_times(n: int) -> np.ndarray:
  """Exposure time of render i of a gaussian_aperture_motion image: stratified_times(n)[bitrev(i)].

  Render i also uses lens point i of `gaussian_lens_points(n)`, whose radius grows with i (its
  first lattice coordinate is (i + 1/2)/n); pairing the time stratum bitrev(i) with it makes
  (radius stratum, time stratum) the Hammersley set, whose elementary boxes of n cells each hold
  one render, and keeps both marginals exactly those of the gaussian_aperture and motion kinds.

  Args:
    n: number of renders, a power of 2 (the generator's --gt_samples is a power of 4).

  Returns:
    [n] times s_i in (-1/2, 1/2), a permutation of `stratified_times(n)`.
  """
  return stratified_times(n)[bit_reversal_permutation(n)]


# ------------------------------------------------------------------------------------------------
# Scene description.
# ------------------------------------------------------------------------------------------------


def _checker(u: np.ndarray, v: np.ndarray, nu: float, nv: float, c0, c1) -> np.ndarray:
  """Checkerboard with nu x nv cells over the unit uv square; [..., 3] linear albedo."""
  odd = (np.floor(u * nu) + np.floor(v * nv)) % 2 == 1
  return np.where(odd[..., None], np.asarray(c1, np.float32), np.asarray(c0, np.float32))


def _uv_grid(res_u: int, res_v: int) -> Tuple[np.ndarray, np.ndarray]:
  """Texel-centre uv coordinates of a [res_v, res_u] bitmap (row = v, column = u)."""
  u = (np.arange(res_u) + 0.5) / res_u
  v = (np.arange(res_v) + 0.5) / res_v
  return np.meshgrid(u, v)


def make_textures() -> Dict[str, np.ndarray]:
  """Procedural linear-albedo bitmaps, [rows (v), cols (u), 3] float32, indexed by uv."""
  tex = {}
  u, v = _uv_grid(512, 256)
  # Sphere uv = (azimuth / 2 pi, polar / pi): 12 x 6 checks, with a soft colour gradient.
  tex['sphere_big'] = _checker(u, v, 12, 6, (0.75, 0.12, 0.08), (0.85, 0.8, 0.6))
  tex['sphere_small'] = _checker(u, v, 10, 5, (0.35, 0.1, 0.55), (0.9, 0.55, 0.1))
  tex['sphere_top'] = _checker(u, v, 8, 4, (0.1, 0.5, 0.55), (0.9, 0.9, 0.85))
  u, v = _uv_grid(256, 256)
  # Cube faces each span the uv square: 4 x 4 checks.
  tex['box'] = _checker(u, v, 4, 4, (0.1, 0.2, 0.7), (0.9, 0.8, 0.2))
  # Cylinder uv = (azimuth / 2 pi, height): 10 stripes around, 5 bands up.
  u, v = _uv_grid(512, 256)
  stripes = _checker(u, v, 10, 1, (0.1, 0.45, 0.15), (0.85, 0.85, 0.8))
  bands = 0.75 + 0.25 * (np.floor(v * 5) % 2)
  tex['cylinder'] = (stripes * bands[..., None]).astype(np.float32)
  tex['cap'] = np.full((4, 4, 3), (0.7, 0.7, 0.65), np.float32)
  # Disk uv = (r, azimuth / 2 pi): a Cartesian checker (cells 0.25 world units) in polar uv.
  u, v = _uv_grid(256, 1024)
  x, y = FLOOR_RADIUS * u * np.cos(2 * np.pi * v), FLOOR_RADIUS * u * np.sin(2 * np.pi * v)
  floor = _checker(x / 0.25, y / 0.25, 1, 1, (0.55, 0.5, 0.45), (0.2, 0.18, 0.16))
  ring = (np.abs(u * FLOOR_RADIUS - 1.1) < 0.04)[..., None]
  tex['floor'] = np.where(ring, np.float32([0.8, 0.25, 0.2]), floor).astype(np.float32)
  return tex



@dataclasses.dataclass(frozen=True)
class SceneObject:
  """One textured shape (world units, world z up).

  kind: 'sphere' (centre, radius = size), 'box' (centre, half edge = size, rotated by yaw_deg
  about world z), 'cylinder' (open side wall from centre up to centre + height z, radius = size),
  'disk' (horizontal, facing +z, centre, radius = size).
  """
  name: str
  kind: str
  texture: str
  centre: Tuple[float, float, float]
  size: float
  height: float = 0.0
  yaw_deg: float = 0.0

  @property
  def reference_point(self) -> Tuple[float, float, float]:
    """The object's centre (for the cylinder, halfway up its axis)."""
    x, y, z = self.centre
    return (x, y, z + 0.5 * self.height)


OBJECTS = (
    SceneObject('floor', 'disk', 'floor', (0.0, 0.0, 0.0), FLOOR_RADIUS),
    SceneObject('sphere_big', 'sphere', 'sphere_big', (0.45, -0.5, 0.4), 0.4),
    SceneObject('sphere_small', 'sphere', 'sphere_small', (-0.45, -0.6, 0.18), 0.18),
    SceneObject('box', 'box', 'box', (-0.55, 0.35, 0.3), 0.3, yaw_deg=25.0),
    SceneObject('sphere_top', 'sphere', 'sphere_top', (-0.55, 0.35, 0.75), 0.15),
    SceneObject('cylinder', 'cylinder', 'cylinder', (0.55, 0.6, 0.0), 0.2, height=0.9),
    SceneObject('cylinder_cap', 'disk', 'cap', (0.55, 0.6, 0.9), 0.2),
)


def mitsuba_shape(mi, obj: SceneObject) -> Dict[str, Any]:
  """Mitsuba shape dict (no bsdf/emitter) for a scene object."""
  transform = mi.ScalarTransform4f()
  if obj.kind == 'sphere':
    return {'type': 'sphere', 'center': list(obj.centre), 'radius': obj.size}
  if obj.kind == 'box':  # Mitsuba's cube spans [-1, 1]^3.
    return {'type': 'cube', 'to_world': transform.translate(list(obj.centre)).rotate(
        [0, 0, 1], obj.yaw_deg).scale(obj.size)}
  if obj.kind == 'cylinder':
    top = [obj.centre[0], obj.centre[1], obj.centre[2] + obj.height]
    return {'type': 'cylinder', 'p0': list(obj.centre), 'p1': top, 'radius': obj.size}
  if obj.kind == 'disk':
    return {'type': 'disk', 'to_world': transform.translate(list(obj.centre)).scale(obj.size)}
  raise ValueError(f'unknown shape kind {obj.kind}')


def surface_points(obj: SceneObject, rng: np.random.Generator, n: int) -> np.ndarray:
  """n random points on a scene object's surface, [n, 3] world."""
  centre = np.asarray(obj.centre, np.float64)
  if obj.kind == 'sphere':
    dirs = rng.normal(size=(n, 3))
    return centre + obj.size * dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
  if obj.kind == 'box':
    p = rng.uniform(-1, 1, (n, 3))
    face = rng.integers(0, 3, n)
    p[np.arange(n), face] = np.sign(p[np.arange(n), face])
    yaw = np.deg2rad(obj.yaw_deg)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    return centre + obj.size * p @ rot.T
  phi = rng.uniform(0, 2 * np.pi, n)
  if obj.kind == 'cylinder':
    ring = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], -1) * obj.size
    return centre + ring + np.outer(rng.uniform(0, obj.height, n), [0, 0, 1])
  if obj.kind == 'disk':
    r = obj.size * np.sqrt(rng.uniform(0, 1, n))
    return centre + np.stack([r * np.cos(phi), r * np.sin(phi), np.zeros(n)], -1)
  raise ValueError(f'unknown shape kind {obj.kind}')


def reference_points() -> Dict[str, List[float]]:
  """Named 3-D reference points (world): the centres of the objects (inside them)."""
  return {o.name: list(o.reference_point) for o in OBJECTS if o.name != 'cylinder_cap'}


def surface_samples(n_per_object: int = 2000, seed: int = 0) -> np.ndarray:
  """Points on all the scene's surfaces, [M, 3] world (for near/far bounds)."""
  rng = np.random.default_rng(seed)
  return np.concatenate([surface_points(o, rng, n_per_object) for o in OBJECTS])


def build_scenes(mi) -> Tuple[Any, Any]:
  """The sun pass and the ambient pass (see the module docstring).

  Args:
    mi: the mitsuba module (scalar_rgb variant set).

  Returns:
    (sun_scene, ambient_scene), Mitsuba scenes without sensors.
  """
  textures = make_textures()

  def bitmap(name, scale=1.0):
    return {'type': 'bitmap', 'bitmap': mi.Bitmap((scale * textures[name]).astype(np.float32)),
            'filter_type': 'bilinear', 'wrap_mode': 'repeat'}

  sun_dir = np.asarray(SUN_DIRECTION) / np.linalg.norm(SUN_DIRECTION)
  # Diffuse radiance = albedo / pi * E cos: E = pi * SUN_WEIGHT gives albedo * SUN_WEIGHT * cos.
  sun = {'type': 'scene', 'integrator': {'type': 'direct', 'emitter_samples': 1,
                                        'bsdf_samples': 0},
         'sun': {'type': 'directional', 'direction': sun_dir.tolist(),
                 'irradiance': {'type': 'rgb', 'value': [np.pi * SUN_WEIGHT] * 3}}}
  ambient = {'type': 'scene', 'integrator': {'type': 'path', 'max_depth': 1}}
  for obj in OBJECTS:
    sun[obj.name] = dict(mitsuba_shape(mi, obj), bsdf={'type': 'diffuse',
                                              'reflectance': bitmap(obj.texture)})
    ambient[obj.name] = dict(mitsuba_shape(mi, obj),
                             bsdf={'type': 'diffuse', 'reflectance': {'type': 'rgb',
                                                                      'value': 0.0}},
                             emitter={'type': 'area', 'radiance': bitmap(obj.texture, AMBIENT)})
  return mi.load_dict(sun), mi.load_dict(ambient)


# ------------------------------------------------------------------------------------------------
# Sensors and rendering.
# ------------------------------------------------------------------------------------------------


def make_sensor(mi, camtoworld: np.ndarray, width: int, height: int, spp: int,
                camera_angle_x: float = CAMERA_ANGLE_X, aperture_radius: float = 0.0,
                focus_depth: Optional[float] = None,
                principal_offset: Tuple[float, float] = (0.0, 0.0)):
  """A Mitsuba sensor for an OpenGL pose: pinhole (`perspective`) or disk lens (`thinlens`).

  Args:
    mi: the mitsuba module.
    camtoworld: [4, 4] or [3, 4] OpenGL camera-to-world pose.
    width: image width (px).
    height: image height (px).
    spp: samples per pixel.
    camera_angle_x: horizontal field of view (radians).
    aperture_radius: A > 0 gives a `thinlens` sensor with a disk aperture of radius A.
    focus_depth: F, depth of the in-focus plane (thinlens only).
    principal_offset: Mitsuba principal_point_offset_x/y (perspective only).

  Returns:
    A Mitsuba sensor with a box-filtered RGBA float32 film and a low-discrepancy sampler.
  """
  sensor = {
      'fov': math.degrees(camera_angle_x), 'fov_axis': 'x',
      'to_world': mi.ScalarTransform4f(opengl_to_mitsuba(camtoworld).tolist()),
      'film': {'type': 'hdrfilm', 'width': width, 'height': height, 'pixel_format': 'rgba',
               'component_format': 'float32', 'rfilter': {'type': 'box'}},
      'sampler': {'type': 'ldsampler', 'sample_count': spp},
  }
  if aperture_radius > 0:
    sensor.update(type='thinlens', aperture_radius=aperture_radius, focus_distance=focus_depth)
  else:
    sensor.update(type='perspective', principal_point_offset_x=principal_offset[0],
                  principal_point_offset_y=principal_offset[1])
  return mi.load_dict(sensor)


def derive_seed(*keys: int) -> int:
  """A well-mixed sampler seed in [0, 2^30) from integer keys (run seed, image index, ...)."""
  return int(np.random.SeedSequence(list(keys)).generate_state(1)[0] % (1 << 30))


def render_rgba(mi, scenes: Sequence[Any], sensor, spp: int, seed: int) -> np.ndarray:
  """Linear premultiplied RGBA of the sum of the passes.

  Args:
    mi: the mitsuba module.
    scenes: the passes (their radiance adds up; alpha is averaged).
    sensor: Mitsuba sensor.
    spp: samples per pixel.
    seed: sampler seed in [0, 2^30) (each pass gets a different one).

  Returns:
    [H, W, 4] float64: premultiplied linear RGB and alpha (coverage) in [0, 1].
  """
  out = 0.0
  for k, scene in enumerate(scenes):
    img = np.array(mi.render(scene, sensor=sensor, spp=spp, seed=seed * len(scenes) + k),
                   np.float64)
    out = out + img
  out[..., 3] /= len(scenes)
  return out


def srgb_encode(lin: np.ndarray) -> np.ndarray:
  """Linear RGB in [0, 1] -> sRGB-encoded values in [0, 1] (IEC 61966-2-1)."""
  lin = np.clip(lin, 0.0, 1.0)
  return np.where(lin <= 0.0031308, 12.92 * lin, 1.055 * np.power(lin, 1 / 2.4) - 0.055)


def srgb_decode(srgb: np.ndarray) -> np.ndarray:
  """sRGB-encoded values in [0, 1] -> linear RGB."""
  srgb = np.asarray(srgb, np.float64)
  return np.where(srgb <= 0.04045, srgb / 12.92, np.power((srgb + 0.055) / 1.055, 2.4))


def to_rgba8(premult: np.ndarray) -> np.ndarray:
  """Linear premultiplied RGBA -> 8-bit straight-alpha RGBA with sRGB-encoded colour.

  Args:
    premult: [H, W, 4] linear premultiplied RGBA.

  Returns:
    [H, W, 4] uint8, colour un-premultiplied where alpha > 0 (0 elsewhere), then sRGB-encoded.
  """
  alpha = np.clip(premult[..., 3:], 0.0, 1.0)
  rgb = np.where(alpha > 0, premult[..., :3] / np.maximum(alpha, 1e-12), 0.0)
  out = np.concatenate([srgb_encode(rgb), alpha], axis=-1)
  return np.round(out * 255.0).astype(np.uint8)


def composite_srgb8(rgba8: np.ndarray, background=BACKGROUND) -> np.ndarray:
  """What a loader sees: decode, composite in linear RGB over `background`, re-encode to 8 bit."""
  alpha = rgba8[..., 3:] / 255.0
  lin = srgb_decode(rgba8[..., :3] / 255.0) * alpha + np.asarray(background) * (1 - alpha)
  return np.round(srgb_encode(lin) * 255.0).astype(np.uint8)


def psnr8(a: np.ndarray, b: np.ndarray) -> float:
  """PSNR (dB) between two 8-bit images."""
  mse = np.mean((a.astype(np.float64) - b.astype(np.float64))**2)
  return float('inf') if mse == 0 else float(10 * np.log10(255.0**2 / mse))


# ------------------------------------------------------------------------------------------------
# Atomic output.
# ------------------------------------------------------------------------------------------------


def _write_bytes_atomic(path: str, data: bytes) -> None:
  """Writes `data` to a temporary file next to `path`, then renames it over `path`."""
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix='.tmp_', suffix=os.path.basename(path))
  try:
    with os.fdopen(fd, 'wb') as f:
      f.write(data)
    os.replace(tmp, path)
  except BaseException:
    if os.path.exists(tmp):
      os.remove(tmp)
    raise


def write_png_atomic(path: str, rgba8: np.ndarray) -> None:
  """Writes an [H, W, 4] uint8 RGBA image as PNG (cv2 wants BGRA)."""
  ok, buf = cv2.imencode('.png', np.ascontiguousarray(rgba8[..., [2, 1, 0, 3]]))
  if not ok:
    raise RuntimeError(f'PNG encoding failed for {path}')
  _write_bytes_atomic(path, buf.tobytes())


def write_json_atomic(path: str, obj: Any) -> None:
  """Writes `obj` as indented JSON."""
  _write_bytes_atomic(path, (json.dumps(obj, indent=2) + '\n').encode())


# ------------------------------------------------------------------------------------------------
# Ground-truth settings.
# ------------------------------------------------------------------------------------------------


def _moved_poses(camtoworld: np.ndarray, xi: np.ndarray, s: np.ndarray) -> np.ndarray:
  """T0 exp(s xi^) for each s, float64: [len(s), 4, 4]."""
  import jax  # pylint: disable=g-import-not-at-top
  from internal import se3_blur  # pylint: disable=g-import-not-at-top
  with jax.enable_x64(True):
    return np.asarray(se3_blur.apply_camera_motion(
        np.asarray(camtoworld, np.float64), np.asarray(xi, np.float64), np.asarray(s)))


def _test_view_depths(test_poses: np.ndarray, camera_angle_x: float, width: int,
                      height: int) -> Tuple[float, float]:
  """Median over test views of the nearest and farthest in-view reference-point depths."""
  pts = np.array(list(reference_points().values()))
  near, far = [], []
  for c2w in test_poses:
    uv, depth = project_points(c2w, pts, camera_angle_x, width, height)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < width) & (uv[:, 1] >= 0) & (uv[:, 1] < height)
    depth = depth[inside] if inside.any() else depth
    near.append(depth.min())
    far.append(depth.max())
  return float(np.median(near)), float(np.median(far))


def motion_streak_px(test_poses: np.ndarray, xi: np.ndarray, camera_angle_x: float,
                     width: int, height: int) -> Tuple[float, float]:
  """Image distance travelled by the reference points from s = -1/2 to s = 1/2 (px).

  Returns:
    (median, max) over test views and in-view reference points, measured at `width`.
  """
  pts = np.array(list(reference_points().values()))
  lengths = []
  for c2w in test_poses:
    start, end = _moved_poses(c2w, xi, np.array([-0.5, 0.5]))
    uv0, _ = project_points(start, pts, camera_angle_x, width, height)
    uv1, _ = project_points(end, pts, camera_angle_x, width, height)
    lengths.append(np.linalg.norm(uv1 - uv0, axis=-1))
  lengths = np.concatenate(lengths)
  return float(np.median(lengths)), float(np.max(lengths))


# Disk blur-circle diameters (px, at the default 64 px width) for the three apertures: the blur of
# the farthest reference point when focused on the nearest, and vice versa.
TARGET_BLUR_PX = (0.5, 1.5, 4.5)
# Motion twists [wx, wy, wz, vx, vy, vz] per exposure, camera frame (OpenGL axes).
MOTION_TWISTS = {
    'slight_translation': [0.0, 0.0, 0.0, 0.022, 0.0, 0.0],
    'strong_translation': [0.0, 0.0, 0.0, 0.16, 0.1, 0.2],
    'rotation_only': [0.015, 0.03, 0.04, 0.0, 0.0, 0.0],
    'rotation_translation': [0.02, -0.04, 0.03, 0.1, 0.05, 0.1],
}
# Depth of field and camera motion together (kind gaussian_aperture_motion): name -> (the
# gaussian_aperture setting giving F and A, the motion setting giving xi).
DOF_MOTION_SETTINGS = {
    'dof_motion_s0': ('dof_gauss_s1', 'motion_s2'),
    'dof_motion_s1': ('dof_gauss_s4', 'motion_s1'),
}


def gt_settings(test_poses: np.ndarray, camera_angle_x: float, width: int, height: int,
                gt_samples: int, gt_spp: int) -> List[Dict[str, Any]]:
  """Every ground-truth setting, fully specified (written to gt/settings.json).

  Args:
    test_poses: [N, 4, 4] test camera-to-world poses.
    camera_angle_x: horizontal field of view (radians).
    width: image width (px).
    height: image height (px).
    gt_samples: pinhole renders averaged per Gaussian-aperture / motion / combined image.
    gt_spp: total samples per pixel of each ground-truth image.

  Returns:
    A list of settings dicts.
  """
  t_near, t_far = _test_view_depths(test_poses, camera_angle_x, width, height)
  f_px_64 = focal_px(camera_angle_x, 64)
  f_px = focal_px(camera_angle_x, width)
  inv_gap = 1.0 / t_near - 1.0 / t_far
  apertures = [round(d / (2 * f_px_64 * inv_gap), 4) for d in TARGET_BLUR_PX]
  settings = []
  k = 0
  for focus_name, focus in [('near', round(t_near, 3)), ('far', round(t_far, 3))]:
    for aperture in apertures:
      worst = max(abs(1 / focus - 1 / t_near), abs(1 / focus - 1 / t_far))
      blur_disk = 2 * aperture * f_px * worst
      common = {'F': focus, 'A': aperture, 'focus': focus_name}
      settings.append(dict(
          name=f'dof_disk_s{k}', kind='thinlens_disk', image_dir=f'gt/dof_disk_s{k}', **common,
          A_definition='radius of the uniform disk aperture (world units); per-axis second '
                       'moment of the lens point A^2/4',
          renders_averaged=1, spp=gt_spp,
          blur_px=round(blur_disk, 3),
          blur_px_definition='blur-circle diameter 2 A f |1/F - 1/t| (px, f focal length in px) '
                             'of the reference point farthest in inverse depth from the focus '
                             '(t = median nearest / farthest reference depth over test views)',
          mitsuba='thinlens sensor, aperture_radius = A, focus_distance = F (its focus plane is '
                  'perpendicular to the optical axis at depth focus_distance)'))
      settings.append(dict(
          name=f'dof_gauss_s{k}', kind='gaussian_aperture', image_dir=f'gt/dof_gauss_s{k}',
          **common,
          A_definition='per-axis standard deviation of the lens point a = A (u1 e_x + u2 e_y), '
                       'u ~ N(0, I2) (world units)',
          renders_averaged=gt_samples, spp=gt_spp,
          spp_per_render=max(1, gt_spp // gt_samples),
          blur_px=round(blur_disk, 3),
          blur_px_definition='2 sigma, sigma = A f |1/F - 1/t| the per-axis standard deviation '
                             '(px) of the blur of the reference point farthest in inverse depth '
                             'from the focus',
          lens_points='u_i = Box-Muller of the Fibonacci lattice ((i + 1/2)/n, '
                      'frac(i (sqrt5-1)/2)), radii rescaled so mean(|u|^2) = 2 exactly',
          mitsuba='perspective sensor centred at c + R a, principal_point_offset_x = '
                  '-a_x f/(F W), principal_point_offset_y = a_y f/(F H)'))
      k += 1
  for m, (name, xi) in enumerate(MOTION_TWISTS.items()):
    med, mx = motion_streak_px(test_poses, np.asarray(xi), camera_angle_x, width, height)
    settings.append(dict(
        name=f'motion_s{m}', kind='motion', description=name, image_dir=f'gt/motion_s{m}',
        xi=xi, xi_definition='twist [wx, wy, wz, vx, vy, vz]: rotation first, camera frame '
                             '(OpenGL axes: x right, y up, looking down -z), radians and world '
                             'units per exposure; pose T(s) = T0 exp(s xi^)',
        s_range=[-0.5, 0.5], s_values='stratified midpoints (i + 1/2)/n - 1/2, i = 0..n-1',
        renders_averaged=gt_samples, spp=gt_spp, spp_per_render=max(1, gt_spp // gt_samples),
        streak_px_median=round(med, 3), streak_px_max=round(mx, 3),
        streak_px_definition='image distance between the projections of the reference points '
                             'at s = -1/2 and s = 1/2 (median and max over test views)'))
  by_name = {s['name']: s for s in settings}
  for k, (name, (lens_name, motion_name)) in enumerate(DOF_MOTION_SETTINGS.items()):
    lens, motion = by_name[lens_name], by_name[motion_name]
    settings.append(dict(
        name=name, kind='gaussian_aperture_motion',
        description=f'{lens_name} lens ({lens["focus"]} focus) with {motion_name} motion '
                    f'({motion["description"]})',
        image_dir=f'gt/dof_motion_s{k}', lens_from=lens_name, motion_from=motion_name,
        F=lens['F'], A=lens['A'], focus=lens['focus'],
        A_definition='per-axis standard deviation of the lens point a = A (u1 e_x + u2 e_y), '
                     'u ~ N(0, I2) (world units), e_x, e_y the axes of the MOVED camera T(s)',
        xi=motion['xi'], xi_definition=motion['xi_definition'], s_range=motion['s_range'],
        definition='average over i = 0..n-1 of pinhole renders; render i uses the moved pose '
                   'T_i = T0 exp(s_i xi^) = [[R_i, c_i], [0, 1]] (motion first), then the lens '
                   'in that moved camera: centre c_i + R_i a_i, a_i = A (u_i1, u_i2, 0), and '
                   'the principal point shifted so that every ray of pixel p passes through '
                   'c_i + F d_i(p), d_i(p) the chief direction of p in T_i (camera-frame z = '
                   '-1): the plane at depth F in front of T_i stays fixed. Same order as the '
                   'Monte Carlo renderer (internal/filters.py perturb_in_order: MotionFilter '
                   'perturb_order 0, then LensFilter perturb_order 1 in the moved camera axes)',
        renders_averaged=gt_samples, spp=gt_spp, spp_per_render=max(1, gt_spp // gt_samples),
        blur_px=lens['blur_px'],
        blur_px_definition=f'of the lens alone (as {lens_name}): {lens["blur_px_definition"]}',
        streak_px_median=motion['streak_px_median'], streak_px_max=motion['streak_px_max'],
        streak_px_definition=f'of the motion alone (as {motion_name}): '
                             f'{motion["streak_px_definition"]}',
        lens_points='u_i = lens point i of the gaussian_aperture kind: Box-Muller of the '
                    'Fibonacci lattice ((i + 1/2)/n, frac(i (sqrt5-1)/2)), radii rescaled so '
                    'mean(|u|^2) = 2 exactly',
        s_values='s_i = (b(i) + 1/2)/n - 1/2, b(i) the base-2 digit reversal of i over log2(n) '
                 'bits (a permutation of the motion kind\'s stratified midpoints; with the '
                 'radial lattice coordinate (i + 1/2)/n of u_i it forms the Hammersley set, '
                 'one render per elementary radius x time box)',
        mitsuba='perspective sensor at the pose T_i with its centre moved to c_i + R_i a_i, '
                'principal_point_offset_x = -a_x f/(F W), principal_point_offset_y = a_y f/(F H)'))
  return settings


def lens_shifted_pose(camtoworld: np.ndarray, lens_xy: np.ndarray, focus_depth: float,
                      camera_angle_x: float, width: int, height: int
                      ) -> Tuple[np.ndarray, Tuple[float, float]]:
  """The pinhole camera of one lens point: centre moved by R (a_x, a_y, 0), focus plane fixed.

  Args:
    camtoworld: [4, 4] OpenGL camera-to-world pose whose lens plane is used (for the
      gaussian_aperture_motion kind, the MOVED pose T0 exp(s xi^)).
    lens_xy: [2] lens point (a_x, a_y) in that camera's x/y axes (world units).
    focus_depth: F, depth of the in-focus plane in front of that camera (world units).
    camera_angle_x: horizontal field of view (radians).
    width: image width (px).
    height: image height (px).

  Returns:
    ([4, 4] float64 pose, Mitsuba principal point offset (x, y)).
  """
  pose = np.array(camtoworld, np.float64)
  pose[:3, 3] += pose[:3, :3] @ np.array([lens_xy[0], lens_xy[1], 0.0])
  return pose, principal_point_offset(lens_xy, focus_depth, camera_angle_x, width, height)


def gt_render_cameras(setting: Dict[str, Any], camtoworld: np.ndarray, camera_angle_x: float,
                      width: int, height: int) -> List[Tuple[np.ndarray, Tuple[float, float]]]:
  """The pinhole cameras whose renders a gaussian_aperture / motion / both image averages.

  Args:
    setting: a settings dict (kind, renders_averaged and the kind's F, A, xi).
    camtoworld: [4, 4] OpenGL camera-to-world pose T0 of the test view.
    camera_angle_x: horizontal field of view (radians).
    width: image width (px).
    height: image height (px).

  Returns:
    renders_averaged (pose [4, 4], principal point offset (x, y)) pairs; render i of the image
    uses entry i (and sampler seed derive_seed(seed, i)).

  Raises:
    ValueError: for a kind that is not an average of pinhole renders.
  """
  n, kind = setting['renders_averaged'], setting['kind']
  if kind == 'gaussian_aperture':
    return [lens_shifted_pose(camtoworld, setting['A'] * u, setting['F'], camera_angle_x, width,
                              height) for u in gaussian_lens_points(n)]
  if kind == 'motion':
    poses = _moved_poses(camtoworld, np.asarray(setting['xi']), stratified_times(n))
    return [(pose, (0.0, 0.0)) for pose in poses]
  if kind == 'gaussian_aperture_motion':
    # Motion first, then the lens in the moved camera (filters.perturb_in_order's order).
    poses = _moved_poses(camtoworld, np.asarray(setting['xi']), dof_motion_times(n))
    return [lens_shifted_pose(pose, setting['A'] * u, setting['F'], camera_angle_x, width, height)
            for pose, u in zip(poses, gaussian_lens_points(n))]
  raise ValueError(f'{kind!r} is not an average of pinhole renders')


def render_gt_image(mi, scenes, setting: Dict[str, Any], camtoworld: np.ndarray,
                    camera_angle_x: float, width: int, height: int, seed: int) -> np.ndarray:
  """Linear premultiplied RGBA of one ground-truth image ([H, W, 4])."""
  n = setting['renders_averaged']
  if setting['kind'] == 'thinlens_disk':
    sensor = make_sensor(mi, camtoworld, width, height, setting['spp'], camera_angle_x,
                         aperture_radius=setting['A'], focus_depth=setting['F'])
    return render_rgba(mi, scenes, sensor, setting['spp'], seed)
  if setting['kind'] not in ('gaussian_aperture', 'motion', 'gaussian_aperture_motion'):
    raise ValueError(f'unknown ground-truth kind {setting["kind"]}')
  spp = setting['spp_per_render']
  total = 0.0
  cameras = gt_render_cameras(setting, camtoworld, camera_angle_x, width, height)
  for j, (pose, offset) in enumerate(cameras):
    sensor = make_sensor(mi, pose, width, height, spp, camera_angle_x, principal_offset=offset)
    total = total + render_rgba(mi, scenes, sensor, spp, derive_seed(seed, j))
  return total / n


# ------------------------------------------------------------------------------------------------
# Main.
# ------------------------------------------------------------------------------------------------


def _frames_json(split: str, n: int, poses: np.ndarray, camera_angle_x: float) -> Dict[str, Any]:
  return {'camera_angle_x': camera_angle_x,
          'frames': [{'file_path': f'./{split}/r_{i:03d}',
                      'transform_matrix': poses[i].tolist()} for i in range(n)]}


def parse_args(argv: Optional[Sequence[str]]) -> argparse.Namespace:
  """Command-line flags."""
  p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
  p.add_argument('--out', required=True, help='output scene directory')
  p.add_argument('--width', type=int, default=64)
  p.add_argument('--height', type=int, default=64)
  p.add_argument('--n_train', type=int, default=100)
  p.add_argument('--n_val', type=int, default=4)
  p.add_argument('--n_test', type=int, default=8)
  p.add_argument('--spp', type=int, default=256, help='samples per pixel (train/val/test views)')
  p.add_argument('--gt_spp', type=int, default=1024,
                 help='total samples per pixel of each ground-truth image')
  p.add_argument('--gt_samples', type=int, default=256,
                 help='pinhole renders averaged per Gaussian-aperture / motion / combined '
                      'image')
  p.add_argument('--seed', type=int, default=0)
  p.add_argument('--quick', action='store_true',
                 help='tiny run for tests: 16x16, 2/1/1 views, 4 spp, 4 GT renders of 4 spp')
  p.add_argument('--only_gt', default=None,
                 help='comma-separated ground-truth setting names (e.g. dof_motion_s0,'
                      'dof_motion_s1): render only these into the existing scene --out, with '
                      'its test poses, and add / update their gt/settings.json entries; the '
                      'other flags must be those of the scene\'s generator (scene.json)')
  args = p.parse_args(argv)
  if args.quick:
    args.width = args.height = 16
    args.n_train, args.n_val, args.n_test = 2, 1, 1
    args.spp, args.gt_spp, args.gt_samples = 4, 16, 4
  for flag in ['width', 'height', 'n_train', 'n_val', 'n_test', 'spp', 'gt_spp', 'gt_samples']:
    if getattr(args, flag) < 1:
      raise errors.FilteredNerfError(f'--{flag} must be >= 1, got {getattr(args, flag)}')
  # Mitsuba's ldsampler needs sample counts that are powers of 4 (square powers of two).
  if not _is_power_of_4(args.spp):
    raise errors.FilteredNerfError(f'--spp must be a power of 4, got {args.spp}')
  if not _is_power_of_4(args.gt_spp):
    raise errors.FilteredNerfError(f'--gt_spp must be a power of 4, got {args.gt_spp}')
  if args.gt_spp % args.gt_samples or not _is_power_of_4(args.gt_spp // args.gt_samples):
    raise errors.FilteredNerfError(
        f'--gt_spp / --gt_samples must be a power of 4 (samples per averaged render), got '
        f'{args.gt_spp} / {args.gt_samples}')
  return args


def _is_power_of_4(n: int) -> bool:
  return n > 0 and n & (n - 1) == 0 and (n.bit_length() - 1) % 2 == 0


NOISE_PSNR_DEFINITION = (
    'per setting: PSNR between test view 0 and a second render of it with other seeds, 8-bit '
    'sRGB composited over the background')


def _render_gt_view(mi, scenes, setting: Dict[str, Any], k: int, i: int, camtoworld: np.ndarray,
                    args: argparse.Namespace, out: str) -> None:
  """Writes test view i of setting number k (of `gt_settings`); view 0 also sets its noise.

  The sampler seeds depend only on (args.seed, k, i), so rendering a subset of the settings
  (`only_gt`) writes the same files as the full generation.
  """
  j = k * args.n_test + i
  cam_x, width, height = CAMERA_ANGLE_X, args.width, args.height
  rgba8 = to_rgba8(render_gt_image(mi, scenes, setting, camtoworld, cam_x, width, height,
                                   seed=derive_seed(args.seed, 3, j)))
  write_png_atomic(os.path.join(out, setting['image_dir'], f'r_{i:03d}.png'), rgba8)
  if i == 0:  # Monte Carlo noise of this setting: test view 0 again with other seeds.
    again = to_rgba8(render_gt_image(mi, scenes, setting, camtoworld, cam_x, width, height,
                                     seed=derive_seed(args.seed, 4, j)))
    setting['noise_psnr_db'] = round(psnr8(composite_srgb8(rgba8), composite_srgb8(again)), 2)


_GENERATOR_PREFIX = ['python', '-m', 'scripts.make_synthetic_scene']
# Flags that decide the ground truth's files; --only_gt needs them equal to the scene's.
_GT_FLAGS = ('width', 'height', 'n_test', 'gt_spp', 'gt_samples', 'seed')


def only_gt(args: argparse.Namespace, names: Sequence[str]) -> List[Dict[str, Any]]:
  """Renders only the named ground-truth settings into the existing scene args.out.

  Reuses the scene's test poses (transforms_test.json), checks that the flags and every other
  settings entry agree with what this generator computes for the scene (so the result equals a
  full regeneration's files), writes the settings' images, then replaces their entries in
  gt/settings.json (appending new ones in `gt_settings` order) with one atomic write. Nothing
  else is touched.

  Args:
    args: parsed flags (args.out the scene directory).
    names: setting names of `gt_settings`.

  Returns:
    The rendered settings' entries.

  Raises:
    errors.FilteredNerfError: for unknown names, a missing scene, or flags or settings that
      disagree with the scene.
  """
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  out = args.out
  t_start = time.time()
  scene_path = os.path.join(out, 'scene.json')
  settings_path = os.path.join(out, 'gt', 'settings.json')
  test_path = os.path.join(out, 'transforms_test.json')
  for path in (scene_path, settings_path, test_path):
    if not os.path.isfile(path):
      raise errors.FilteredNerfError(f'--only_gt: {path} does not exist (generate the scene '
                                     'first)')
  with open(scene_path) as f:
    scene = json.load(f)
  tokens = shlex.split(scene.get('generator', ''))
  if tokens[:3] != _GENERATOR_PREFIX:
    raise errors.FilteredNerfError(f'--only_gt: {scene_path} has no generator command line')
  original = parse_args(tokens[3:])
  differ = [flag for flag in _GT_FLAGS if getattr(args, flag) != getattr(original, flag)]
  if differ:
    raise errors.FilteredNerfError(
        f'--only_gt: flags {differ} differ from the scene\'s generator '
        f'({scene["generator"]}); pass the same flags')
  with open(test_path) as f:
    test_meta = json.load(f)
  cam_x = test_meta['camera_angle_x']
  test_poses = np.array([frame['transform_matrix'] for frame in test_meta['frames']], np.float64)
  if cam_x != CAMERA_ANGLE_X or len(test_poses) != args.n_test:
    raise errors.FilteredNerfError(f'--only_gt: {test_path} does not match the generator '
                                   f'(camera_angle_x {cam_x}, {len(test_poses)} frames)')
  with open(settings_path) as f:
    gt_json = json.load(f)
  if gt_json.get('image_size') != [args.width, args.height]:
    raise errors.FilteredNerfError(f'--only_gt: {settings_path} image_size '
                                   f'{gt_json.get("image_size")} != {[args.width, args.height]}')
  full = gt_settings(test_poses, cam_x, args.width, args.height, args.gt_samples, args.gt_spp)
  index = {s['name']: k for k, s in enumerate(full)}
  unknown = [n for n in names if n not in index]
  if unknown or not names:
    raise errors.FilteredNerfError(f'--only_gt: unknown setting names {unknown} (known: '
                                   f'{", ".join(index)})')
  existing = gt_json['settings']
  for entry in existing:
    if entry['name'] in names:
      continue
    if entry['name'] not in index:
      raise errors.FilteredNerfError(f'--only_gt: {settings_path} has a setting '
                                     f'{entry["name"]!r} this generator does not make')
    kept = {key: value for key, value in entry.items() if key != 'noise_psnr_db'}
    if kept != full[index[entry['name']]]:
      raise errors.FilteredNerfError(
          f'--only_gt: {settings_path} entry {entry["name"]!r} differs from what this '
          'generator computes for the scene; regenerate the whole scene instead')

  mi = _mi()
  if scene.get('mitsuba_version') != mi.__version__:
    print(f'warning: the scene was rendered with Mitsuba {scene.get("mitsuba_version")}, this '
          f'is {mi.__version__}', flush=True)
  scenes = build_scenes(mi)
  chosen = sorted({index[n] for n in names})
  jobs = [(k, i) for k in chosen for i in range(args.n_test)]
  for k, i in tqdm(jobs, desc='ground truth', mininterval=5.0):
    _render_gt_view(mi, scenes, full[k], k, i, test_poses[i], args, out)

  rendered = {full[k]['name']: full[k] for k in chosen}
  merged = [rendered.pop(e['name']) if e['name'] in rendered else e for e in existing]
  merged += [full[k] for k in chosen if full[k]['name'] in rendered]
  gt_json['settings'] = merged
  gt_json.setdefault('noise_psnr_definition', NOISE_PSNR_DEFINITION)
  write_json_atomic(settings_path, gt_json)
  print(f'rendered {", ".join(full[k]["name"] for k in chosen)} into {out} in '
        f'{time.time() - t_start:.1f} s', flush=True)
  return [full[k] for k in chosen]


def generate(args: argparse.Namespace, command_line: str) -> Dict[str, Any]:
  """Renders everything into args.out; returns the scene.json contents."""
  from tqdm import tqdm  # pylint: disable=g-import-not-at-top
  mi = _mi()
  t_start = time.time()
  out = args.out
  width, height, cam_x = args.width, args.height, CAMERA_ANGLE_X
  rng = np.random.default_rng(args.seed)
  counts = {'train': args.n_train, 'val': args.n_val, 'test': args.n_test}
  poses = {split: sample_hemisphere_poses(rng, n) for split, n in counts.items()}
  scenes = build_scenes(mi)

  # Noise: one view rendered twice with different seeds, compared as a loader sees it.
  t0 = time.time()
  sensor = make_sensor(mi, poses['train'][0], width, height, args.spp, cam_x)
  first = to_rgba8(render_rgba(mi, scenes, sensor, args.spp, seed=derive_seed(args.seed, 1, 0)))
  single_render_s = time.time() - t0
  second = to_rgba8(render_rgba(mi, scenes, sensor, args.spp, seed=derive_seed(args.seed, 1, 1)))
  noise_psnr = psnr8(composite_srgb8(first), composite_srgb8(second))
  print(f'single render {single_render_s:.2f} s at {args.spp} spp; noise PSNR between two '
        f'seeds {noise_psnr:.2f} dB', flush=True)

  for split, n in counts.items():
    write_json_atomic(os.path.join(out, f'transforms_{split}.json'),
                      _frames_json(split, n, poses[split], cam_x))
  jobs = [(split, i) for split, n in counts.items() for i in range(n)]
  for j, (split, i) in enumerate(tqdm(jobs, desc='views', mininterval=5.0)):
    sensor = make_sensor(mi, poses[split][i], width, height, args.spp, cam_x)
    rgba = render_rgba(mi, scenes, sensor, args.spp, seed=derive_seed(args.seed, 2, j))
    write_png_atomic(os.path.join(out, split, f'r_{i:03d}.png'), to_rgba8(rgba))

  settings = gt_settings(poses['test'], cam_x, width, height, args.gt_samples, args.gt_spp)
  gt_json = {
      'description': 'Ground truth for the test views of transforms_test.json: '
                     '<image_dir>/r_{i:03d}.png is test frame i. Same PNG convention as the '
                     'training images (8-bit RGBA, straight alpha, sRGB colour; composite in '
                     'linear RGB over the background of scene.json). Each image is the '
                     'average of the linear premultiplied RGBA of `renders_averaged` renders '
                     'with `spp_per_render` samples per pixel each, then un-premultiplied and '
                     'encoded. F: depth of the in-focus plane along the optical axis; A: see '
                     'A_definition; world units of transforms_*.json; f: focal length in px.',
      'image_size': [width, height], 'camera_angle_x': cam_x,
      'focal_px': focal_px(cam_x, width), 'settings': settings}
  write_json_atomic(os.path.join(out, 'gt', 'settings.json'), gt_json)
  gt_jobs = [(k, i) for k in range(len(settings)) for i in range(args.n_test)]
  for k, i in tqdm(gt_jobs, desc='ground truth', mininterval=5.0):
    _render_gt_view(mi, scenes, settings[k], k, i, poses['test'][i], args, out)
  gt_json['noise_psnr_definition'] = NOISE_PSNR_DEFINITION
  write_json_atomic(os.path.join(out, 'gt', 'settings.json'), gt_json)

  all_poses = np.concatenate(list(poses.values()))
  pts = surface_samples()
  depths = []
  for c2w in all_poses:
    uv, depth = project_points(c2w, pts, cam_x, width, height)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] <= width) & (uv[:, 1] >= 0) & (uv[:, 1] <= height)
    depths.append(depth[inside & (depth > 0)])
  depths = np.concatenate(depths)
  scene = {
      'generator': command_line,
      'mitsuba_version': mi.__version__, 'mitsuba_variant': MITSUBA_VARIANT,
      'image_size': [width, height], 'camera_angle_x': cam_x,
      'spp': args.spp, 'gt_spp': args.gt_spp, 'gt_samples': args.gt_samples,
      'sampler': 'ldsampler', 'reconstruction_filter': 'box (1 px)',
      'near': math.floor(10 * (depths.min() - 0.1)) / 10,
      'far': math.ceil(10 * (depths.max() + 0.1)) / 10,
      'near_far_definition': 'depth along the optical axis; tight surface depth range over all '
                             'train/val/test cameras is [%.3f, %.3f], padded by 0.1 and rounded '
                             'outwards' % (depths.min(), depths.max()),
      'background': list(BACKGROUND),
      'noise_psnr_db': round(noise_psnr, 2),
      'noise_psnr_definition': 'PSNR between two renders of train view 0 with different seeds, '
                               '8-bit sRGB composited over the background',
      'single_render_s': round(single_render_s, 3),
      'total_time_s': None,
      'camera_radius': CAMERA_RADIUS, 'elevation_deg': list(ELEVATION_RANGE_DEG),
      'scene_radius': round(float(np.linalg.norm(pts, axis=-1).max()), 3),
      'scene_radius_definition': 'largest distance of a surface point from the world origin',
      'reference_points': reference_points(),
      'reference_points_definition': 'object centres (world), inside the objects',
      'lighting': f'Lambertian; radiance = albedo * ({AMBIENT} + {SUN_WEIGHT} max(cos, 0) '
                  f'visibility), sun travelling along {list(SUN_DIRECTION)} (unnormalised, world)',
      'pose_convention': 'camera-to-world, OpenGL (x right, y up, looking down -z), world z up; '
                         'Mitsuba to_world = transform_matrix @ diag(-1, 1, -1, 1)',
  }
  scene['total_time_s'] = round(time.time() - t_start, 1)
  write_json_atomic(os.path.join(out, 'scene.json'), scene)
  print(f'wrote {out} in {scene["total_time_s"]} s', flush=True)
  return scene


def main(argv: Optional[Sequence[str]] = None) -> int:
  """Entry point; returns the exit status."""
  argv = sys.argv[1:] if argv is None else list(argv)
  try:
    args = parse_args(argv)
    if args.only_gt is not None:
      only_gt(args, [name for name in args.only_gt.split(',') if name])
    else:
      generate(args, 'python -m scripts.make_synthetic_scene ' + shlex.join(argv))
  except errors.FilteredNerfError as e:
    print(f'error: {e}', file=sys.stderr)
    return 1
  return 0


if __name__ == '__main__':
  sys.exit(main())
