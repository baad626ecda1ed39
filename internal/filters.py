"""Filters: the kernels a model is trained on and conditioned on (DESIGN.md sections 2 to 5).

A filter is a small object that knows how to
  1. draw its parameters for training rays from a prior (`sample_params`; a fraction sharp),
     and set the sharp (identity) parameters (`identity_params`);
  2. perturb a ray by one sample of its kernel (`perturb`: training, and the Monte Carlo
     baseline);
  3. add its covariance to the Gaussians of a ray's samples (`covariance`);
  4. encode its parameters as MLP inputs (`features`).
Its parameters travel with the rays, in the `Rays` field it owns (`field`), in scene units. The
model, the training step and the renderer loop over `Model.filters` and never name a filter; a
model without filters traces none of this.

Filters are configured with gin where they live (`LensFilter.*`) and bound to a scene's depth
range and scale with `with_scene` before use.
"""

import dataclasses
from typing import Protocol

import gin
import jax
import jax.numpy as jnp

from internal import camera_utils
from internal import errors
from internal import ipe_filters

Rays = camera_utils.Rays


class Filter(Protocol):
  """The interface every filter implements (see the module docstring)."""
  field: str
  num_features: int

  def with_scene(self, near: float, far: float, world_scale: float) -> 'Filter': ...
  def sample_params(self, rng: jax.Array, rays: Rays) -> Rays: ...
  def identity_params(self, rays: Rays) -> Rays: ...
  def perturb(self, rng: jax.Array, rays: Rays) -> Rays: ...
  def covariance(self, rays: Rays, t_mean: jax.Array, t_var: jax.Array,
                 means: jax.Array) -> jax.Array: ...
  def features(self, rays: Rays) -> jax.Array: ...


@gin.configurable
@dataclasses.dataclass(frozen=True)
class LensFilter:
  """Thin-lens depth of field; parameters `Rays.lens` = (F, A) [..., 2], scene units.

  Attributes:
    aperture_shape: 'gaussian' (A is the per-axis std of the lens point) or 'disk' (A is the
      radius); the kernel trained on, and the shape Monte Carlo renders sample.
    aperture_range: (A_min, A_max) of the training prior, dataset units: A is log-uniform in it.
    sharp_fraction: fraction of training rays with A = 0 (the identity filter), so the sharp
      render stays as good as a plain model's.
    near, far: the scene's depth range (scene units), set by `with_scene`: the focus prior (F
      uniform in disparity 1/F over [near, far], where blur changes evenly) and the encoding.
    world_scale: scene units per dataset unit, set by `with_scene`.
  """
  aperture_shape: str = 'gaussian'
  aperture_range: tuple[float, float] = (0.01, 0.5)
  sharp_fraction: float = 0.2
  near: float = 0.0
  far: float = 0.0
  world_scale: float = 1.0
  field = 'lens'
  num_features = 2

  def __post_init__(self):
    if self.aperture_shape not in ipe_filters.APERTURE_SHAPES:
      raise errors.FilteredNerfError(f'LensFilter.aperture_shape: {self.aperture_shape!r} is not one of '
                       f'{ipe_filters.APERTURE_SHAPES}')
    if not 0 < self.aperture_range[0] < self.aperture_range[1]:
      raise errors.FilteredNerfError(f'LensFilter.aperture_range: need 0 < A_min < A_max, got '
                       f'{self.aperture_range}')

  def with_scene(self, near: float, far: float, world_scale: float) -> 'LensFilter':
    return dataclasses.replace(self, near=float(near), far=float(far),
                               world_scale=float(world_scale))

  def sample_params(self, rng: jax.Array, rays: Rays) -> Rays:
    key_focus, key_aperture, key_sharp = jax.random.split(rng, 3)
    shape = rays.near.shape
    disparity = jax.random.uniform(key_focus, shape, minval=1 / self.far, maxval=1 / self.near)
    log_a = jax.random.uniform(key_aperture, shape,
                               minval=jnp.log(self.aperture_range[0] * self.world_scale),
                               maxval=jnp.log(self.aperture_range[1] * self.world_scale))
    sharp = jax.random.uniform(key_sharp, shape) < self.sharp_fraction
    aperture = jnp.where(sharp, 0.0, jnp.exp(log_a))
    return rays.replace(lens=jnp.concatenate([1 / disparity, aperture], axis=-1))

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
                                   self.aperture_shape)


def bind_to_scene(filters: tuple, near: float, far: float, world_scale: float) -> tuple:
  """The filters with the scene's depth range (scene units) and scale filled in."""
  return tuple(f.with_scene(near, far, world_scale) for f in filters)
