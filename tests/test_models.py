"""Tests of internal/models.py: shapes, ranges, determinism, chunked rendering."""

import gin
import jax
import numpy as np
import pytest

from conftest import synthetic_rays
from internal import errors
from internal import models


pytestmark = pytest.mark.usefixtures('small_mlps')


@pytest.mark.parametrize('contract_scene,ray_warp', [(False, 'linear'), (True, 'reciprocal')])
def test_outputs_have_the_documented_shapes_and_ranges(contract_scene, ray_warp):
  model = models.Model(num_prop_samples=12, num_nerf_samples=6, num_levels=3,
                       contract_scene=contract_scene, ray_warp=ray_warp)
  rays = synthetic_rays(10)
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)
  out = model.apply(params, jax.random.PRNGKey(1), rays, 0.5)
  assert len(out) == 3
  assert out[0]['sdist'].shape == (10, 13) and out[0]['weights'].shape == (10, 12)
  assert out[-1]['sdist'].shape == (10, 7) and out[-1]['rgb'].shape == (10, 3)
  assert np.all(np.asarray(out[-1]['acc']) <= 1 + 1e-5)
  depth = np.asarray(out[-1]['depth'])
  assert np.all((depth >= 2 - 1e-4) & (depth <= 6 + 1e-4))
  rgb = np.asarray(out[-1]['rgb'])
  assert np.all(np.isfinite(rgb)) and rgb.min() > -0.01 and rgb.max() < 1.01


def test_rendering_without_rng_is_deterministic_and_jitter_changes_samples():
  model = models.Model(num_prop_samples=8, num_nerf_samples=4)
  rays = synthetic_rays(5)
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)
  a = model.apply(params, None, rays, 1.0)[-1]['rgb']
  b = model.apply(params, None, rays, 1.0)[-1]['rgb']
  np.testing.assert_array_equal(a, b)
  s1 = model.apply(params, jax.random.PRNGKey(1), rays, 1.0)[-1]['sdist']
  s2 = model.apply(params, jax.random.PRNGKey(2), rays, 1.0)[-1]['sdist']
  assert not np.allclose(s1, s2)


def test_chunked_rendering_equals_one_call():
  model = models.Model(num_prop_samples=8, num_nerf_samples=4)
  rays = synthetic_rays(6 * 7)
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)
  render_fn = jax.jit(lambda r: model.apply(params, None, r, 1.0)[-1])
  whole = render_fn(rays)
  image_rays = jax.tree_util.tree_map(lambda x: x.reshape((6, 7) + x.shape[1:]), rays)
  chunked = models.render_image(render_fn, image_rays, chunk_size=5)  # 42 = 8 * 5 + 2: padded.
  np.testing.assert_allclose(chunked['rgb'].reshape(-1, 3), whole['rgb'], atol=1e-6)
  np.testing.assert_allclose(chunked['depth'].reshape(-1), whole['depth'], atol=1e-5)


def test_gin_bindings_reach_the_mlps():
  gin.parse_config('NerfMLP.net_width = 24')
  model = models.Model(num_prop_samples=4, num_nerf_samples=4)
  params = model.init(jax.random.PRNGKey(0), None, synthetic_rays(2), 1.0)['params']
  assert params['NerfMLP']['Dense_0']['kernel'].shape[-1] == 24
  assert params['PropMLP']['Dense_0']['kernel'].shape[-1] == 16


def test_per_ray_conditioning_reaches_exactly_its_own_rays_samples():
  # The conditioning is multiplied by its weights once per ray and added to that ray's samples
  # (contiguous in the flat [R * S] layout): changing ray 1's features changes its samples only.
  num_rays, num_samples = 3, 5
  rng = np.random.default_rng(0)
  means = rng.normal(size=(num_rays * num_samples, 3)).astype(np.float32)
  covs = np.broadcast_to(0.01 * np.eye(3, dtype=np.float32), (num_rays * num_samples, 3, 3))
  viewdirs = np.broadcast_to(np.array([0, 0, -1], np.float32), (num_rays * num_samples, 3))
  conditioning = rng.normal(size=(num_rays, 4)).astype(np.float32)
  mlp = models.MLP(net_depth=2, net_width=16, skip_layer=1, bottleneck_width=8,
                   net_width_viewdirs=8, max_deg_point=4)
  params = mlp.init(jax.random.PRNGKey(0), means, covs, viewdirs, conditioning)
  assert set(params['params']) >= {'conditioning_0', 'conditioning_1'}  # Input and skip layers.
  density, rgb = mlp.apply(params, means, covs, viewdirs, conditioning)
  changed = conditioning.copy()
  changed[1] += 1.0
  density2, rgb2 = mlp.apply(params, means, covs, viewdirs, changed)
  moved = np.any(np.abs(np.asarray(rgb2 - rgb)) > 1e-7, axis=-1) | (
      np.abs(np.asarray(density2 - density)) > 1e-7)
  np.testing.assert_array_equal(moved.reshape(num_rays, num_samples),
                                [[False] * num_samples, [True] * num_samples,
                                 [False] * num_samples])


def test_occupancy_nerf_level_renders_with_the_same_parameters_as_density():
  """Model.nerf_opacity = 'occupancy' changes what the NeRF's first output means, not the
  parameters: both models share one parameter tree. Its weights are those of
  `render.compute_occupancy_weights` of the NeRF's log(1 - o), which differ from the density's;
  the proposal level is untouched; a misspelt option names itself."""
  rays = synthetic_rays(16)
  density = models.Model(num_prop_samples=8, num_nerf_samples=6)
  occupancy = density.clone(nerf_opacity='occupancy')
  params = density.init(jax.random.PRNGKey(0), None, rays, 1.0)
  assert (jax.tree_util.tree_structure(params)
          == jax.tree_util.tree_structure(occupancy.init(jax.random.PRNGKey(0), None, rays, 1.0)))
  out_d = density.apply(params, None, rays, 1.0)
  out_o = occupancy.apply(params, None, rays, 1.0)
  np.testing.assert_array_equal(out_d[0]['weights'], out_o[0]['weights'])
  np.testing.assert_array_equal(out_d[-1]['sdist'], out_o[-1]['sdist'])
  weights = np.asarray(out_o[-1]['weights'])
  assert np.all(weights >= 0) and np.all(weights.sum(-1) <= 1 + 1e-5)
  assert np.abs(weights - np.asarray(out_d[-1]['weights'])).max() > 1e-3
  np.testing.assert_allclose(np.asarray(out_o[-1]['acc']), weights.sum(-1), atol=1e-6)
  with pytest.raises(errors.FilteredNerfError, match='Model.nerf_opacity'):
    density.clone(nerf_opacity='alpha').init(jax.random.PRNGKey(0), None, rays, 1.0)


@pytest.mark.parametrize('occupancy', [False, True])
def test_grid_outputs_average_is_the_mean_of_each_multisample_through_the_mlp(occupancy):
  """NerfMLP.grid_average = 'outputs': a Gaussian's density (occupancy: 1 - o averaged, in
  logs) and colour are the means over its K residual-mode multisamples of what the MLP gives
  a Gaussian at that point with only the residual's variance; with the features averaged
  instead they differ."""
  from internal import grid_encoding
  rng = np.random.default_rng(0)
  n, k = 10, 6
  means = rng.uniform(-0.5, 0.5, size=(n, 3)).astype(np.float32)
  axes = rng.normal(size=(n, 3, 3)).astype(np.float32)
  covs = 1e-4 * np.eye(3, dtype=np.float32) + 0.02 * axes @ np.transpose(axes, (0, 2, 1))
  viewdirs = np.broadcast_to(np.array([0, 0, -1], np.float32), (n, 3))
  mlp = lambda average: models.MLP(
      net_depth=1, net_width=16, bottleneck_width=8, net_width_viewdirs=8, encoding='grid',
      grid_box=((-1.0,) * 3, (1.0,) * 3), grid_num_levels=4, grid_max_resolution=64,
      grid_log2_table_size=10, grid_multisamples=k, grid_attenuation='residual',
      grid_average=average, occupancy=occupancy)
  params = mlp('features').init(jax.random.PRNGKey(0), means, covs, viewdirs)
  # Tables as a trained model's, not init's +-1e-4 (under which the MLP is nearly linear).
  params = jax.tree_util.tree_map_with_path(
      lambda path, x: (rng.normal(size=x.shape).astype(np.float32)
                       if 'level_' in jax.tree_util.keystr(path) else x), params)
  # The points, and the variance their levels are attenuated by, as the residual mode makes
  # them (in the unit cube: the box [-1, 1]^3 halves lengths); a one-point isotropic MLP with
  # the same parameters reads a point with that variance alone.
  unit_covs = covs / 4
  residual = np.asarray(grid_encoding.harmonic_variance(unit_covs))
  spread = unit_covs - residual[:, None, None] * np.eye(3, dtype=np.float32)
  points = 2 * np.asarray(grid_encoding.multisample((means + 1) / 2, spread,
                                                    grid_encoding.spread_offsets(k))) - 1
  variance = residual + (np.trace(spread, axis1=1, axis2=2)
                         * grid_encoding.spacing_variance_fraction(k))
  point_covs = np.repeat(4 * variance, k)[:, None, None] * np.eye(3, dtype=np.float32)
  one_point = mlp('features').clone(grid_multisamples=1, grid_attenuation='isotropic')
  density_k, rgb_k = one_point.apply(params, points.reshape(-1, 3), point_covs,
                                     np.repeat(viewdirs, k, axis=0))
  density_k, rgb_k = np.asarray(density_k).reshape(n, k), np.asarray(rgb_k).reshape(n, k, 3)
  expected = (np.log(np.mean(np.exp(density_k), 1)) if occupancy else density_k.mean(1))
  density, rgb = mlp('outputs').apply(params, means, covs, viewdirs)
  np.testing.assert_allclose(density, expected, rtol=1e-4, atol=1e-6)
  np.testing.assert_allclose(rgb, rgb_k.mean(1), atol=1e-5)
  density_f, rgb_f = mlp('features').apply(params, means, covs, viewdirs)
  assert np.abs(np.asarray(rgb_f) - np.asarray(rgb)).max() > 1e-4
