"""Tests of internal/grid_encoding.py against brute force, and of the grid-encoded model.

Brute-force references: a per-vertex numpy trilinear interpolation, and Monte Carlo averages of
a level's features over Gaussian samples.
"""

import gin
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from internal import configs
from internal import datasets
from internal import errors
from internal import filters
from internal import grid_encoding as ge
from conftest import synthetic_rays
from internal import models
from internal import train_utils


def _dense_level(resolution: int, values_fn) -> tuple[list, tuple]:
  """One dense level (tables, resolutions) whose vertex (i, j, k) holds values_fn(i, j, k) [F]."""
  idx = np.arange(resolution + 1)
  i, j, k = np.meshgrid(idx, idx, idx, indexing='ij')
  ijk = np.stack([i, j, k], -1).reshape(-1, 3)
  rows = np.asarray(ge.vertex_index(jnp.asarray(ijk), resolution, (resolution + 1)**3))
  table = np.zeros(((resolution + 1)**3, values_fn(0, 0, 0).shape[-1]), np.float32)
  table[rows] = values_fn(ijk[:, 0], ijk[:, 1], ijk[:, 2]).T.reshape(-1, table.shape[1])
  return [jnp.asarray(table)], (resolution,)


def _smooth(period: float, axis: int = 0):
  """Level features [2, ...] varying smoothly over `period` cells along `axis` (sin, cos)."""
  def fn(i, j, k):
    c = np.asarray([i, j, k], np.float64)[axis] * 2 * np.pi / period
    return np.stack([np.sin(c + 0.3), np.cos(0.5 * c)]).astype(np.float32)
  return fn


def _random_cov(rng, n, scale):
  a = rng.normal(size=(n, 3, 3)) * scale
  return (a @ np.swapaxes(a, -1, -2)).astype(np.float32)


def _random_tables(rng, resolutions, max_table_size, features):
  return [jnp.asarray(rng.normal(size=(size, features)).astype(np.float32))
          for size in ge.level_table_sizes(resolutions, max_table_size)]


def _monte_carlo(tables, resolutions, mean, cov, num=1 << 16, seed=0):
  """E_{x ~ N(mean, cov)}[f_l(x)] [N, L, F] by brute force."""
  rng = np.random.default_rng(seed)
  out = []
  for m, c in zip(mean, cov):
    x = rng.multivariate_normal(m, c, size=num, method='eigh').astype(np.float32)
    out.append(np.mean(np.asarray(ge.grid_lookup(tables, jnp.asarray(x), resolutions)), 0))
  return np.stack(out)


def test_level_resolutions_and_tables_are_dense_where_the_vertices_fit():
  resolutions = ge.level_resolutions(8, 16, 256)
  assert resolutions[0] == 16 and resolutions[-1] == 256
  assert all(b > a for a, b in zip(resolutions, resolutions[1:]))
  sizes = ge.level_table_sizes(resolutions, 2**17)
  assert sizes[0] == 17**3 and sizes[-1] == 2**17


def test_dense_levels_index_every_vertex_once_and_hashed_levels_stay_in_the_table():
  n = 7
  idx = np.arange(n + 1)
  ijk = np.stack(np.meshgrid(idx, idx, idx, indexing='ij'), -1).reshape(-1, 3)
  rows = np.asarray(ge.vertex_index(jnp.asarray(ijk), n, (n + 1)**3))
  assert sorted(rows.tolist()) == list(range((n + 1)**3))
  n, size = 300, 2**14
  ijk = np.random.default_rng(0).integers(0, n + 1, size=(10000, 3))
  rows = np.asarray(ge.vertex_index(jnp.asarray(ijk), n, size))
  assert rows.min() >= 0 and rows.max() < size
  assert len(np.unique(rows)) > 0.4 * size  # Spread over the table, not a few rows.


def test_plain_lookup_matches_brute_force_trilinear_interpolation():
  rng = np.random.default_rng(1)
  resolutions = (3, 5, 40)
  tables = _random_tables(rng, resolutions, 2**10, 2)  # Dense, dense, hashed.
  x = rng.uniform(-0.1, 1.1, size=(50, 3)).astype(np.float32)  # Some outside the cube.
  got = np.asarray(ge.grid_lookup(tables, jnp.asarray(x), resolutions))
  for level, (n, table) in enumerate(zip(resolutions, tables)):
    pos = np.clip(x, 0, 1) * n
    base = np.clip(np.floor(pos), 0, n - 1)
    frac = pos - base
    want = np.zeros((len(x), 2))
    for corner in np.ndindex(2, 2, 2):
      vertex = (base + corner).astype(np.int32)
      w = np.prod(np.where(np.array(corner) == 1, frac, 1 - frac), axis=-1)
      rows = np.asarray(ge.vertex_index(jnp.asarray(vertex), n, table.shape[0]))
      want += w[:, None] * np.asarray(table)[rows]
    np.testing.assert_allclose(got[:, level], want, rtol=1e-5, atol=1e-5)


def test_zero_covariance_gives_exactly_the_plain_lookup():
  rng = np.random.default_rng(2)
  resolutions = ge.level_resolutions(4, 4, 64)
  tables = _random_tables(rng, resolutions, 2**12, 3)
  mean = jnp.asarray(rng.uniform(size=(20, 3)).astype(np.float32))
  plain = ge.grid_lookup(tables, mean, resolutions).reshape(20, -1)
  encoded = ge.encode(tables, mean, jnp.zeros((20, 3, 3)), resolutions, 1)
  np.testing.assert_array_equal(np.asarray(encoded), np.asarray(plain))
  for k in (4, 6, 12):  # The mean of k equal lookups: equal up to float32 rounding.
    encoded = ge.encode(tables, mean, jnp.zeros((20, 3, 3)), resolutions, k)
    np.testing.assert_allclose(np.asarray(encoded), np.asarray(plain), rtol=3e-7, atol=3e-7)


@pytest.mark.parametrize('offsets', ['4', '6', '12', 'rotated'])
def test_multisamples_have_the_gaussians_mean_and_covariance(offsets):
  offsets = ge.rotated_offsets() if offsets == 'rotated' else ge.unit_offsets(int(offsets))
  rng = np.random.default_rng(3)
  mean = rng.uniform(size=(30, 3)).astype(np.float32)
  cov = _random_cov(rng, 30, 0.1)
  cov[0] = 0.0
  cov[1] = np.outer([1.0, 2.0, -1.0], [1.0, 2.0, -1.0]) * 1e-3  # Rank one: a motion streak.
  points = np.asarray(ge.multisample(jnp.asarray(mean), jnp.asarray(cov), offsets), np.float64)
  np.testing.assert_allclose(points.mean(1), mean, atol=1e-6)
  centred = points - points.mean(1, keepdims=True)
  sample_cov = np.einsum('nki,nkj->nij', centred, centred) / len(offsets)
  np.testing.assert_allclose(sample_cov, cov, rtol=1e-4, atol=1e-6 * np.abs(cov).max())


def test_cholesky_factors_full_singular_and_zero_covariances():
  rng = np.random.default_rng(4)
  cov = _random_cov(rng, 5, 1.0)
  cov[1] = np.diag([1.0, 0.0, 1e-3])
  cov[2] = np.outer([0.3, -1.0, 2.0], [0.3, -1.0, 2.0])
  cov[3] = 0.0
  chol = np.asarray(ge.cholesky_3x3(jnp.asarray(cov)), np.float64)
  assert np.all(np.isfinite(chol)) and np.all(np.triu(chol, 1) == 0)
  rebuilt = chol @ np.swapaxes(chol, -1, -2)
  tol = 1e-4 * np.abs(cov).max(axis=(1, 2))[:, None, None] + 1e-12
  assert np.all(np.abs(rebuilt - cov) <= tol)
  assert np.all(chol[3] == 0)


def test_multisample_average_matches_monte_carlo_over_the_gaussian_on_a_smooth_level():
  # Features varying over 12 cells, Gaussians up to 1.5 cells wide (per-axis std): the
  # multisample average is the Gaussian average to 0.02 (features of amplitude 1), where the
  # Gaussian average itself differs from the lookup at the mean by up to ~0.3.
  n = 24
  tables, resolutions = _dense_level(n, _smooth(period=12.0, axis=0))
  rng = np.random.default_rng(5)
  mean = rng.uniform(0.25, 0.75, size=(12, 3)).astype(np.float32)
  cov = _random_cov(rng, 12, 1.0)
  cov *= ((1.5 / n)**2 / np.max(np.linalg.eigvalsh(cov), axis=-1))[:, None, None]
  mc = _monte_carlo(tables, resolutions, mean, cov)
  at_mean = np.asarray(ge.grid_lookup(tables, jnp.asarray(mean), resolutions))
  points = ge.multisample(jnp.asarray(mean), jnp.asarray(cov), ge.unit_offsets(6))
  ms = np.asarray(ge.grid_lookup(tables, points.reshape(-1, 3), resolutions))
  ms = ms.reshape(12, 6, 1, 2).mean(1)
  assert np.abs(mc - at_mean).max() > 0.1  # The blur is visible ...
  np.testing.assert_allclose(ms, mc, atol=0.02)  # ... and the six points capture it.


def test_level_weight_is_the_gaussian_mass_within_one_cell():
  # w_l = P(|x| < 1/(2 n_l)) for x ~ N(0, tr(Sigma)/3), by Monte Carlo, to 0.005.
  rng = np.random.default_rng(6)
  resolutions = (4, 16, 64, 256)
  cov = _random_cov(rng, 6, 0.02)
  w = np.asarray(ge.level_weights(jnp.asarray(cov), resolutions))
  s2 = np.trace(cov, axis1=1, axis2=2) / 3
  x = rng.normal(size=(1 << 18,))
  for i in range(len(cov)):
    for l, n in enumerate(resolutions):
      mass = np.mean(np.abs(x * np.sqrt(s2[i])) < 0.5 / n)
      assert abs(w[i, l] - mass) < 0.005
  assert np.all(np.diff(w, axis=1) < 0)  # Finer levels fade first.


def test_encoding_equals_the_monte_carlo_average_where_the_gaussian_is_small_against_cells():
  # sigma n <= 0.15 (so w_l > 0.9999) and features varying over 3 cells: the encoding, level
  # weight included, is the Gaussian average to 0.02, where that average differs from the
  # lookup at the mean by ~0.05 (features of amplitude 1).
  n = 24
  tables, resolutions = _dense_level(n, _smooth(period=3.0, axis=0))
  rng = np.random.default_rng(5)
  mean = rng.uniform(0.25, 0.75, size=(12, 3)).astype(np.float32)
  cov = _random_cov(rng, 12, 1.0)
  cov *= ((0.15 / n)**2 / np.max(np.linalg.eigvalsh(cov), axis=-1))[:, None, None]
  mc = _monte_carlo(tables, resolutions, mean, cov)
  at_mean = np.asarray(ge.grid_lookup(tables, jnp.asarray(mean), resolutions))
  encoded = np.asarray(ge.encode(tables, jnp.asarray(mean), jnp.asarray(cov),
                                 resolutions)).reshape(mc.shape)
  assert np.abs(mc - at_mean).max() > 0.04
  np.testing.assert_allclose(encoded, mc, atol=0.02)


def test_fine_levels_fade_like_their_monte_carlo_average_when_the_gaussian_spans_cells():
  # A random (hashed) level under a Gaussian ~2-4 cells wide: its Gaussian average is small.
  # The encoding is too: its RMS over many Gaussians is within a factor 2 of the Monte Carlo
  # average's, while the plain lookup's is ~4x larger.
  rng = np.random.default_rng(8)
  resolutions = (64,)
  tables = _random_tables(rng, resolutions, 2**12, 1)
  num = 40
  mean = rng.uniform(0.2, 0.8, size=(num, 3)).astype(np.float32)
  sigma = rng.uniform(2, 4, size=num) / 64
  cov = (sigma[:, None, None]**2 * np.eye(3)).astype(np.float32)
  rms = lambda a: float(np.sqrt(np.mean(np.square(a))))
  mc = rms(_monte_carlo(tables, resolutions, mean, cov, num=1 << 13))
  encoded = rms(ge.encode(tables, jnp.asarray(mean), jnp.asarray(cov), resolutions))
  plain = rms(ge.grid_lookup(tables, jnp.asarray(mean), resolutions))
  assert 0.5 * mc < encoded < 2 * mc, (encoded, mc)
  assert plain > 3 * mc


def test_anisotropic_covariance_blurs_along_its_long_axis_only():
  # Features varying along x, or along y, over 8 cells; a Gaussian 2 cells long in x and 0.05
  # cell wide in y and z: the x-varying features are averaged away, the y-varying ones kept.
  n = 24
  along_x, resolutions = _dense_level(n, _smooth(period=8.0, axis=0))
  along_y, _ = _dense_level(n, _smooth(period=8.0, axis=1))
  rng = np.random.default_rng(9)
  mean = jnp.asarray(rng.uniform(0.3, 0.7, size=(16, 3)).astype(np.float32))
  cov = jnp.asarray(np.diag([(2.0 / n)**2, (0.05 / n)**2, (0.05 / n)**2]).astype(np.float32))
  cov = jnp.broadcast_to(cov, (16, 3, 3))
  change = lambda t: np.abs(np.asarray(
      ge.encode(t, mean, cov, resolutions) / ge.level_weights(cov, resolutions)
      - ge.grid_lookup(t, mean, resolutions).reshape(16, -1))).max()
  assert change(along_x) > 0.3
  assert change(along_y) < 0.02


@pytest.mark.parametrize('attenuation', ge.ATTENUATIONS)
def test_gradients_are_finite_for_zero_singular_and_wide_covariances(attenuation):
  rng = np.random.default_rng(10)
  resolutions = ge.level_resolutions(3, 4, 32)
  tables = _random_tables(rng, resolutions, 2**10, 2)
  mean = jnp.asarray(rng.uniform(size=(4, 3)).astype(np.float32))
  cov = np.stack([np.zeros((3, 3)), np.outer([1, 2, 3], [1, 2, 3]) * 1e-4,
                  np.diag([1e-2, 0, 0]), np.eye(3) * 10.0]).astype(np.float32)
  loss = lambda t, m, c: jnp.sum(ge.encode(t, m, c, resolutions, 6, attenuation) ** 2)
  grads = jax.grad(loss, argnums=(0, 1, 2))(tables, mean, jnp.asarray(cov))
  for g in jax.tree_util.tree_leaves(grads):
    assert np.all(np.isfinite(np.asarray(g)))
  assert all(np.abs(np.asarray(g)).sum() > 0 for g in grads[0])


def test_frustum_box_holds_every_sample_between_near_and_far():
  rng = np.random.default_rng(11)
  origins = rng.normal(size=(200, 3)) * 4
  directions = rng.normal(size=(200, 3))
  box = ge.frustum_box(origins, directions, 2.0, 6.0)
  t = rng.uniform(2.0, 6.0, size=(200, 1))
  points = origins + t * directions
  assert np.all(points >= box[0]) and np.all(points <= box[1])


# --- The grid-encoded model ----------------------------------------------------------------

_GRID_BINDINGS = """
  PropMLP.encoding = 'grid'
  PropMLP.net_depth = 1
  PropMLP.net_width = 16
  PropMLP.grid_num_levels = 3
  PropMLP.grid_max_resolution = 32
  PropMLP.grid_log2_table_size = 12
  PropMLP.grid_multisamples = 1
  NerfMLP.encoding = 'grid'
  NerfMLP.net_depth = 1
  NerfMLP.net_width = 16
  NerfMLP.bottleneck_width = 16
  NerfMLP.net_width_viewdirs = 16
  NerfMLP.grid_num_levels = 4
  NerfMLP.grid_max_resolution = 64
  NerfMLP.grid_log2_table_size = 12
"""


@pytest.fixture
def grid_mlps():
  gin.clear_config()
  gin.parse_config(_GRID_BINDINGS)
  yield
  gin.clear_config()


def _leaf_paths(tree):
  return {jax.tree_util.keystr(p): np.shape(x)
          for p, x in jax.tree_util.tree_flatten_with_path(tree)[0]}


@pytest.mark.usefixtures('small_mlps')
def test_ipe_models_keep_their_parameter_tree_and_plain_adam():
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, grid_box=((0,) * 3, (1,) * 3))
  params = model.init(jax.random.PRNGKey(0), None, synthetic_rays(3), 1.0)['params']
  # The tree of the IPE model before grid encodings existed (tests/conftest.py's small MLPs).
  assert _leaf_paths(params) == {
      "['NerfMLP']['Dense_0']['bias']": (32,), "['NerfMLP']['Dense_0']['kernel']": (72, 32),
      "['NerfMLP']['Dense_1']['bias']": (32,), "['NerfMLP']['Dense_1']['kernel']": (32, 32),
      "['NerfMLP']['Dense_2']['bias']": (1,), "['NerfMLP']['Dense_2']['kernel']": (32, 1),
      "['NerfMLP']['Dense_3']['bias']": (16,), "['NerfMLP']['Dense_3']['kernel']": (32, 16),
      "['NerfMLP']['Dense_4']['bias']": (16,), "['NerfMLP']['Dense_4']['kernel']": (43, 16),
      "['NerfMLP']['Dense_5']['bias']": (3,), "['NerfMLP']['Dense_5']['kernel']": (16, 3),
      "['PropMLP']['Dense_0']['bias']": (16,), "['PropMLP']['Dense_0']['kernel']": (72, 16),
      "['PropMLP']['Dense_1']['bias']": (1,), "['PropMLP']['Dense_1']['kernel']": (16, 1)}
  for config in (configs.Config(), configs.Config(grad_max_norm=0.0)):
    state = train_utils.create_optimizer(config, params).init(params)
    plain = optax.adam(train_utils.learning_rate_schedule(config))  # What it was before.
    if config.grad_max_norm > 0:
      plain = optax.chain(optax.clip_by_global_norm(config.grad_max_norm), plain)
    plain = plain.init(params)
    assert jax.tree_util.tree_structure(state) == jax.tree_util.tree_structure(plain)
  assert set(jax.tree_util.tree_leaves(train_utils.param_labels(params))) == {'mlp'}


@pytest.mark.usefixtures('grid_mlps')
def test_grid_model_holds_tables_and_a_box_under_grid():
  box = ((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, grid_box=box)
  rays = synthetic_rays(5)
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)['params']
  for mlp in ('NerfMLP', 'PropMLP'):
    np.testing.assert_array_equal(params[mlp]['grid']['box'], np.array(box, np.float32))
  sizes = ge.level_table_sizes(ge.level_resolutions(4, 16, 64), 2**12)
  assert {k: v.shape for k, v in params['NerfMLP']['grid'].items()} == dict(
      box=(2, 3), **{f'level_{l}': (size, 2) for l, size in enumerate(sizes)})
  assert params['NerfMLP']['Dense_0']['kernel'].shape[0] == 4 * 2
  labels = train_utils.param_labels(params)
  assert labels['NerfMLP']['grid'] == dict(box='frozen', **{f'level_{l}': 'grid' for l in range(4)})
  assert labels['NerfMLP']['Dense_0']['kernel'] == 'mlp'
  out = model.apply({'params': params}, jax.random.PRNGKey(1), rays, 0.5)[-1]
  assert np.all(np.isfinite(np.asarray(out['rgb'])))
  with pytest.raises(errors.FilteredNerfError, match='grid_box'):
    models.Model(num_prop_samples=8, num_nerf_samples=4).init(jax.random.PRNGKey(0), None,
                                                               rays, 1.0)


@pytest.mark.usefixtures('grid_mlps')
def test_residual_grid_model_renders_and_bad_attenuations_are_user_errors():
  box = ((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
  rays = synthetic_rays(5)
  init = lambda: models.Model(num_prop_samples=8, num_nerf_samples=4, grid_box=box).init(
      jax.random.PRNGKey(0), None, rays, 1.0)['params']
  render = lambda params: np.asarray(models.Model(
      num_prop_samples=8, num_nerf_samples=4, grid_box=box).apply(
          {'params': params}, None, rays, 1.0)[-1]['rgb'])
  gin.parse_config("NerfMLP.grid_attenuation = 'residual'")
  params = init()  # Same parameters as the isotropic model: only the encoding's reading differs.
  one_copy = render(params)
  assert np.all(np.isfinite(one_copy))
  gin.parse_config("NerfMLP.grid_attenuation = 'anisotropic'")
  with pytest.raises(errors.FilteredNerfError, match='NerfMLP.grid_attenuation'):
    init()
  gin.parse_config("NerfMLP.grid_attenuation = 'isotropic'\nNerfMLP.grid_multisamples = 5")
  with pytest.raises(errors.FilteredNerfError, match=r'NerfMLP.grid_multisamples: must be one of'):
    init()
  gin.parse_config("NerfMLP.grid_attenuation = 'residual'\nNerfMLP.grid_multisamples = 4")
  with pytest.raises(errors.FilteredNerfError, match=r'grid_multisamples in \(6, 12\)'):
    init()
  # Copies of the multisample pattern read the same parameters, and reach the encoding.
  gin.parse_config("NerfMLP.grid_attenuation = 'residual'\nNerfMLP.grid_multisamples = 6\n"
                   "NerfMLP.grid_pattern_copies = 3")
  three_copies = render(params)
  assert np.all(np.isfinite(three_copies))
  assert not np.allclose(three_copies, one_copy, rtol=0, atol=1e-7)
  gin.parse_config("NerfMLP.grid_pattern_copies = 0")
  with pytest.raises(errors.FilteredNerfError, match='NerfMLP.grid_pattern_copies: must be at'):
    init()


@pytest.mark.usefixtures('grid_mlps')
def test_a_submodule_binding_changed_in_process_gets_a_render_program_of_its_own():
  # The shared render compilations are per model; a NerfMLP binding is read when the model is
  # traced and is no field of the Model, so an equal Model under another binding must not
  # reuse the first trace (a benchmark sweeping a binding once silently did).
  box = ((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
  rays = synthetic_rays(5)
  gin.parse_config("NerfMLP.grid_attenuation = 'residual'")
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, grid_box=box)
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)['params']
  renders = {}
  for copies in (1, 3):
    gin.parse_config(f'NerfMLP.grid_pattern_copies = {copies}')
    renders[copies] = np.asarray(train_utils.make_render_fn(model, params)(rays)['rgb'])
    direct = model.apply({'params': params}, None, rays, 1.0)[-1]['rgb']
    np.testing.assert_allclose(renders[copies], direct, rtol=0, atol=1e-6)
  assert not np.allclose(renders[3], renders[1], rtol=0, atol=1e-7)


def test_grid_model_trains_with_its_own_table_learning_rate_and_a_fixed_box(blender_scene):
  bindings = [f"Config.data_dir = '{blender_scene}'"] + _GRID_BINDINGS.split('\n')
  bindings = [b for b in bindings if b.strip()]

  def first_step(multiplier):
    config = configs.load_config(['configs/debug.gin'],
                                 bindings + [f'Config.grid_lr_multiplier = {multiplier}',
                                             'Config.lr_warmup_steps = 0'])
    split = datasets.load_split(blender_scene, 'train')
    mesh = train_utils.make_mesh()
    model = train_utils.construct_model(config, split)
    state = train_utils.create_train_state(model, config, mesh)
    before = jax.device_get(state.params)
    step = train_utils.TrainStep(model, config, mesh)
    batcher = train_utils.RayBatcher(split, config.batch_size, 0, mesh)
    for i in range(2):  # The schedule starts at 0: the second step is the first move.
      state, stats = step(state, batcher(i))
      assert bool(stats['finite'])
    after = jax.device_get(state.params)
    return jax.tree_util.tree_map(lambda a, b: np.abs(a - b).max(), after, before)

  one, ten = first_step(1.0), first_step(10.0)
  for mlp in ('NerfMLP', 'PropMLP'):
    assert one[mlp]['grid']['box'] == 0 and ten[mlp]['grid']['box'] == 0
    # Adam's moments do not depend on the learning rate: its first move scales with it.
    np.testing.assert_allclose(ten[mlp]['grid']['level_0'], 10 * one[mlp]['grid']['level_0'],
                               rtol=1e-3)
    np.testing.assert_allclose(ten[mlp]['Dense_0']['kernel'], one[mlp]['Dense_0']['kernel'],
                               rtol=1e-5)
    assert one[mlp]['grid']['level_0'] > 0


def test_a_trained_grid_model_keeps_its_box_whatever_split_builds_it(blender_scene):
  config = configs.load_config(['configs/debug.gin'], [f"Config.data_dir = '{blender_scene}'"]
                               + [b for b in _GRID_BINDINGS.split('\n') if b.strip()])
  train = train_utils.construct_model(config, datasets.load_split(blender_scene, 'train'))
  test = train_utils.construct_model(config, datasets.load_split(blender_scene, 'test'))
  assert train.grid_box != test.grid_box  # Each split's frustums ...
  rays = synthetic_rays(6)
  params = train.init(jax.random.PRNGKey(0), None, rays, 1.0)['params']
  a = train.apply({'params': params}, None, rays, 1.0)[-1]['rgb']
  b = test.apply({'params': params}, None, rays, 1.0)[-1]['rgb']
  np.testing.assert_array_equal(np.asarray(a), np.asarray(b))  # ... but the trained box rules.


@pytest.mark.usefixtures('grid_mlps')
def test_filter_conditioning_reaches_the_grid_decoders_and_the_lens_blurs():
  lens = filters.LensFilter().with_scene(2.0, 6.0, 1.0)
  box = ((-6.0,) * 3, (6.0,) * 3)
  plain = models.Model(num_prop_samples=8, num_nerf_samples=4, grid_box=box)
  model = plain.clone(filters=(lens,))
  rays = synthetic_rays(16)
  p_plain = plain.init(jax.random.PRNGKey(0), None, rays, 1.0)['params']
  params = model.init(jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0)['params']
  for mlp in ('NerfMLP', 'PropMLP'):  # As for IPE MLPs (tests/test_filters.py).
    assert 'conditioning_0' not in p_plain[mlp]
    assert params[mlp]['conditioning_0']['kernel'].shape[0] == lens.num_features
    assert params[mlp]['Dense_0']['kernel'].shape == p_plain[mlp]['Dense_0']['kernel'].shape
  # Tables of visible magnitude, so that blurring them changes the render.
  params = jax.tree_util.tree_map_with_path(
      lambda p, x: x * 1e4 if 'level_' in jax.tree_util.keystr(p) else x, params)
  render = train_utils.make_render_fn(model, params)
  with_lens = lambda a: rays.replace(lens=np.broadcast_to(np.float32([3.0, a]), (16, 2)))
  sharp, blurred = render(with_lens(0.0))['rgb'], render(with_lens(0.3))['rgb']
  assert np.abs(np.asarray(blurred) - np.asarray(sharp)).max() > 1e-3


@pytest.mark.parametrize('config_file', ['configs/cpu_grid.gin', 'configs/dof_grid.gin',
                                         'configs/motion_grid.gin', 'configs/dof_motion_grid.gin'])
def test_grid_configs_build_grid_models(config_file, blender_scene):
  config = configs.load_config([config_file], [f"Config.data_dir = '{blender_scene}'"])
  model = train_utils.construct_model(config, datasets.load_split(blender_scene, 'train'))
  assert models.NerfMLP().encoding == 'grid' and models.PropMLP().encoding == 'grid'
  assert model.grid_box is not None
  assert config.grid_lr_multiplier > 0
  gin.clear_config()


def test_harmonic_variance_is_one_over_the_sum_of_inverse_eigenvalues():
  rng = np.random.default_rng(11)
  cov = _random_cov(rng, 50, 1.0).astype(np.float64)
  cov[0] = np.outer([1.0, -2.0, 0.5], [1.0, -2.0, 0.5])  # Singular: h = 0.
  cov[1] = 0.0
  h = np.asarray(ge.harmonic_variance(jnp.asarray(cov.astype(np.float32))), np.float64)
  eig = np.linalg.eigvalsh(cov)
  want = np.zeros(50)
  regular = eig.min(axis=1) > 1e-6
  want[regular] = 1 / np.sum(1 / eig[regular], axis=1)
  np.testing.assert_allclose(h, want, rtol=2e-3, atol=1e-6)
  assert np.all(h >= 0) and np.all(h <= eig.min(axis=1) + 1e-5)
  assert np.all(h[regular] >= eig[regular].min(axis=1) / 3 * (1 - 1e-3))
  assert h[0] < 1e-5 and h[1] == 0


def test_rotated_offsets_keep_the_moments_and_spread_every_axis():
  u = ge.rotated_offsets().astype(np.float64)
  np.testing.assert_allclose(u.mean(0), 0, atol=1e-7)
  np.testing.assert_allclose(u.T @ u / 6, np.eye(3), atol=1e-6)
  for axis in range(3):
    values = np.sort(u[:, axis])
    assert np.diff(values).min() > 0.25  # 6 distinct positions (axis offsets: 3, 4 at 0) ...
    assert np.abs(values).max() < 1.65   # ... inside the +-sqrt(3) of a uniform's support.
  # Only roughly even, as the module docstring says: the first axis against the 6 evenly spaced
  # values of unit second moment, +-(1, 3, 5) sqrt(3 / 35) = +-0.29, 0.88, 1.46.
  np.testing.assert_allclose(np.sort(np.abs(u[:, 0]))[::2], [0.50, 0.79, 1.46], atol=0.005)


def test_pattern_copies_keep_the_moments_and_start_with_the_pattern_itself():
  rotations = ge.pattern_rotations(5).astype(np.float64)
  np.testing.assert_allclose(rotations @ np.swapaxes(rotations, 1, 2),
                             np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-6)
  np.testing.assert_allclose(np.linalg.det(rotations), 1, atol=1e-6)
  for offsets in (ge.rotated_offsets(), ge.unit_offsets(12)):
    u = ge.copy_pattern(offsets, 5)
    assert u.shape == (5 * len(offsets), 3) and u.dtype == offsets.dtype
    u = u.astype(np.float64)
    np.testing.assert_array_equal(u[:len(offsets)], offsets)
    np.testing.assert_allclose(u.mean(0), 0, atol=1e-6)
    np.testing.assert_allclose(u.T @ u / len(u), np.eye(3), atol=1e-5)
  assert ge.copy_pattern(ge.rotated_offsets(), 1) is ge.rotated_offsets()
  with pytest.raises(ValueError, match='at least 1'):
    ge.pattern_rotations(0)


def test_pattern_copies_cut_the_six_points_quadrature_error_under_flat_beams():
  # Flat Gaussians 2-4 cells wide (a lens beam's disk) on a random level: 6 residual points
  # alias the level (RMS error 0.10 against the Monte Carlo average's own RMS 0.08); 8 rotated
  # copies of them, the same attenuation, 0.048.
  rng = np.random.default_rng(3)
  resolutions, num = (32,), 40
  tables = _random_tables(rng, resolutions, 2**15, 1)
  mean = rng.uniform(0.3, 0.7, size=(num, 3)).astype(np.float32)
  cov = []
  for _ in range(num):
    frame = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    width = rng.uniform(2, 4) / resolutions[0]
    cov.append(frame @ np.diag([width**2, width**2, (0.05 / resolutions[0])**2]) @ frame.T)
  cov = np.asarray(cov, np.float32)
  mc = _monte_carlo(tables, resolutions, mean, cov, num=1 << 13).reshape(num, -1)
  rms_error = lambda copies: float(np.sqrt(np.mean(np.square(np.asarray(ge.encode(
      tables, jnp.asarray(mean), jnp.asarray(cov), resolutions, 6, 'residual',
      pattern_copies=copies)) - mc))))
  err = {copies: rms_error(copies) for copies in (1, 8)}
  assert err[8] < 0.6 * err[1], err


def test_twelve_offsets_keep_the_moments_and_space_every_axis_evenly():
  u = ge.unit_offsets(12).astype(np.float64)
  np.testing.assert_allclose(u.mean(0), 0, atol=1e-7)
  np.testing.assert_allclose(u.T @ u / 12, np.eye(3), atol=1e-6)
  np.testing.assert_allclose(u[:6], -u[6:])  # Symmetric: odd moments vanish.
  # The 12 evenly spaced values of unit second moment, +-(1, 3, ..., 11) sqrt(3 / 143).
  even = np.arange(-11, 12, 2) * np.sqrt(3 / 143)
  for axis, tolerance in ((0, 1e-5), (1, 0.012), (2, 1e-5)):
    np.testing.assert_allclose(np.sort(u[:, axis]), even, atol=tolerance)
  assert ge.spacing_variance_fraction(6) == 1 / 35
  # The box variance of the spacing of those values: (2 sqrt(3 / 143))^2 / 12 = 1 / 143.
  np.testing.assert_allclose(ge.spacing_variance_fraction(12), (np.diff(even)[0])**2 / 12)



def test_rotated_offsets_are_concrete_when_first_computed_inside_a_trace():
  # The cache must hold numbers, not a tracer of whichever jit first asked (a training run's
  # first call is inside jit; a cached tracer broke that run).
  ge.rotated_offsets.cache_clear()
  rng = np.random.default_rng(3)
  tables = _random_tables(rng, (8,), 2**12, 1)
  cov = _streaks(rng, 3, 2.0, 0.1, 8)
  mean = rng.uniform(0.3, 0.7, size=(3, 3)).astype(np.float32)
  encode = jax.jit(lambda m, c: ge.encode(tables, m, c, (8,), 6, 'residual'))
  first = np.asarray(encode(mean[:2], cov[:2]))
  assert isinstance(ge.rotated_offsets(), np.ndarray)
  again = np.asarray(encode(mean, cov))  # A new shape: traced again, from the cache.
  eager = np.asarray(ge.encode(tables, jnp.asarray(mean), jnp.asarray(cov), (8,), 6, 'residual'))
  np.testing.assert_allclose(first, eager[:2], rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(again, eager, rtol=1e-5, atol=1e-6)


def _streaks(rng, num, length_cells, width_cells, n):
  """Covariances of streaks `length_cells` long (box of that length: variance L^2 / 12) in random
  directions, `width_cells` wide (per-axis std) across, at resolution n."""
  d = rng.normal(size=(num, 3))
  d /= np.linalg.norm(d, axis=1, keepdims=True)
  along = (length_cells / n)**2 / 12
  across = (width_cells / n)**2
  return (along * d[:, :, None] * d[:, None, :] + across * np.eye(3)).astype(np.float32)


def _random_level_under_streaks(seed, num, length_cells, mean_range):
  """A random (hashed) level at resolution 64 under `num` streaks `length_cells` long and
  0.1 cell wide (means uniform in `mean_range`). Returns a function of an attenuation mode (and
  a number of multisamples, 6 unless given) giving the RMS error of `encode` against the Monte
  Carlo average, and the average's own RMS."""
  rng = np.random.default_rng(seed)
  resolutions = (64,)
  tables = _random_tables(rng, resolutions, 2**12, 1)
  mean = jnp.asarray(rng.uniform(*mean_range, size=(num, 3)).astype(np.float32))
  cov = _streaks(rng, num, length_cells, 0.1, 64)
  mc = _monte_carlo(tables, resolutions, np.asarray(mean), cov, num=1 << 13).reshape(num, -1)
  rms_error = lambda mode, num_points=6: float(np.sqrt(np.mean(np.square(
      np.asarray(ge.encode(tables, mean, jnp.asarray(cov), resolutions, num_points, mode))
      - mc))))
  return rms_error, float(np.sqrt(np.mean(np.square(mc))))


def test_residual_attenuation_keeps_detail_across_a_streak_that_isotropic_erases():
  # Streaks 3 cells long: the Monte Carlo average keeps much of the level (it only averages
  # along the streak). The residual split follows it (RMS error well under the isotropic one's,
  # which attenuates the level in every direction by the streak's mean variance).
  rms_error, rms_mc = _random_level_under_streaks(12, 40, 3.0, (0.2, 0.8))
  err = {mode: rms_error(mode) for mode in ('isotropic', 'residual')}
  assert err['residual'] < 0.7 * err['isotropic'], err
  assert err['residual'] < 0.5 * rms_mc, (err, rms_mc)


def test_residual_attenuation_fades_levels_finer_than_its_points_spacing_on_long_streaks(
    monkeypatch):
  # Streaks 12 cells long: the 6 points are 2 cells apart, and the level read there alone
  # shows 6 copies of its detail. Fading the level by the points' spacing
  # (spacing_variance_fraction) brings the error clearly under that of the same split without
  # it, and under the isotropic attenuation's.
  rms_error, rms_mc = _random_level_under_streaks(15, 60, 12.0, (0.3, 0.7))
  err = {mode: rms_error(mode) for mode in ('isotropic', 'residual')}
  monkeypatch.setattr(ge, 'spacing_variance_fraction', lambda num_points: 0.0)
  err['residual_without_spacing'] = rms_error('residual')
  assert err['residual'] < 0.9 * err['residual_without_spacing'], err
  assert err['residual'] < 0.9 * err['isotropic'], err
  assert err['residual'] < 0.7 * rms_mc, (err, rms_mc)


@pytest.mark.parametrize('length_cells', [12.0, 24.0])
def test_twelve_residual_points_follow_long_streaks_closer_than_six(length_cells):
  # On streaks 12 cells long, 12 points are 1 cell apart where 6 are 2: fewer fine levels need
  # fading and the average along the streak is finer (RMS error 0.66 and 0.75 of the 6 points'
  # at 12 and 24 cells; on streaks 3 to 6 cells long the two are within 15% of each other).
  rms_error, _ = _random_level_under_streaks(15, 60, length_cells, (0.3, 0.7))
  err = {k: rms_error('residual', k) for k in (6, 12)}
  assert err[12] < 0.85 * err[6], err


def test_residual_attenuation_averages_a_smooth_level_along_a_streak_like_monte_carlo():
  # A level varying over 12 cells along x, under streaks 4 cells long (random directions) and
  # 0.1 cell wide: the residual split is the Monte Carlo average to 0.02; the isotropic one is
  # off by far more (it fades the level by the streak's mean variance, though the level is smooth).
  # Zero covariance gives the plain lookup.
  n = 24
  tables, resolutions = _dense_level(n, _smooth(period=12.0, axis=0))
  rng = np.random.default_rng(13)
  num = 12
  mean = rng.uniform(0.25, 0.75, size=(num, 3)).astype(np.float32)
  cov = _streaks(rng, num, 4.0, 0.1, n)
  cov[0] = 0.0
  mc = _monte_carlo(tables, resolutions, mean, cov).reshape(num, -1)
  encode = lambda mode: np.asarray(ge.encode(tables, jnp.asarray(mean), jnp.asarray(cov),
                                             resolutions, 6, mode))
  np.testing.assert_allclose(encode('residual'), mc, atol=0.02)
  assert np.abs(encode('isotropic') - mc).max() > 0.1
  plain = np.asarray(ge.grid_lookup(tables, jnp.asarray(mean[:1]), resolutions)).reshape(1, -1)
  np.testing.assert_allclose(encode('residual')[:1], plain, rtol=3e-7, atol=3e-7)


def test_encode_rejects_bad_attenuation_settings():
  tables = [jnp.zeros((9**3, 1), jnp.float32)]
  mean, cov = jnp.full((2, 3), 0.5), jnp.zeros((2, 3, 3))
  with pytest.raises(ValueError, match='num_points in'):
    ge.encode(tables, mean, cov, (8,), 4, 'residual')
  with pytest.raises(ValueError, match='attenuation'):
    ge.encode(tables, mean, cov, (8,), 6, 'anisotropic')
