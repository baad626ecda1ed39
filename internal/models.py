"""The Mip-NeRF 360 model: proposal sampling, Gaussian encoding, MLPs and compositing.

One rendering pass over a batch of rays is a loop over levels. Each level (1) samples intervals
along the rays from the previous level's weights (histogram resampling in normalised distance s),
(2) turns them into world-space Gaussians (conical frustums, contracted for unbounded scenes),
(3) evaluates an MLP on their integrated positional encoding, and (4) composites. Proposal levels
only predict density; the last level (the NeRF) also predicts colour.

Each MLP encodes the Gaussians either with the IPE (`encoding = 'ipe'`, Mip-NeRF) or with a
multi-resolution grid pre-filtered by the same Gaussians (`'grid'`, internal/grid_encoding.py):
several times faster to train on a CPU; both see the same covariances, so every filter works with
either.

Shapes: R rays, S samples per ray. MLPs see flat [R*S, features] arrays: dense layers on 3-D
inputs had a 2-5x slower backward pass on CPU (DESIGN.md section 8).
"""

import itertools
from typing import Callable, NamedTuple

import flax.linen as nn
import gin
import jax
import jax.numpy as jnp
import numpy as np

from internal import camera_utils
from internal import coord
from internal import errors
from internal import grid_encoding
from internal import image
from internal import render
from internal import stepfun


# The box the grid spans when the scene is contracted: the contraction's image, radius 2.
CONTRACTED_BOX = ((-2.0, -2.0, -2.0), (2.0, 2.0, 2.0))
# Per-sample inputs of `Model.blurred_view_density`: b and b * viewdir.
BLUR_FEATURES = 4
NERF_OPACITIES = ('density', 'occupancy')


class ScaledRayFeatures(NamedTuple):
  """Per-sample inputs that are a per-sample scale times per-ray features: sample n of ray r
  has the inputs scale[n] * per_ray[r] (N = R * S, the samples of a ray contiguous).

  A layer multiplies them by its weights once per ray and scales the product per sample, W
  multiply-adds per sample instead of E * W (`_InputDense`).

  Attributes:
    scale: [N] per-sample scales.
    per_ray: [R, E] per-ray features.
  """
  scale: jax.Array
  per_ray: jax.Array


class GridEncoding(nn.Module):
  """The multi-resolution grid of `grid_encoding.encode` and the box it spans.

  Parameters: 'level_<l>' [T_l, F], one table per level (initialised uniform in +-init_scale,
  instant-NGP's), and
  'box' [2, 3], the world (or contracted) box [lo, hi] mapped onto the unit cube. The box is
  initialised from `box` and never trained (the optimiser freezes it; gradients are stopped): it
  is saved with the model, so a trained model keeps the box it was trained in.

  Its sizes have no defaults of their own: `MLP`'s `grid_*` attributes hold them.
  """
  box: tuple
  num_levels: int
  min_resolution: int
  max_resolution: int
  log2_table_size: int
  features_per_level: int
  num_multisamples: int
  attenuation: str
  average: bool = True
  pattern_copies: int = 1
  init_scale: float = 1e-4

  @nn.compact
  def __call__(self, means: jax.Array, covs: jax.Array) -> jax.Array:
    """[N, L * F] features of the Gaussians ([N, 3], [N, 3, 3], world or contracted)."""
    resolutions = grid_encoding.level_resolutions(
        self.num_levels, self.min_resolution, self.max_resolution)
    sizes = grid_encoding.level_table_sizes(resolutions, 2**self.log2_table_size)
    init = lambda key, shape: jax.random.uniform(key, shape, minval=-self.init_scale,
                                                 maxval=self.init_scale)
    tables = [self.param(f'level_{l}', init, (size, self.features_per_level))
              for l, size in enumerate(sizes)]
    box = jax.lax.stop_gradient(
        self.param('box', lambda _: jnp.asarray(self.box, jnp.float32).reshape(2, 3)))
    unit_means, unit_covs = grid_encoding.normalize_to_box(means, covs, box)
    return grid_encoding.encode(tables, unit_means, unit_covs, resolutions,
                                self.num_multisamples, self.attenuation, self.average,
                                self.pattern_copies)


class MLP(nn.Module):
  """Density (and colour) of sample Gaussians.

  Attributes mirror MultiNeRF's: an encoding of the Gaussian feeds `net_depth` dense layers of
  `net_width` (with the input concatenated again after `skip_layer`); density comes from the last
  of them; colour from a bottleneck concatenated with the encoded view direction.

  `encoding` picks the Gaussian's encoding, decided when tracing: 'ipe' (`min_deg_point`,
  `max_deg_point`) or 'grid' (`GridEncoding`, under the parameter name 'grid', sized by the
  `grid_*` attributes; `grid_box` is set by the Model). With 'ipe' no grid code is traced.
  `grid_attenuation` ('isotropic' or 'residual', see internal/grid_encoding.py) is how the grid
  splits a Gaussian between multisamples and level attenuation; 'residual' keeps the detail
  across a long thin Gaussian (a motion streak). `grid_average` ('features' or 'outputs') is
  where the grid's multisamples are averaged: their features before the MLP (Zip-NeRF's), or
  the MLP's density (occupancy) and colour, each multisample through the MLP (K times its
  FLOPs; an experiment on the one-evaluation deficit, docs/depth_of_field.md).
  `grid_pattern_copies` > 1 reads the grid at that many fixed rotations of the multisample
  pattern (`grid_encoding.copy_pattern`: as many times the lookups, the same parameters), a
  render-time measurement of the pattern's quadrature error. `occupancy` (set by the Model)
  makes the first output log(1 - o) of an occupancy o = sigmoid(raw + density_bias) instead
  of a density.
  """
  net_depth: int = 8
  net_width: int = 256
  skip_layer: int = 4
  bottleneck_width: int = 256
  net_depth_viewdirs: int = 1
  net_width_viewdirs: int = 128
  min_deg_point: int = 0
  max_deg_point: int = 12
  deg_view: int = 4
  density_bias: float = -1.0
  rgb_padding: float = 0.001
  use_viewdirs: bool = True
  disable_rgb: bool = False
  encoding: str = 'ipe'
  ipe_basis: str = 'identity'
  grid_num_levels: int = 8
  grid_min_resolution: int = 16
  grid_max_resolution: int = 128
  grid_log2_table_size: int = 17
  grid_features_per_level: int = 2
  grid_multisamples: int = 6
  grid_attenuation: str = 'isotropic'
  grid_average: str = 'features'
  grid_pattern_copies: int = 1
  grid_box: tuple | None = None
  num_sample_features: int = 0
  occupancy: bool = False

  @nn.compact
  def __call__(
      self, means: jax.Array, covs: jax.Array, viewdirs: jax.Array | None,
      conditioning: jax.Array | None = None,
      sample_features: ScaledRayFeatures | None = None
  ) -> tuple[jax.Array, jax.Array | None]:
    """Evaluates the field.

    Args:
      means: [N, 3] Gaussian means (contracted for unbounded scenes).
      covs: [N, 3, 3] their covariances.
      viewdirs: [N, 3] unit view directions (unused if `disable_rgb` or not `use_viewdirs`).
      conditioning: [R, C] per-ray filter-parameter features, N = R * S with the samples of a
        ray contiguous, or [1, C] features of every ray, or None (no filters: no extra inputs,
        parameters or FLOPs). They act
        as extra inputs of the first layer (and of the layer after the skip), like features
        concatenated to the encoding, but their product with the weights is taken once per
        ray and added to every sample's pre-activation: S times fewer FLOPs.
      sample_features: extra per-sample inputs of the density trunk, E =
        `num_sample_features` of them (set by the Model) in the form of `ScaledRayFeatures`,
        or None: zeros, at no cost.

    Returns:
      density [N] (per unit world length, >= 0), or with `occupancy` log(1 - o) [N] (<= 0), and
      linear rgb [N, 3] in [-pad, 1 + pad], or None for a density-only (proposal) MLP.
    """
    # Layers are named as Flax would name them unnamed ('Dense_<k>' in order of creation), so
    # the layers that see the inputs can be `_InputDense`s with nn.Dense's parameters.
    names = (f'Dense_{k}' for k in itertools.count())
    dense = lambda width, **kw: nn.Dense(width, name=next(names), **kw)
    he_dense = lambda width: dense(width, kernel_init=nn.initializers.he_uniform())
    encoded = self._encode(means, covs)
    num_points = 1
    if self.encoding == 'grid' and self.grid_average == 'outputs':  # Each multisample apart.
      num_points = encoded.shape[1]
      encoded = encoded.reshape(-1, encoded.shape[-1])
      repeat = lambda a: jnp.repeat(a, num_points, axis=0)
      viewdirs = None if viewdirs is None else repeat(viewdirs)
      if sample_features is not None:
        sample_features = sample_features._replace(scale=repeat(sample_features.scale))
    x = encoded
    for i in range(self.net_depth):
      if i in (0, self.skip_layer):  # The layers that see the inputs.
        x = _InputDense(self.net_width, self.num_sample_features, name=next(names))(
            x, sample_features)
        if conditioning is not None:
          x = _add_per_ray(x, nn.Dense(self.net_width, use_bias=False,
                                       name=f'conditioning_{i}')(conditioning))
      else:
        x = he_dense(self.net_width)(x)
      x = nn.relu(x)
      if i == self.skip_layer - 1 and i < self.net_depth - 1:
        x = jnp.concatenate([x, encoded], axis=-1)
    raw_density = dense(1)(x)[..., 0] + self.density_bias
    density = (jax.nn.log_sigmoid(-raw_density) if self.occupancy
               else nn.softplus(raw_density))
    # Mean over the multisamples: of the density, or of the occupancy o (log(1 - o) is what
    # the MLP returns, so the mean of exp of it, in logs).
    by_point = lambda a: a.reshape((-1, num_points) + a.shape[1:])
    if num_points > 1:
      density = (jax.nn.logsumexp(by_point(density), axis=1) - np.log(num_points)
                 if self.occupancy else jnp.mean(by_point(density), axis=1))
    if self.disable_rgb:
      return density, None

    y = dense(self.bottleneck_width)(x)
    if self.use_viewdirs:
      y = jnp.concatenate([y, coord.pos_enc(viewdirs, 0, self.deg_view)], axis=-1)
    for _ in range(self.net_depth_viewdirs):
      y = nn.relu(he_dense(self.net_width_viewdirs)(y))
    rgb = nn.sigmoid(dense(3)(y)) * (1 + 2 * self.rgb_padding) - self.rgb_padding
    if num_points > 1:
      rgb = jnp.mean(by_point(rgb), axis=1)
    return density, rgb

  def _encode(self, means: jax.Array, covs: jax.Array) -> jax.Array:
    """[N, D] features of the Gaussians, pre-filtered by them (IPE or grid)."""
    if self.encoding == 'ipe':
      mean_b, var_b = coord.lift_and_diagonalize(means, covs, ipe_basis(self.ipe_basis))
      return coord.integrated_pos_enc(mean_b, var_b, self.min_deg_point, self.max_deg_point)
    if self.encoding != 'grid':
      raise errors.FilteredNerfError(
          f'{type(self).__name__}.encoding: {self.encoding!r} is not "ipe" or "grid"')
    if self.grid_box is None:
      raise errors.FilteredNerfError(
          'Model.grid_box: not set, and a bounded scene needs it for the grid encoding '
          '(train_utils.construct_model sets it from the training cameras)')
    name = type(self).__name__
    if self.grid_attenuation not in grid_encoding.ATTENUATIONS:
      raise errors.FilteredNerfError(
          f'{name}.grid_attenuation: {self.grid_attenuation!r} is not one of '
          f'{grid_encoding.ATTENUATIONS}')
    if self.grid_average not in ('features', 'outputs'):
      raise errors.FilteredNerfError(
          f'{name}.grid_average: {self.grid_average!r} is not "features" or "outputs"')
    if self.grid_multisamples not in grid_encoding.NUM_POINTS:
      raise errors.FilteredNerfError(
          f'{name}.grid_multisamples: must be one of {grid_encoding.NUM_POINTS}, got '
          f'{self.grid_multisamples}')
    if self.grid_pattern_copies < 1:
      raise errors.FilteredNerfError(
          f'{name}.grid_pattern_copies: must be at least 1, got {self.grid_pattern_copies}')
    if (self.grid_attenuation == 'residual'
        and self.grid_multisamples not in grid_encoding.RESIDUAL_NUM_POINTS):
      raise errors.FilteredNerfError(
          f'{name}.grid_attenuation: "residual" needs {name}.grid_multisamples in '
          f'{grid_encoding.RESIDUAL_NUM_POINTS}, got {self.grid_multisamples}')
    return GridEncoding(
        box=self.grid_box, num_levels=self.grid_num_levels,
        min_resolution=self.grid_min_resolution, max_resolution=self.grid_max_resolution,
        log2_table_size=self.grid_log2_table_size,
        features_per_level=self.grid_features_per_level,
        num_multisamples=self.grid_multisamples, attenuation=self.grid_attenuation,
        average=self.grid_average == 'features', pattern_copies=self.grid_pattern_copies,
        name='grid')(means, covs)


class _InputDense(nn.Module):
  """nn.Dense (He-uniform kernel) of [x, extra], x [N, D] and `extra` the num_extra trailing
  inputs (`ScaledRayFeatures`), with nn.Dense's parameters ('kernel' [D + num_extra, W], 'bias'
  [W]). extra = None stands for zeros and costs nothing: their rows of the kernel are not
  multiplied (decided when tracing)."""
  features: int
  num_extra: int

  @nn.compact
  def __call__(self, x: jax.Array, extra: ScaledRayFeatures | None) -> jax.Array:
    if extra is not None and extra.per_ray.shape[-1] != self.num_extra:
      raise errors.FilteredNerfError(
          f'{self.name}: {extra.per_ray.shape[-1]} extra inputs, the layer was built for '
          f'{self.num_extra}')
    width = x.shape[-1]
    kernel = self.param('kernel', nn.initializers.he_uniform(),
                        (width + self.num_extra, self.features))
    bias = self.param('bias', nn.initializers.zeros_init(), (self.features,))
    y = x @ kernel[:width] + bias
    if extra is not None:
      # (scale * f) @ K = scale * (f @ K): the product with the weights once per ray.
      y = _add_per_ray(y, extra.per_ray @ kernel[width:], extra.scale)
    return y


def _add_per_ray(x: jax.Array, per_ray: jax.Array,
                 scale: jax.Array | None = None) -> jax.Array:
  """x [R * S, W] (the samples of a ray contiguous) plus per_ray [R, W] on each of its samples
  (per_ray [1, W]: on every sample), times the sample's own scale [R * S] if given."""
  num_rays = per_ray.shape[0]
  added = per_ray[:, None, :]
  if scale is not None:
    added = scale.reshape(num_rays, -1, 1) * added
  return (x.reshape(num_rays, -1, x.shape[-1]) + added).reshape(x.shape)


def ipe_basis(name: str) -> np.ndarray:
  """The IPE's directions [3, D]: 'identity' (the axes, Mip-NeRF's diagonal IPE, D = 3), or
  'icosahedron_6' / 'icosahedron_21' (coord.icosahedron_basis with 1 / 2 subdivisions; 21 is
  Mip-NeRF 360's). Unlike the axes they keep the shape of flat and elongated Gaussians (a lens
  beam, a motion streak) in the encoding, for D / 3 times the encoding's width."""
  bases = {'identity': coord.identity_basis,
           'icosahedron_6': lambda: coord.icosahedron_basis(1),
           'icosahedron_21': lambda: coord.icosahedron_basis(2)}
  if name not in bases:
    raise errors.FilteredNerfError(
        f'MLP.ipe_basis: {name!r} is not one of {", ".join(sorted(bases))}')
  return bases[name]()


@gin.configurable
class PropMLP(MLP):
  """The proposal levels' density-only MLP (configured apart from the NeRF's)."""
  net_depth: int = 4
  net_width: int = 256
  disable_rgb: bool = True


@gin.configurable
class NerfMLP(MLP):
  """The final level's MLP."""


@gin.configurable
class Model(nn.Module):
  """Proposal levels followed by one NeRF level.

  Attributes:
    num_prop_samples: intervals per ray on each proposal level.
    num_nerf_samples: intervals per ray on the NeRF level.
    num_levels: proposal levels + 1.
    ray_warp: 'linear' (bounded scenes) or 'reciprocal' (unbounded): how s maps to depth.
    contract_scene: apply the scene contraction (unbounded scenes). Off: the Gaussians reach the
      encoding unchanged, and nothing of the contraction is traced.
    anneal_slope: slope of the annealing of proposal weights over training.
    resample_padding: added to weights before resampling, so no interval is ever unreachable.
    stop_level_grad: block gradients through the sampled interval endpoints.
    single_jitter: one jitter per ray (instead of per interval) when sampling.
    background: linear-RGB background behind the far plane; the dataset composites over the same
      colour (given in sRGB, as configs state colours).
    filters: the kernels the model is conditioned on (internal/filters.py), bound to the scene;
      each adds its covariance to every sample and its features to every MLP's input, and reads
      its parameters from the rays; rays without them (None) are at its identity, decided when
      tracing, and cost only its conditioning features.
    filter_conditioning: whether the filters' parameter features (`Filter.features`: lens
      focus and aperture, motion twist) are MLP inputs. Off, a filter reaches the model only
      through its covariances (and `blurred_view_density`'s blur scale): no conditioning
      inputs, parameters or FLOPs. Off in configs/dof_disk_grid.gin, where it measured better
      (above Monte Carlo 16 on every disk setting in two runs); on (the default) in every other
      filter config.
    blurred_view_density: with filters, the density of a blurred sample may depend on the view
      direction: each MLP's density trunk also takes b and b * viewdir, b the sample's blur
      scale (`blur_scale`, 0 for a sharp sample, so sharp density stays view-independent). A
      blurred occluder must become as transparent as the share of its footprint it covers,
      and the density that does so depends on how thick the occluder is along the ray.
    nerf_opacity: 'density' (volume rendering of a density, Mip-NeRF's) or 'occupancy': the
      NeRF level's MLP gives an occupancy o in [0, 1] per sample and opacities come from how it
      rises along the ray (`render.compute_occupancy_weights`), so a blurred occluder's
      occupancy, the share of the footprint it covers, lets the rest through whatever its
      thickness along the ray. Proposal levels keep densities (they only steer sampling).
    grid_box: ((lo), (hi)), the world box a grid encoding spans in a bounded scene (scene units;
      `train_utils.construct_model` sets it to the training rays' frustums, padded). Unused by
      IPE MLPs; a contracted scene's grid spans `CONTRACTED_BOX`. A trained model keeps the box
      it was trained with (it is saved among its parameters).
  """
  num_prop_samples: int = 64
  num_nerf_samples: int = 32
  num_levels: int = 2
  ray_warp: str = 'linear'
  contract_scene: bool = False
  anneal_slope: float = 10.0
  resample_padding: float = 0.0
  stop_level_grad: bool = True
  single_jitter: bool = True
  background: tuple[float, float, float] = (1.0, 1.0, 1.0)
  filters: tuple = ()
  filter_conditioning: bool = True
  blurred_view_density: bool = False
  nerf_opacity: str = 'density'
  grid_box: tuple | None = None

  @nn.compact
  def __call__(
      self, rng: jax.Array | None, rays: camera_utils.Rays, train_frac: jax.Array | float
  ) -> list[dict[str, jax.Array]]:
    """Renders a batch of rays.

    Args:
      rng: PRNG key for stratified jitter, or None for deterministic samples (rendering).
      rays: leaves [R, ...].
      train_frac: training progress in [0, 1] (annealing); 1 at render time.

    Returns:
      One dict per level, proposal levels first: 'sdist' [R, S+1], 'weights' [R, S]; the last
      level also 'rgb' [R, 3], 'acc' [R], 'depth' [R] (depth along the optical axis).
    """
    prop_mlp = PropMLP(name='PropMLP', **_mlp_inputs(self))
    nerf_mlp = nerf_level_mlp(self, name='NerfMLP')
    t_to_s, s_to_t = stepfun.construct_ray_warps(self.ray_warp, rays.near, rays.far)
    del t_to_s  # Sampling happens in s throughout; only s -> t is needed.
    sdist = jnp.broadcast_to(jnp.array([0.0, 1.0]), rays.near.shape[:-1] + (2,))
    logits = jnp.zeros(rays.near.shape[:-1] + (1,))
    renderings = []
    for level in range(self.num_levels):
      is_prop = level < self.num_levels - 1
      key = None if rng is None else jax.random.fold_in(rng, level)
      sdist = self._resample(key, sdist, logits, level, train_frac)
      tdist = s_to_t(sdist)
      density, rgb = evaluate_intervals(self, prop_mlp if is_prop else nerf_mlp, rays, tdist)
      if not is_prop and self.nerf_opacity == 'occupancy':
        weights = render.compute_occupancy_weights(density)  # `density` is log(1 - o) here.
      else:
        weights = render.compute_alpha_weights(density, tdist, rays.directions)
      level_out = {'sdist': sdist, 'weights': weights}
      if not is_prop:
        bg_rgb = image.srgb_to_linear(jnp.array(self.background))
        level_out.update(render.volumetric_rendering(rgb, weights, tdist, bg_rgb))
      renderings.append(level_out)
      logits = jnp.where(sdist[..., 1:] > sdist[..., :-1],
                         jnp.log(weights + self.resample_padding), -jnp.inf)
    return renderings

  def _resample(self, key, sdist, logits, level, train_frac):
    """Interval endpoints for `level`, drawn from the previous level's (annealed) weights."""
    num_samples = self.num_nerf_samples if level == self.num_levels - 1 else self.num_prop_samples
    if level > 0:
      logits = stepfun.anneal_exponent(train_frac, self.anneal_slope) * logits
      # -inf * 0 is nan: keep empty intervals empty.
      logits = jnp.where(jnp.isfinite(logits), logits, -jnp.inf)
    new_sdist = stepfun.sample_intervals(key, sdist, logits, num_samples, self.single_jitter)
    return jax.lax.stop_gradient(new_sdist) if self.stop_level_grad else new_sdist


def _mlp_inputs(model: Model) -> dict:
  """What every level's MLP of `model` takes besides its own configuration: the grid's box and
  the number of per-sample blur features."""
  box = CONTRACTED_BOX if model.contract_scene else model.grid_box
  blur_features = BLUR_FEATURES if model.blurred_view_density and model.filters else 0
  return {'grid_box': box, 'num_sample_features': blur_features}


def nerf_level_mlp(model: Model, name: str | None = None) -> NerfMLP:
  """The NeRF level's MLP of `model`, as the model builds it (name 'NerfMLP' there); unbound, it
  applies to the trained `params['NerfMLP']`."""
  if model.nerf_opacity not in NERF_OPACITIES:
    raise errors.FilteredNerfError(
        f'Model.nerf_opacity: {model.nerf_opacity!r} is not one of {NERF_OPACITIES}')
  return NerfMLP(name=name, occupancy=model.nerf_opacity == 'occupancy', **_mlp_inputs(model))


def evaluate_intervals(model: Model, mlp: Callable, rays: camera_utils.Rays,
                       tdist: jax.Array) -> tuple[jax.Array, jax.Array | None]:
  """One level's field at the Gaussians of the intervals `tdist` [R, S + 1] of `rays` [R]: the
  filters' covariances, the contraction and the conditioning wired as `model` does, then `mlp`
  (a level's MLP, bound inside the model or an applied one outside it). Returns density [R, S]
  (log(1 - o) for an occupancy MLP) and rgb [R, S, 3] (None for a density-only MLP)."""
  means, covs, t_mean, t_var = render.cast_rays(tdist, rays.origins, rays.directions,
                                                rays.radii)
  # Filters whose parameters the rays lack are at their identity, known when tracing: no
  # covariance and no blur features are computed for them (zero, at no cost), and their
  # conditioning is the constant of their identity.
  at_identity = lambda f: getattr(rays, f.field) is None
  blurring = [f for f in model.filters if not at_identity(f)]
  sample_features = None
  if blurring:
    filter_covs = sum(f.covariance(rays, t_mean, t_var, means) for f in blurring)
    if model.blurred_view_density:  # Inputs b and b * viewdir.
      sample_features = ScaledRayFeatures(
          scale=blur_scale(covs, filter_covs, rays.directions).reshape(-1),
          per_ray=jnp.concatenate([jnp.ones_like(rays.viewdirs[:, :1]), rays.viewdirs], -1))
    covs = covs + filter_covs
  if model.contract_scene:
    means, covs = coord.track_linearize(coord.contract, means, covs)
  num_rays, num_samples = means.shape[:2]
  per_sample = lambda x: jnp.broadcast_to(
      x[:, None, :], (num_rays, num_samples, x.shape[-1])).reshape(num_rays * num_samples, -1)
  # Without filter conditioning the filters act through their covariances alone.
  conditioned = model.filters if model.filter_conditioning else ()
  conditioning = None
  if conditioned and blurring:
    conditioning = jnp.concatenate(
        [jnp.broadcast_to(f.identity_features(), (num_rays, f.num_features)) if at_identity(f)
         else f.features(rays) for f in conditioned], -1)
  elif conditioned:  # The same for every ray: one row, which adds to samples like a bias.
    conditioning = np.concatenate([f.identity_features() for f in conditioned])[None]
  density, rgb = mlp(means.reshape(-1, 3), covs.reshape(-1, 3, 3), per_sample(rays.viewdirs),
                     conditioning, sample_features)
  density = density.reshape(num_rays, num_samples)
  rgb = None if rgb is None else rgb.reshape(num_rays, num_samples, 3)
  return density, rgb


def blur_scale(frustum_covs: jax.Array, filter_covs: jax.Array,
               directions: jax.Array) -> jax.Array:
  """log(1 + tr_perp(filter_covs) / tr_perp(frustum_covs)) [R, S]: a sample's blur across its
  ray, relative to its pinhole frustum's width there (about log(1 + (blur / pixel footprint)^2));
  0 for a sharp ray; dimensionless, so the same for every camera and scene scale.

  Args:
    frustum_covs, filter_covs: [R, S, 3, 3] world covariances of the conical frustum and of the
      filters (their sum is the sample's Gaussian).
    directions: [R, 3] ray directions; tr_perp(C) = tr(C) - d^T C d / |d|^2 is the trace of C
      across the ray (the along-ray part depends on the sample spacing, not on the blur).
  """
  unit = directions / jnp.linalg.norm(directions, axis=-1, keepdims=True)
  def across(c):
    along = jnp.einsum('ri,rsij,rj->rs', unit, c, unit)
    return jnp.trace(c, axis1=-2, axis2=-1) - along
  return jnp.log1p(across(filter_covs) / jnp.maximum(across(frustum_covs), 1e-20))


def render_image(
    render_fn: Callable[[camera_utils.Rays], dict[str, jax.Array]],
    rays: camera_utils.Rays, chunk_size: int) -> dict[str, np.ndarray]:
  """Renders an image chunk by chunk, so memory does not grow with the image size.

  Args:
    render_fn: maps rays with leaves [chunk_size, ...] to outputs [chunk_size, ...]; called with a
      fixed shape (the last chunk is padded) so it compiles once.
    rays: leaves [H, W, ...].
    chunk_size: rays per call.

  Returns:
    The outputs reassembled as numpy arrays [H, W, ...].
  """
  height, width = rays.origins.shape[:2]
  num_rays = height * width
  flat = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape((num_rays,) + x.shape[2:]), rays)
  chunks = []
  for start in range(0, num_rays, chunk_size):
    chunk = jax.tree_util.tree_map(lambda x: x[start:start + chunk_size], flat)
    pad = chunk_size - chunk.origins.shape[0]
    if pad:
      chunk = jax.tree_util.tree_map(
          lambda x: np.pad(x, [(0, pad)] + [(0, 0)] * (x.ndim - 1), mode='edge'), chunk)
    out = render_fn(chunk)
    chunks.append(jax.tree_util.tree_map(lambda x: np.asarray(x)[:chunk_size - pad], out))
  joined = jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *chunks)
  return jax.tree_util.tree_map(lambda x: x.reshape((height, width) + x.shape[1:]), joined)
