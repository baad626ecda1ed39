"""Filters: the kernels a model is trained on and conditioned on (DESIGN.md sections 2 to 5).

A filter is a small object that knows how to
  1. draw its parameters for training rays from a prior (`sample_params`; a fraction sharp),
     and set the sharp (identity) parameters (`identity_params`);
  2. perturb a ray by one sample of its kernel (`perturb`: training, and the Monte Carlo
     baseline);
  3. add its covariance to the Gaussians of a ray's samples (`covariance`);
  4. encode its parameters as MLP inputs (`features`; at the identity they are the same for
     every ray, `identity_features`).
Its parameters travel with the rays, in the `Rays` field it owns (`field`), in scene units. The
model, the training step and the renderer loop over `Model.filters` and never name a filter; a
model without filters traces none of this.

Filters are configured with gin where they live (`LensFilter.*`, `MotionFilter.*`) and bound to a
scene's depth range and scale with `with_scene` before use.
"""

import dataclasses
from typing import NamedTuple, Protocol

import gin
import jax
import jax.numpy as jnp
import numpy as np

from internal import camera_utils
from internal import errors
from internal import ipe_filters
from internal import se3_blur

Rays = camera_utils.Rays


class Filter(Protocol):
  """The interface every filter implements (see the module docstring)."""
  field: str
  num_features: int
  perturb_order: int  # Kernels are applied in increasing order (see `perturb_in_order`).
  sharp_fraction: float  # The share of training rays at the identity (1: traced as it).

  def with_scene(self, near: float, far: float, world_scale: float) -> 'Filter': ...
  def sample_params(self, rng: jax.Array, rays: Rays) -> Rays: ...
  def identity_params(self, rays: Rays) -> Rays: ...
  def perturb(self, rng: jax.Array, rays: Rays) -> Rays: ...
  def covariance(self, rays: Rays, t_mean: jax.Array, t_var: jax.Array,
                 means: jax.Array) -> jax.Array: ...
  def features(self, rays: Rays) -> jax.Array: ...
  def identity_features(self) -> np.ndarray: ...
  def prior_blur_px(self, focal_px: float) -> tuple['PriorBlur', ...]: ...


class PriorBlur(NamedTuple):
  """How far a filter's training prior blurs, in pixels (see `describe_priors`)."""
  what: str            # e.g. 'lens blur'
  binding: str         # the gin binding that sets it
  units: str           # the binding's units, e.g. 'dataset units'
  smallest_px: float   # the most blur of the prior's smallest nonzero parameter
  largest_px: float    # the most blur of its largest


@dataclasses.dataclass(frozen=True)
class _SceneBoundFilter:
  """What every filter keeps of its scene, set by `with_scene`: the depth range [near, far] and
  world_scale, scene units per dataset unit (priors are configured in dataset units)."""
  near: float = 0.0
  far: float = 0.0
  world_scale: float = 1.0

  def with_scene(self, near: float, far: float, world_scale: float):
    return dataclasses.replace(self, near=float(near), far=float(far),
                               world_scale=float(world_scale))


@gin.configurable
@dataclasses.dataclass(frozen=True)
class LensFilter(_SceneBoundFilter):
  """Thin-lens depth of field; parameters `Rays.lens` = (F, A) [..., 2], scene units.

  Attributes:
    aperture_shape: 'gaussian' (A is the per-axis std of the lens point) or 'disk' (A is the
      radius); the kernel trained on, and the shape Monte Carlo renders sample.
    aperture_range: (A_min, A_max) of the training prior, dataset units: A is log-uniform in it.
    sharp_fraction: fraction of training rays with A = 0 (the identity filter), so the sharp
      render stays as good as a plain model's.
    min_angle: the angular aperture (radians) below which the log-aperture feature stays near
      its pinhole value -1 (`ipe_filters.encode_lens`): the prior's smallest apertures encode
      at -1 + 2 log(1 + alpha/min_angle) / log(1 + max/min), so a min_angle far below the
      prior's smallest alpha puts a jump between A = 0 and every trained A > 0.
    focus_range: (F_min, F_max) of the focus prior, dataset units; None: the scene's [near,
      far]. F is uniform in disparity 1/F over it (where blur changes evenly).
    near, far (from the base class): the default focus range; the encoding uses them.
  """
  aperture_shape: str = 'gaussian'
  aperture_range: tuple[float, float] = (0.01, 0.4)
  focus_range: tuple[float, float] | None = None
  sharp_fraction: float = 0.5
  min_angle: float = ipe_filters.LENS_MIN_ANGLE
  field = 'lens'
  num_features = 2
  perturb_order = 1  # After motion: the lens point lies in the moved camera's lens plane.

  def __post_init__(self):
    if self.aperture_shape not in ipe_filters.APERTURE_SHAPES:
      raise errors.FilteredNerfError(
          f'LensFilter.aperture_shape: {self.aperture_shape!r} is not one of '
          f'{ipe_filters.APERTURE_SHAPES}')
    if not 0 < self.aperture_range[0] < self.aperture_range[1]:
      raise errors.FilteredNerfError(
          f'LensFilter.aperture_range: need 0 < A_min < A_max, got {self.aperture_range}')
    if self.focus_range is not None and not 0 < self.focus_range[0] < self.focus_range[1]:
      raise errors.FilteredNerfError(
          f'LensFilter.focus_range: need 0 < F_min < F_max, got {self.focus_range}')
    _check_fraction('LensFilter.sharp_fraction', self.sharp_fraction)
    if not 0 < self.min_angle < ipe_filters.LENS_MAX_ANGLE:
      raise errors.FilteredNerfError(f'LensFilter.min_angle: need 0 < min_angle < '
                                     f'{ipe_filters.LENS_MAX_ANGLE}, got {self.min_angle}')

  def sample_params(self, rng: jax.Array, rays: Rays) -> Rays:
    key_focus, key_aperture, key_sharp = jax.random.split(rng, 3)
    shape = rays.near.shape
    nearest, farthest = self.focus_bounds()
    disparity = jax.random.uniform(key_focus, shape, minval=1 / farthest, maxval=1 / nearest)
    log_a = jax.random.uniform(key_aperture, shape,
                               minval=jnp.log(self.aperture_range[0] * self.world_scale),
                               maxval=jnp.log(self.aperture_range[1] * self.world_scale))
    sharp = jax.random.uniform(key_sharp, shape) < self.sharp_fraction
    aperture = jnp.where(sharp, 0.0, jnp.exp(log_a))
    return rays.replace(lens=jnp.concatenate([1 / disparity, aperture], axis=-1))

  def focus_bounds(self) -> tuple[float, float]:
    """The focus prior's (F_min, F_max), scene units: `focus_range` scaled, or (near, far)."""
    if self.focus_range is None:
      return self.near, self.far
    return self.focus_range[0] * self.world_scale, self.focus_range[1] * self.world_scale

  def identity_params(self, rays: Rays) -> Rays:
    focus = rays.far if rays.lens is None else rays.lens[..., :1]
    return rays.replace(lens=jnp.concatenate([focus, jnp.zeros_like(focus)], axis=-1))

  def perturb(self, rng: jax.Array, rays: Rays) -> Rays:
    focus, aperture = rays.lens[..., :1], rays.lens[..., 1:]
    lens_x, lens_y = rays.cam_rotation[..., :, 0], rays.cam_rotation[..., :, 1]
    offsets = ipe_filters.sample_lens_offsets(rng, aperture, self.aperture_shape, lens_x, lens_y)
    origins, directions, viewdirs = ipe_filters.rays_through_lens(
        rays.origins, rays.directions, offsets, focus)
    return rays.replace(origins=origins, directions=directions, viewdirs=viewdirs)

  def covariance(self, rays: Rays, t_mean: jax.Array, t_var: jax.Array,
                 means: jax.Array) -> jax.Array:
    del means  # The beam depends on depth alone.
    focus, aperture = rays.lens[..., :1], rays.lens[..., 1:]
    s2 = ipe_filters.aperture_second_moment(aperture, self.aperture_shape)
    return ipe_filters.lens_covariance(t_mean, t_var, focus, s2, rays.cam_rotation[..., :, 0],
                                       rays.cam_rotation[..., :, 1])

  def features(self, rays: Rays) -> jax.Array:
    return ipe_filters.encode_lens(rays.lens[..., :1], rays.lens[..., 1:], self.near, self.far,
                                   self.aperture_shape, min_angle=self.min_angle)

  def identity_features(self) -> np.ndarray:
    return np.float32([0.0, -1.0])  # A pinhole has no focus (ipe_filters.encode_lens).

  def prior_blur_px(self, focal_px: float) -> tuple[PriorBlur, ...]:
    """For the prior's smallest and largest aperture, the most blur any focus depth of the
    prior gives any point in [near, far]: A f |1/t - 1/F|, at t = near, F = F_max or t = far,
    F = F_min (the Gaussian's std or the disk's radius, pixels of a camera with focal length
    f = `focal_px`)."""
    nearest, farthest = self.focus_bounds()
    spread = focal_px * max(_inverse(self.near) - 1 / farthest, _inverse(nearest) - 1 / self.far)
    smallest, largest = (a * self.world_scale * spread for a in self.aperture_range)
    return (PriorBlur(f'lens blur ({self.aperture_shape} '
                      f'{"std" if self.aperture_shape == "gaussian" else "radius"})',
                      'LensFilter.aperture_range', 'dataset units', smallest, largest),)


@gin.configurable
@dataclasses.dataclass(frozen=True)
class MotionFilter(_SceneBoundFilter):
  """Camera motion during the exposure, T(s) = T0 exp(s xi^), s ~ U[-1/2, 1/2]; parameters
  `Rays.motion` = xi = (omega, v) [..., 6], camera frame, rotation first, radians and scene
  units per exposure.

  Attributes:
    rotation_scale: the prior's largest |omega|, radians per exposure.
    translation_scale: the prior's largest |v|, dataset units per exposure.
    sharp_fraction: fraction of training rays set to the identity filter (no motion). The
      prior's own draws lack both motions with probability 1/9 (below), so the share of
      rays without motion is sharp_fraction + (1 - sharp_fraction) / 9 (0.29 for 0.2).
    magnitude_range: how far below each scale the prior's magnitudes reach (> 1): they are
      log-uniform in [scale / magnitude_range, scale], so a narrower range puts more training
      rays at the strong end (for a given scale, the density per log-unit of magnitude is
      1 / log(magnitude_range)).
    world_scale (from the base class) converts translations to scene units.

  The prior: rotation and translation are drawn independently, each absent with probability
  1/3 (so pure rotations and pure translations are common), else with a direction uniform on
  the sphere and a magnitude log-uniform in [scale / magnitude_range, scale].
  """
  rotation_scale: float = 0.06
  translation_scale: float = 0.3
  sharp_fraction: float = 0.2
  magnitude_range: float = 50.0
  field = 'motion'
  num_features = 21  # The upper triangle of the encoded twist's outer product.
  perturb_order = 0  # First: it moves the chief ray, whose origin must be the camera centre.

  def __post_init__(self):
    if not (self.rotation_scale > 0 and self.translation_scale > 0):
      raise errors.FilteredNerfError(
          'MotionFilter.rotation_scale, MotionFilter.translation_scale: must be positive, got '
          f'{self.rotation_scale}, {self.translation_scale}')
    _check_fraction('MotionFilter.sharp_fraction', self.sharp_fraction)
    if not self.magnitude_range > 1:
      raise errors.FilteredNerfError(
          f'MotionFilter.magnitude_range: must be above 1, got {self.magnitude_range}')

  def sample_params(self, rng: jax.Array, rays: Rays) -> Rays:
    key_rot, key_trans, key_sharp = jax.random.split(rng, 3)
    lead = rays.near.shape[:-1]
    omega = _random_vector(key_rot, lead, self.rotation_scale, self.magnitude_range)
    v = _random_vector(key_trans, lead, self.translation_scale * self.world_scale,
                       self.magnitude_range)
    sharp = jax.random.uniform(key_sharp, lead + (1,)) < self.sharp_fraction
    return rays.replace(motion=jnp.where(sharp, 0.0, jnp.concatenate([omega, v], axis=-1)))

  def identity_params(self, rays: Rays) -> Rays:
    return rays.replace(motion=jnp.zeros(rays.near.shape[:-1] + (6,), rays.near.dtype))

  def perturb(self, rng: jax.Array, rays: Rays) -> Rays:
    return move_to_exposure_time(
        rays, jax.random.uniform(rng, rays.near.shape, minval=-0.5, maxval=0.5))

  def covariance(self, rays: Rays, t_mean: jax.Array, t_var: jax.Array,
                 means: jax.Array) -> jax.Array:
    del t_mean, t_var
    # Across the ray only: the motion along it leaves the pixel's line unchanged.
    return se3_blur.constant_velocity_motion_covariance(
        means, rays.cam_rotation, rays.origins, rays.motion, rays.viewdirs)

  def features(self, rays: Rays) -> jax.Array:
    # xi and -xi blur alike (s is symmetric): encode the twist's outer product, which is blind
    # to the sign and, like the blur's covariance, quadratic in xi.
    e = se3_blur.encode_motion(rays.motion, self.rotation_scale,
                               self.translation_scale * self.world_scale)
    rows, cols = jnp.triu_indices(6)
    return e[..., rows] * e[..., cols]

  def identity_features(self) -> np.ndarray:
    return np.zeros(self.num_features, np.float32)  # No motion: zero twist, zero features.

  def prior_blur_px(self, focal_px: float) -> tuple[PriorBlur, ...]:
    """Streak lengths over the exposure, pixels of a camera with focal length f = `focal_px`,
    for the prior's smallest and largest rotation and translation (magnitudes log-uniform in
    [scale / magnitude_range, scale]): a rotation |omega| about an axis across the optical
    axis moves the image centre by about |omega| f, a translation |v| across it moves a point
    at the near depth by |v| f / near."""
    rotation = [w * focal_px for w in (self.rotation_scale / self.magnitude_range,
                                       self.rotation_scale)]
    translation = [v * self.world_scale * focal_px * _inverse(self.near)
                   for v in (self.translation_scale / self.magnitude_range,
                             self.translation_scale)]
    return (PriorBlur('rotation streak', 'MotionFilter.rotation_scale', 'radians per exposure',
                      *rotation),
            PriorBlur('translation streak (at the near depth)', 'MotionFilter.translation_scale',
                      'dataset units per exposure', *translation))


def move_to_exposure_time(rays: Rays, s: jax.Array) -> Rays:
  """Chief rays cast from the camera at exposure time s [..., 1] (T0 exp(s xi^), exact), its
  rotation with them; the twist they carry is kept."""
  origins, directions, viewdirs = se3_blur.move_rays(
      rays.origins, rays.directions, rays.cam_rotation, rays.motion, s)
  rotation = rays.cam_rotation @ se3_blur.so3_exp(s * rays.motion[..., :3])
  return rays.replace(origins=origins, directions=directions, viewdirs=viewdirs,
                      cam_rotation=rotation)


def exposure_part(rays: Rays, index: jax.Array, num_parts: int) -> Rays:
  """The `index`-th of `num_parts` equal parts of the exposure, as rays a filtered model renders.

  Exposure times s in part k are s_k + u / K, s_k = (k + 1/2) / K - 1/2, u in [-1/2, 1/2], and
  T0 exp((s_k + u / K) xi^) = [T0 exp(s_k xi^)] exp(u (xi / K)^) (exponentials of one twist
  commute): the part is an exposure of its own, from the camera at s_k with the twist xi / K.
  The mean of the K parts' blurs is the whole exposure's blur, exactly; each part blurs 1 / K
  as far. Rays carry `motion` [..., 6] (camera frame); index is a scalar (may be traced).
  """
  s_centre = (index + 0.5) / num_parts - 0.5
  moved = move_to_exposure_time(rays, jnp.full(rays.near.shape, s_centre, rays.near.dtype))
  return moved.replace(motion=rays.motion / num_parts)


# Gauss-Hermite nodes and weights of N(0, 1) per axis, by nodes per axis (`aperture_parts`).
_GAUSS_HERMITE = {1: ((0.0,), (1.0,)),
                  2: ((-1.0, 1.0), (0.5, 0.5)),
                  3: ((-3**0.5, 0.0, 3**0.5), (1 / 6, 2 / 3, 1 / 6))}
# The share c of the aperture's second moment that the part centres carry, by nodes per axis:
# neighbouring centres lie 2 residual stds apart (n = 2: 2 sqrt(c) = 2 sqrt(1 - c); n = 3:
# sqrt(3 c) = 2 sqrt(1 - c)), close enough for each part's own blur to fill the gaps.
_CENTRE_SHARE = {1: 0.0, 2: 1 / 2, 3: 4 / 7}


# The part counts `aperture_parts` takes: n x n nodes.
APERTURE_PART_COUNTS = tuple(n * n for n in _GAUSS_HERMITE)


class ApertureParts(NamedTuple):
  """A Gaussian aperture N(0, A^2 I) as a mixture of K = n^2 narrower ones (`aperture_parts`)."""
  nodes: np.ndarray     # [K, 2] lens-point centres in units of sqrt(centre_share) A, lens axes
  weights: np.ndarray   # [K], sum 1
  centre_share: float   # c: the centres' share of A^2; each part's aperture is sqrt(1 - c) A


def aperture_parts(num_parts: int) -> ApertureParts:
  """The parts of a Gaussian aperture: K = 1, 4 or 9 (n x n Gauss-Hermite nodes).

  The lens point a ~ N(0, A^2 I) is written a = a_c + a_r with a_c ~ N(0, c A^2 I) and
  a_r ~ N(0, (1 - c) A^2 I): a_c is integrated by the product Gauss-Hermite rule (exact for
  polynomials of degree <= 2n - 1 in each axis), a_r by one filtered evaluation each. The
  mixture has the aperture's mean and covariance exactly (and its higher moments only
  approximately: n = 2 puts 2 c^2 A^4 too little in E[a_x^4]). K = 1 is the one evaluation.
  """
  if num_parts not in APERTURE_PART_COUNTS:
    raise errors.FilteredNerfError(
        f'aperture parts: K must be one of {APERTURE_PART_COUNTS}, got {num_parts}')
  n = round(num_parts**0.5)
  x, w = (np.asarray(v, np.float32) for v in _GAUSS_HERMITE[n])
  nodes = np.stack(np.meshgrid(x, x, indexing='ij'), -1).reshape(-1, 2)
  weights = np.outer(w, w).reshape(-1)
  return ApertureParts(nodes, weights, _CENTRE_SHARE[n])


def aperture_part(rays: Rays, node: jax.Array, centre_share: float) -> Rays:
  """One part of a Gaussian aperture (`aperture_parts`), as rays a filtered model renders: the
  chief ray moved through the lens point a_c = sqrt(c) A (node_x e_x + node_y e_y) and its
  in-focus point o + F d (a pinhole camera at a_c with the same focus), with the aperture
  sqrt(1 - c) A. Rays carry `lens` [..., 2] (scene units); node [2] may be traced.

  Rays that also carry a twist xi = (omega, v) (camera frame) get it re-expressed about the
  part's centre, v' = v + omega x a_c (camera frame): the lens point moves rigidly with the
  camera, T0 exp(s xi^) [I, a_c] = (T0 [I, a_c]) exp(s xi'^), so the part's exposure is the
  whole camera's, seen from a_c."""
  focus, aperture = rays.lens[..., :1], rays.lens[..., 1:]
  # The lens point in the camera frame (the lens plane is its xy plane), then in the world.
  centre_cam = aperture * centre_share**0.5 * jnp.stack([node[0], node[1], jnp.zeros_like(node[0])])
  centre = jnp.einsum('...ij,...j->...i', rays.cam_rotation, centre_cam)
  origins, directions, viewdirs = ipe_filters.rays_through_lens(
      rays.origins, rays.directions, centre, focus)
  part = rays.replace(origins=origins, directions=directions, viewdirs=viewdirs,
                      lens=jnp.concatenate([focus, (1 - centre_share)**0.5 * aperture], -1))
  if rays.motion is None:  # Static: decided when tracing.
    return part
  omega, v = rays.motion[..., :3], rays.motion[..., 3:]
  return part.replace(motion=jnp.concatenate([omega, v + jnp.cross(omega, centre_cam)], -1))


def _check_fraction(binding: str, value: float) -> None:
  if not 0 <= value <= 1:
    raise errors.FilteredNerfError(f'{binding}: must be in [0, 1], got {value}')


def _inverse(depth: float) -> float:
  """1 / depth, infinite at depth 0 (a scene whose near depth is 0 blurs its nearest points
  without bound)."""
  return 1 / depth if depth > 0 else float('inf')


def _random_vector(rng: jax.Array, lead: tuple, scale: float,
                   magnitude_range: float) -> jax.Array:
  """[lead..., 3]: zero with probability 1/3, else a uniform direction times a magnitude
  log-uniform in [scale / magnitude_range, scale]."""
  key_dir, key_mag, key_zero = jax.random.split(rng, 3)
  direction = jax.random.normal(key_dir, lead + (3,))
  direction = direction / jnp.maximum(1e-12, jnp.linalg.norm(direction, axis=-1, keepdims=True))
  magnitude = scale * jnp.exp(jax.random.uniform(
      key_mag, lead + (1,), minval=-jnp.log(magnitude_range), maxval=0.0))
  absent = jax.random.uniform(key_zero, lead + (1,)) < 1 / 3
  return jnp.where(absent, 0.0, direction * magnitude)


def perturb_in_order(filters: tuple, rng: jax.Array, rays: Rays) -> Rays:
  """Moves rays by one kernel sample of each filter, camera motion before the lens."""
  for i, f in enumerate(sorted(filters, key=lambda f: f.perturb_order)):
    rays = f.perturb(jax.random.fold_in(rng, i), rays)
  return rays


def describe_priors(filters: tuple, focal_px: float,
                    image_width: int) -> tuple[list[str], list[str]]:
  """Lines saying how far each filter's training prior blurs, in pixels, and warnings where that
  looks like a prior in the wrong units (priors are in dataset units, and a capture's units are
  its own): blur that never reaches a pixel, or that reaches across the image."""
  lines, warnings = [], []
  for blur in (b for f in filters for b in f.prior_blur_px(focal_px)):
    lines.append(f'{blur.what}: at most {blur.smallest_px:.3g} px at the prior\'s smallest '
                 f'value, {blur.largest_px:.3g} px at its largest ({blur.binding})')
    if blur.largest_px == float('inf'):
      warnings.append(f'{blur.binding}: the scene\'s near depth is 0, so the prior blurs the '
                      'nearest points without bound; set Config.near')
    elif blur.largest_px < 1:
      warnings.append(f'{blur.binding}: the training prior blurs at most {blur.largest_px:.2g} '
                      f'px; is it in {blur.units}?')
    elif blur.largest_px > image_width:
      warnings.append(f'{blur.binding}: the training prior blurs up to {blur.largest_px:.3g} px, '
                      f'more than the image is wide ({image_width} px); is it in {blur.units}?')
  return lines, warnings


def bind_to_scene(filters: tuple, near: float, far: float, world_scale: float) -> tuple:
  """The filters with the scene's depth range (scene units) and scale filled in."""
  return tuple(f.with_scene(near, far, world_scale) for f in filters)
