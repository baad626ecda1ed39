"""The filter interface wired into the model: what A = 0 leaves alone, what a lens changes, and
that a model without filters is the plain one."""

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal import camera_utils
from internal import configs
from internal import datasets
from internal import errors
from internal import filters
from internal import models
from internal import ipe_filters
from internal import render
from internal import se3_blur
from internal import train_utils


def _rays(n, seed=0):
  rng = np.random.default_rng(seed)
  rotation = camera_utils.look_at(np.array([0.5, -3.0, 2.0]), np.zeros(3), [0, 0, 1])[:3, :3]
  d_cam = np.concatenate([rng.normal(size=(n, 2)) * 0.2, -np.ones((n, 1))], -1)
  d = (d_cam @ rotation.T).astype(np.float32)
  return camera_utils.Rays(
      origins=np.tile(np.array([[0.5, -3.0, 2.0]], np.float32), (n, 1)), directions=d,
      viewdirs=d / np.linalg.norm(d, axis=-1, keepdims=True),
      radii=np.full((n, 1), 5e-3, np.float32), near=np.full((n, 1), 2.0, np.float32),
      far=np.full((n, 1), 6.0, np.float32),
      cam_rotation=np.tile(rotation[None].astype(np.float32), (n, 1, 1)))


@pytest.fixture
def lens():
  return filters.LensFilter(aperture_shape='gaussian').with_scene(2.0, 6.0, 1.0)


pytestmark = pytest.mark.usefixtures('small_mlps')


def test_zero_aperture_adds_no_covariance_and_does_not_move_rays(lens):
  rays = _rays(16)
  sharp = lens.identity_params(rays)
  tdist = jnp.tile(jnp.linspace(2.0, 6.0, 9), (16, 1))
  _, _, t_mean, t_var = render.cast_rays(tdist, rays.origins, rays.directions, rays.radii)
  cov = lens.covariance(sharp, t_mean, t_var, None)
  np.testing.assert_array_equal(np.asarray(cov), 0.0)
  moved = lens.perturb(jax.random.PRNGKey(0), sharp)
  np.testing.assert_array_equal(np.asarray(moved.origins), rays.origins)
  np.testing.assert_array_equal(np.asarray(moved.directions), rays.directions)


def test_sampled_training_parameters_follow_the_prior(lens):
  rays = _rays(20000)
  params = np.asarray(lens.sample_params(jax.random.PRNGKey(1), rays).lens)
  focus, aperture = params[:, 0], params[:, 1]
  assert focus.min() >= 2.0 - 1e-5 and focus.max() <= 6.0 + 1e-4
  sharp = aperture == 0
  assert abs(sharp.mean() - lens.sharp_fraction) < 0.02
  lo, hi = lens.aperture_range
  assert aperture[~sharp].min() >= lo * 0.999 and aperture[~sharp].max() <= hi * 1.001
  # Log-uniform: the median aperture is the geometric mean of the range.
  assert abs(np.log(np.median(aperture[~sharp])) - 0.5 * np.log(lo * hi)) < 0.1
  # Uniform in disparity: the median focus is the harmonic mean of near and far.
  assert abs(np.median(focus) - 2 / (1 / 2.0 + 1 / 6.0)) < 0.05


def test_a_focus_range_bounds_the_sampled_focus_and_the_reported_blur():
  # (2, 3) dataset units at world scale 1.5: F in [3, 4.5] scene units of a [2, 6] scene.
  lens = filters.LensFilter(aperture_range=(0.02, 0.3), focus_range=(2.0, 3.0)).with_scene(
      2.0, 6.0, 1.5)
  assert lens.focus_bounds() == (3.0, 4.5)
  focus = np.asarray(lens.sample_params(jax.random.PRNGKey(1), _rays(20000)).lens[:, 0])
  assert focus.min() >= 3.0 * (1 - 1e-5) and focus.max() <= 4.5 * (1 + 1e-5)
  # Uniform in disparity: the median focus is the harmonic mean of the range's ends.
  assert abs(np.median(focus) - 2 / (1 / 3.0 + 1 / 4.5)) < 0.03
  # The most blur of the largest aperture over the scene's depths and the prior's focus
  # depths, by brute force (here at t = near, F = F_max: 1/2 - 1/4.5, not [near, far]'s 1/3).
  depth, focus_grid = np.linspace(2.0, 6.0, 401)[:, None], np.linspace(3.0, 4.5, 301)[None]
  brute = 80.0 * 0.3 * 1.5 * np.abs(1 / depth - 1 / focus_grid).max()
  (blur,) = lens.prior_blur_px(80.0)
  assert blur.largest_px == pytest.approx(brute, rel=1e-6)


def test_model_without_filters_has_no_conditioning_inputs(lens):
  rays = _rays(4)
  plain = models.Model(num_prop_samples=8, num_nerf_samples=4)
  filtered = plain.clone(filters=(lens,))
  # Shapes only: traced, not run.
  p_plain = jax.eval_shape(lambda: plain.init(jax.random.PRNGKey(0), None, rays, 1.0))['params']
  p_lens = jax.eval_shape(lambda: filtered.init(
      jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0))['params']
  for mlp in ('NerfMLP', 'PropMLP'):  # The lens reaches every level, proposal included.
    assert 'conditioning_0' not in p_plain[mlp]
    assert p_lens[mlp]['conditioning_0']['kernel'].shape[0] == lens.num_features
    assert p_lens[mlp]['Dense_0']['kernel'].shape == p_plain[mlp]['Dense_0']['kernel'].shape


def test_a_model_without_filter_conditioning_blurs_through_covariances_alone(lens):
  """Model.filter_conditioning = False: the plain model's parameters exactly, and an aperture
  still changes the render (its covariance); A = 0 renders as the plain model."""
  rays = _rays(4)
  plain = models.Model(num_prop_samples=8, num_nerf_samples=4)
  unconditioned = plain.clone(filters=(lens,), filter_conditioning=False)
  params = plain.init(jax.random.PRNGKey(0), None, rays, 1.0)
  shapes = lambda tree: jax.tree_util.tree_map(lambda x: x.shape, tree)
  assert shapes(unconditioned.init(jax.random.PRNGKey(0), None, lens.identity_params(rays),
                                   1.0)) == shapes(params)
  rgb = lambda model, r: model.apply(params, None, r, 1.0)[-1]['rgb']
  sharp = lens.identity_params(rays)
  blurred = sharp.replace(lens=sharp.lens.at[:, 1].set(0.3))
  np.testing.assert_allclose(rgb(unconditioned, sharp), rgb(plain, rays), atol=1e-6)
  assert float(jnp.abs(rgb(unconditioned, blurred) - rgb(plain, rays)).max()) > 1e-3


def test_aperture_changes_the_render_and_zero_aperture_equals_the_monte_carlo_sharp_render(lens):
  rays = _rays(32)
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  params = model.init(jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0)['params']
  one_eval = train_utils.make_render_fn(model, params)
  with_lens = lambda a: rays.replace(lens=np.broadcast_to(np.float32([3.0, a]), (32, 2)))
  sharp = one_eval(with_lens(0.0))['rgb']
  mc = train_utils.make_monte_carlo_render_fn(model, params, (lens,), 3)(with_lens(0.0))['rgb']
  np.testing.assert_allclose(mc, sharp, atol=1e-6)
  blurred = one_eval(with_lens(0.3))['rgb']
  assert np.abs(np.asarray(blurred) - np.asarray(sharp)).max() > 1e-4


def _lens_model_and_two_param_sets(lens) -> tuple:
  """Blurred rays [16], a lens model and two of its parameter sets; the shared render
  compilations are forgotten (an equal model of another test may have traced these rays, and
  tracing is what the callers watch)."""
  rays = _rays(16).replace(lens=np.broadcast_to(np.float32([3.0, 0.2]), (16, 2)))
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  init = lambda seed: model.init(jax.random.PRNGKey(seed), None, rays, 1.0)['params']
  train_utils.clear_compiled_renders()
  return rays, model, init(0), init(1)


def _count_calls(monkeypatch, owner, name: str) -> list:
  """Wraps owner.name so that each call (under jit: each trace) appends to the returned list."""
  calls = []
  original = getattr(owner, name)
  monkeypatch.setattr(owner, name, lambda *args: calls.append(1) or original(*args))
  return calls


def test_render_functions_of_one_model_share_a_compilation_and_keep_their_own_params(
    lens, monkeypatch):
  """params are an argument of the shared compiled program, not a constant baked into it: two
  models' worth of params through one compilation give each its own render, and Monte Carlo
  with any sample count or seed traces its one sample once."""
  rays, model, params_a, params_b = _lens_model_and_two_param_sets(lens)
  traces = _count_calls(monkeypatch, filters, 'perturb_in_order')
  for params in (params_a, params_b):
    direct = model.apply({'params': params}, None, rays, 1.0)[-1]['rgb']
    np.testing.assert_allclose(train_utils.make_render_fn(model, params)(rays)['rgb'], direct,
                               atol=1e-6)
  mc = [train_utils.make_monte_carlo_render_fn(model, p, (lens,), n, seed=1)(rays)['rgb']
        for p, n in ((params_a, 1), (params_a, 2), (params_b, 1))]
  assert len(traces) == 1
  # The same sample (seed, N = 1) through the other params: another render.
  assert np.abs(np.asarray(mc[0]) - np.asarray(mc[2])).max() > 1e-4


def test_aperture_parts_render_through_the_one_evaluation_renders_compilation(lens, monkeypatch):
  """Parts renders trace no model of their own (their rays carry the same fields as a blurred
  one-evaluation render's) and keep their own params."""
  rays, model, params_a, params_b = _lens_model_and_two_param_sets(lens)
  traces = _count_calls(monkeypatch, train_utils, '_render_once')
  train_utils.make_render_fn(model, params_a)(rays)
  parts_a, parts_b = (train_utils.make_aperture_parts_render_fn(model, params, 4)(rays)['rgb']
                      for params in (params_a, params_b))
  assert len(traces) == 1
  assert np.abs(np.asarray(parts_a) - np.asarray(parts_b)).max() > 1e-4
  train_utils.clear_compiled_renders()  # Later tests get the unspied render.


def test_monte_carlo_draws_its_samples_from_the_rays_not_from_how_often_it_was_called(lens):
  """The same rays give the same Monte Carlo render whatever was rendered before (a benchmark's
  timing repeats must not change its scores); other rays get other lens points."""
  rays, model, params, _ = _lens_model_and_two_param_sets(lens)
  other = _rays(16, seed=1).replace(lens=rays.lens)
  mc = train_utils.make_monte_carlo_render_fn(model, params, (lens,), 2, seed=5)
  first = np.asarray(mc(rays)['rgb'])
  mc(other)
  np.testing.assert_array_equal(np.asarray(mc(rays)['rgb']), first)
  np.testing.assert_array_equal(np.asarray(train_utils.make_monte_carlo_render_fn(
      model, params, (lens,), 2, seed=5)(rays)['rgb']), first)
  # One bit of one ray's origin is another digest, so other samples.
  nudged = np.asarray(rays.origins).copy()
  nudged[3, 1] = np.nextafter(nudged[3, 1], np.float32(np.inf))
  digest = lambda o: int(train_utils.rays_digest(o, rays.directions))
  assert digest(nudged) != digest(rays.origins)
  assert digest(rays.origins) == digest(np.asarray(rays.origins).copy())
  assert np.abs(np.asarray(train_utils.make_monte_carlo_render_fn(
      model, params, (lens,), 2, seed=6)(rays)['rgb']) - first).max() > 1e-5


def test_sharp_monte_carlo_target_is_the_sharp_models_beam_average_on_blurred_rays_only(lens):
  """Config.blur_target = 'sharp_monte_carlo': sharp rays keep their pixel; a blurred ray's
  target converges to the average of training-mode sharp renders at lens draws around it
  (estimated here with lens.perturb directly), which its one-evaluation render is not; and no
  gradient flows through it."""
  n = 16
  rays = _rays(n).replace(lens=np.float32([[3.0, 0.0]] * 8 + [[3.0, 0.8]] * 8))
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  params = model.init(jax.random.PRNGKey(0), None, rays, 1.0)['params']
  pixels = np.random.default_rng(0).uniform(size=(n, 3)).astype(np.float32)
  target = lambda p, k, key: train_utils.sharp_monte_carlo_target(
      p, model, rays, train_utils.teacher_kernel_rays(model, k, key, rays), pixels, 1.0)
  teacher = np.asarray(jax.jit(lambda key: target(params, 64, key))(jax.random.PRNGKey(3)))
  np.testing.assert_array_equal(teacher[:8], pixels[:8])

  def independent_sample(key):
    key_lens, key_render = jax.random.split(key)
    moved = lens.perturb(key_lens, rays).replace(lens=None)
    return model.apply({'params': params}, key_render, moved, 1.0)[-1]['rgb']
  keys = jax.random.split(jax.random.PRNGKey(100), 256)
  reference = np.asarray(jnp.mean(jax.jit(jax.vmap(independent_sample))(keys), 0))
  # What a wrong target would be: the one-evaluation render, or the sharp render unmoved.
  render = train_utils.make_render_fn(model, params)
  wrong = [np.asarray(render(r)['rgb'])[8:] for r in (rays, rays.replace(lens=None))]
  error = lambda rgb: np.abs(rgb - reference[8:]).max()
  assert error(teacher[8:]) < 0.3 * min(error(w) for w in wrong)
  grads = jax.grad(lambda p: jnp.sum(target(p, 2, jax.random.PRNGKey(1))))(params)
  assert all(float(jnp.abs(g).max()) == 0 for g in jax.tree_util.tree_leaves(grads))


def test_bad_blur_target_is_a_user_error(tmp_path):
  for binding in ("Config.blur_target = 'teacher'", 'Config.blur_target_samples = 0'):
    with pytest.raises(errors.FilteredNerfError, match=binding.split(' =')[0]):
      configs.load_config([], [f"Config.data_dir = '{tmp_path}'", binding])


def test_dof_config_builds_a_lens_model(blender_scene):
  from internal import datasets
  config = configs.load_config(['configs/dof.gin'], [f"Config.data_dir = '{blender_scene}'"])
  model = train_utils.construct_model(config, datasets.load_split(blender_scene, 'train'))
  (lens_filter,) = model.filters
  assert isinstance(lens_filter, filters.LensFilter)
  assert (lens_filter.near, lens_filter.far) == (2.0, 6.0)
  assert config.data_loss == 'filtered_mle'


def test_bad_lens_config_is_a_user_error():
  with pytest.raises(errors.FilteredNerfError, match='aperture_shape'):
    filters.LensFilter(aperture_shape='hexagon')
  with pytest.raises(errors.FilteredNerfError, match='aperture_range'):
    filters.LensFilter(aperture_range=(0.5, 0.1))
  with pytest.raises(errors.FilteredNerfError, match=r'LensFilter.focus_range.*\(4.0, 3.0\)'):
    filters.LensFilter(focus_range=(4.0, 3.0))
  with pytest.raises(errors.FilteredNerfError, match=r'LensFilter.sharp_fraction.*1\.5'):
    filters.LensFilter(sharp_fraction=1.5)
  with pytest.raises(errors.FilteredNerfError, match=r'LensFilter.min_angle.*0\.5'):
    filters.LensFilter(min_angle=0.5)
  with pytest.raises(errors.FilteredNerfError, match='MotionFilter.sharp_fraction'):
    filters.MotionFilter(sharp_fraction=-0.1)
  with pytest.raises(errors.FilteredNerfError, match=r'MotionFilter.magnitude_range.*0\.5'):
    filters.MotionFilter(magnitude_range=0.5)


def test_lens_min_angle_sets_where_the_aperture_feature_leaves_its_pinhole_value():
  """LensFilter.min_angle is encode_lens's: at the default, an aperture with angular rms alpha
  = 13 min_angle already encodes -0.23, 38% of the way from a pinhole's -1 to max_angle's +1;
  with min_angle 0.01 (alpha = 0.13 min_angle) it stays near -1 (-0.90), and A = 0 still
  encodes (0, -1)."""
  near, far = 2.0, 6.0
  aperture = 0.004  # A Gaussian aperture's rms: alpha = A (1/near - 1/far) = 0.00133 rad.
  rays = camera_utils.Rays(origins=None, directions=None, viewdirs=None, radii=None,
                           near=None, far=None, lens=jnp.float32([[3.0, aperture], [3.0, 0.0]]))
  default = filters.LensFilter().with_scene(near, far, 1.0).features(rays)
  wide = filters.LensFilter(min_angle=0.01).with_scene(near, far, 1.0).features(rays)
  np.testing.assert_allclose(default, ipe_filters.encode_lens(
      rays.lens[:, :1], rays.lens[:, 1:], near, far, 'gaussian', min_angle=1e-4), atol=1e-6)
  np.testing.assert_allclose(wide, ipe_filters.encode_lens(
      rays.lens[:, :1], rays.lens[:, 1:], near, far, 'gaussian', min_angle=0.01), atol=1e-6)
  assert float(default[0, 1]) > -0.3 and -0.95 < float(wide[0, 1]) < -0.85
  np.testing.assert_allclose(wide[1], [0.0, -1.0], atol=1e-6)


@pytest.fixture
def motion():
  return filters.MotionFilter().with_scene(2.0, 6.0, 1.0)


def test_zero_twist_adds_no_covariance_and_does_not_move_rays(motion):
  rays = motion.identity_params(_rays(16))
  tdist = jnp.tile(jnp.linspace(2.0, 6.0, 9), (16, 1))
  means, _, t_mean, t_var = render.cast_rays(tdist, rays.origins, rays.directions, rays.radii)
  np.testing.assert_array_equal(np.asarray(motion.covariance(rays, t_mean, t_var, means)), 0.0)
  moved = motion.perturb(jax.random.PRNGKey(0), rays)
  for field in ('origins', 'directions', 'cam_rotation'):
    np.testing.assert_array_equal(np.asarray(getattr(moved, field)), getattr(rays, field))
  np.testing.assert_allclose(moved.viewdirs, rays.viewdirs, atol=1e-7)  # Renormalised.


def test_motion_covariance_of_a_filter_matches_traced_exposures(motion):
  # The linearised covariance vs the spread of the moved rays across the pixel's chief ray,
  # traced with the filter's own exact-exponential perturbation: each moved ray is cut by the
  # plane through the chief ray's point at depth t perpendicular to that ray (what the image
  # depends on is the moved line, not where along it a sample sits). The twist translates
  # along the ray as well (mostly its camera-frame z): that part must not appear.
  xi = np.float32([0.01, -0.02, 0.015, 0.05, 0.02, -0.12])
  rays = _rays(1).replace(motion=xi[None])
  n = 20000
  many = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n, axis=0), rays)
  moved = motion.perturb(jax.random.PRNGKey(3), many)
  t = 4.0
  d = np.asarray(rays.viewdirs, np.float64)[0]
  chief = np.asarray(rays.origins + t * rays.directions, np.float64)[0]
  o, dm = np.asarray(moved.origins, np.float64), np.asarray(moved.directions, np.float64)
  tau = ((chief - o) @ d) / (dm @ d)
  crossings = o + tau[:, None] * dm - chief
  np.testing.assert_allclose(crossings @ d, 0.0, atol=1e-9)
  linear = np.asarray(motion.covariance(rays, None, None, jnp.asarray(chief[None, None])))[0, 0]
  empirical = crossings.T @ crossings / n
  np.testing.assert_allclose(linear, empirical, atol=0.03 * np.abs(empirical).max())
  np.testing.assert_allclose(linear @ d, 0.0, atol=1e-6 * np.abs(linear).max())
  along = np.asarray(moved.origins + t * moved.directions, np.float64) - chief
  assert np.mean(np.square(along @ d)) > 0.5 * np.trace(empirical)  # What is left out.


@pytest.mark.parametrize('num_parts', [1, 3, 4])
def test_exposure_parts_are_exposures_that_tile_the_whole_one(num_parts):
  # Each part carries xi / K, the parts meet end to end (part k at u = +1/2 is part k + 1 at
  # u = -1/2), and the first starts and the last ends where the whole exposure does: together
  # they are the whole exposure, with exact exponentials.
  xi = np.float32([0.03, -0.05, 0.04, 0.2, -0.1, 0.25])
  rays = _rays(3).replace(motion=np.tile(xi, (3, 1)))
  at = lambda r, u: filters.move_to_exposure_time(r, jnp.full((3, 1), u))
  part = lambda k: filters.exposure_part(rays, jnp.float32(k), num_parts)
  fields = ('origins', 'directions', 'viewdirs', 'cam_rotation')
  def assert_same(a, b):
    for field in fields:
      np.testing.assert_allclose(getattr(a, field), getattr(b, field), atol=2e-6)
  for k in range(num_parts):
    np.testing.assert_allclose(part(k).motion, rays.motion / num_parts, rtol=1e-6)
    if k + 1 < num_parts:
      assert_same(at(part(k), 0.5), at(part(k + 1), -0.5))
  assert_same(at(part(0), -0.5), at(rays, -0.5))
  assert_same(at(part(num_parts - 1), 0.5), at(rays, 0.5))
  # Inside a part, too: part k at u is the whole exposure at s_k + u / K.
  s_k = (num_parts - 0.5) / num_parts - 0.5
  assert_same(at(part(num_parts - 1), 0.37), at(rays, s_k + 0.37 / num_parts))


def test_exposure_parts_render_one_part_as_one_evaluation_and_many_as_sharp_poses(motion):
  rays = _rays(32).replace(motion=np.tile(np.float32([0.0, 0.0, 0.0, 0.3, 0.1, 0.0]), (32, 1)))
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(motion,))
  params = model.init(jax.random.PRNGKey(0), None, motion.identity_params(rays), 1.0)['params']
  one_eval = train_utils.make_render_fn(model, params)(rays)['rgb']
  one_part = train_utils.make_exposure_parts_render_fn(model, params, 1)(rays)['rgb']
  np.testing.assert_allclose(one_part, one_eval, atol=1e-6)
  # Many parts: each blurs almost nothing, so the mean tends to the mean of sharp renders
  # at the parts' centres (a stratified Monte Carlo over the exposure).
  k = 32
  sharp_fn = train_utils.make_render_fn(model, params)
  centres = [motion.identity_params(filters.move_to_exposure_time(
      rays, jnp.full((32, 1), (i + 0.5) / k - 0.5))) for i in range(k)]
  stratified = sum(np.asarray(sharp_fn(r)['rgb']) for r in centres) / k
  many = train_utils.make_exposure_parts_render_fn(model, params, k)(rays)['rgb']
  error = lambda x: np.abs(np.asarray(x) - stratified).max()
  assert error(many) < 0.1 * error(one_eval), (error(many), error(one_eval))


def test_exposure_parts_need_a_motion_filter(lens):
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  with pytest.raises(errors.FilteredNerfError, match='MotionFilter'):
    train_utils.make_exposure_parts_render_fn(model, {}, 2)


@pytest.mark.parametrize('num_parts', [1, 4, 9])
def test_aperture_parts_have_the_whole_lens_blur_as_mean_and_covariance(lens, num_parts):
  """At every depth, the parts' rays (weighted) pass through the chief ray's point on average,
  and their spread about it plus each part's own lens covariance is the whole aperture's lens
  covariance: the mixture has the aperture's first two moments exactly. Every part keeps the
  focus, and its rays still meet the chief ray at the focus depth."""
  rays = _rays(5).replace(lens=np.tile(np.float32([3.5, 0.2]), (5, 1)))
  parts = filters.aperture_parts(num_parts)
  np.testing.assert_allclose(parts.weights.sum(), 1.0, rtol=1e-6)
  t = jnp.linspace(2.0, 6.0, 7)[None, :]
  t_var = jnp.zeros_like(t)
  point = lambda r: r.origins[:, None, :] + t[..., None] * r.directions[:, None, :]  # [R, T, 3]
  whole = lens.covariance(rays, t, t_var, None)
  chief = point(rays)
  moved = [filters.aperture_part(rays, jnp.asarray(n), parts.centre_share) for n in parts.nodes]
  mean = sum(w * point(m) for w, m in zip(parts.weights, moved))
  np.testing.assert_allclose(mean, chief, atol=1e-5)
  spread = sum(w * jnp.einsum('rti,rtj->rtij', point(m) - chief, point(m) - chief)
               for w, m in zip(parts.weights, moved))
  own = sum(w * lens.covariance(m, t, t_var, None) for w, m in zip(parts.weights, moved))
  np.testing.assert_allclose(spread + own, whole, atol=1e-5 * float(np.abs(whole).max()))
  at_focus = lambda r: r.origins + 3.5 * r.directions
  for m in moved:
    np.testing.assert_allclose(m.lens[:, 0], 3.5)
    np.testing.assert_allclose(at_focus(m), at_focus(rays), atol=1e-5)
  if num_parts > 1:
    assert float(jnp.abs(spread).max()) > 0.1 * float(jnp.abs(whole).max())


def test_aperture_parts_of_a_moving_camera_move_with_it():
  """With a twist on the rays, each part's exposure is the whole camera's exposure seen from
  the part's lens point (rigidly attached): at every exposure time its origin is the moving
  camera's centre plus the rotated lens offset, its rotation the camera's, and its ray still
  meets the moving chief ray at the focus depth (exact exponentials)."""
  xi = np.float32([0.05, -0.08, 0.04, 0.2, -0.1, 0.25])
  focus, aperture = 3.5, 0.3
  rays = _rays(4).replace(lens=np.tile(np.float32([focus, aperture]), (4, 1)),
                          motion=np.tile(xi, (4, 1)))
  parts = filters.aperture_parts(4)
  at = lambda r, s: filters.move_to_exposure_time(r, jnp.full((4, 1), s))
  for node in parts.nodes:
    part = filters.aperture_part(rays, jnp.asarray(node), parts.centre_share)
    offset_cam = aperture * parts.centre_share**0.5 * np.float32([node[0], node[1], 0.0])
    for s in (-0.5, 0.2, 0.5):
      whole, moved = at(rays, s), at(part, s)
      np.testing.assert_allclose(moved.cam_rotation, whole.cam_rotation, atol=2e-6)
      np.testing.assert_allclose(
          moved.origins, whole.origins + np.einsum('rij,j->ri', whole.cam_rotation, offset_cam),
          atol=2e-6)
      np.testing.assert_allclose(moved.origins + focus * moved.directions,
                                 whole.origins + focus * whole.directions, atol=1e-5)


def test_aperture_parts_render_the_weighted_parts_and_need_a_gaussian_lens(lens):
  rays = _rays(32).replace(lens=np.tile(np.float32([3.0, 0.2]), (32, 1)))
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  params = model.init(jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0)['params']
  one_eval_fn = train_utils.make_render_fn(model, params)
  one_eval = one_eval_fn(rays)['rgb']
  one_part = train_utils.make_aperture_parts_render_fn(model, params, 1)(rays)['rgb']
  np.testing.assert_allclose(one_part, one_eval, atol=1e-6)
  # K = 4: the Gauss-Hermite-weighted mean of one-evaluation renders of the parts' rays.
  parts = filters.aperture_parts(4)
  by_hand = sum(w * np.asarray(one_eval_fn(filters.aperture_part(
      rays, jnp.asarray(n), parts.centre_share))['rgb'])
      for n, w in zip(parts.nodes, parts.weights))
  four_fn = train_utils.make_aperture_parts_render_fn(model, params, 4)
  four = np.asarray(four_fn(rays)['rgb'])
  np.testing.assert_allclose(four, by_hand, atol=1e-6)
  assert np.abs(four - np.asarray(one_eval)).max() > 1e-4
  # A pinhole (A = 0): every part is the chief ray, sharp.
  pinhole = lens.identity_params(rays)
  np.testing.assert_allclose(four_fn(pinhole)['rgb'], one_eval_fn(pinhole)['rgb'], atol=1e-6)
  for bad in (3, 0, -4):
    with pytest.raises(errors.FilteredNerfError, match=r'one of \(1, 4, 9\)'):
      filters.aperture_parts(bad)
  disk = filters.LensFilter(aperture_shape='disk').with_scene(2.0, 6.0, 1.0)
  with pytest.raises(errors.FilteredNerfError, match='gaussian'):
    train_utils.make_aperture_parts_render_fn(models.Model(filters=(disk,)), {}, 4)
  with pytest.raises(errors.FilteredNerfError, match='LensFilter'):
    train_utils.make_aperture_parts_render_fn(models.Model(filters=()), {}, 4)


def test_motion_features_are_blind_to_the_twist_sign(motion):
  xi = np.float32([[0.01, -0.02, 0.015, 0.05, 0.02, -0.03]])
  rays = _rays(1)
  a = motion.features(rays.replace(motion=xi))
  b = motion.features(rays.replace(motion=-xi))
  np.testing.assert_allclose(a, b, rtol=1e-6)
  assert a.shape == (1, motion.num_features)
  np.testing.assert_array_equal(motion.features(motion.identity_params(rays)), 0.0)


def test_kernels_apply_motion_before_the_lens(lens, motion):
  ordered = [f.field for f in sorted((lens, motion), key=lambda f: f.perturb_order)]
  assert ordered == ['motion', 'lens']
  rays = _rays(4).replace(lens=np.float32([[3.0, 0.2]] * 4),
                          motion=np.float32([[0.0, 0.3, 0.0, 0.0, 0.0, 0.0]] * 4))
  moved = filters.perturb_in_order((lens, motion), jax.random.PRNGKey(0), rays)
  # The lens point lies in the moved camera's lens plane: perpendicular to its optical axis.
  only_motion = motion.perturb(jax.random.fold_in(jax.random.PRNGKey(0), 0), rays)
  offset = np.asarray(moved.origins - only_motion.origins)
  axis = np.asarray(only_motion.cam_rotation)[:, :, 2]
  np.testing.assert_allclose(np.sum(offset * axis, -1), 0.0, atol=1e-6)


def test_lens_and_motion_model_has_both_conditionings(lens, motion):
  rays = _rays(4)
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(motion, lens))
  plain = models.Model(num_prop_samples=8, num_nerf_samples=4)
  init = lambda m, r: m.init(jax.random.PRNGKey(0), None, r, 1.0)['params']
  both = init(model, motion.identity_params(lens.identity_params(rays)))
  for mlp in ('NerfMLP', 'PropMLP'):
    assert (both[mlp]['conditioning_0']['kernel'].shape[0]
            == lens.num_features + motion.num_features)
    assert 'conditioning_0' not in init(plain, rays)[mlp]


def test_all_sharp_fraction_makes_that_share_of_rays_sharp_for_every_filter(lens, motion):
  """Config.all_sharp_fraction: P(both identity) = f + (1 - f) p_lens p_motion, and the rays it
  leaves alone keep each prior's own sharp rate (so the blurred mix is unchanged). p_motion is
  sharp_fraction + (1 - sharp_fraction) / 9: the prior also drops rotation and translation
  together with probability 1/3 x 1/3."""
  rays = _rays(20000)
  model = models.Model(filters=(motion, lens))

  def fully_sharp(fraction):
    moved = train_utils.apply_filter_kernels(model, jax.random.PRNGKey(3), rays, fraction)
    lens_sharp = np.asarray(moved.lens[:, 1]) == 0
    motion_sharp = np.all(np.asarray(moved.motion) == 0, axis=-1)
    return lens_sharp, motion_sharp

  lens_sharp, motion_sharp = fully_sharp(0.0)
  p_motion = motion.sharp_fraction + (1 - motion.sharp_fraction) / 9
  assert abs(np.mean(motion_sharp) - p_motion) < 0.015
  independent = lens.sharp_fraction * p_motion
  assert abs(np.mean(lens_sharp & motion_sharp) - independent) < 0.01
  lens_sharp, motion_sharp = fully_sharp(0.4)
  assert abs(np.mean(lens_sharp & motion_sharp) - (0.4 + 0.6 * independent)) < 0.015
  # Among rays with a blurred lens, motion is still sharp at its own prior's rate.
  assert abs(np.mean(motion_sharp[~lens_sharp]) - p_motion) < 0.02


def test_bad_all_sharp_fraction_is_a_user_error(tmp_path):
  with pytest.raises(Exception, match='Config.all_sharp_fraction'):
    configs.load_config([], [f"Config.data_dir = '{tmp_path}'", 'Config.all_sharp_fraction = 1.0'])


def _pixel(points_world: np.ndarray, focal_px: float) -> np.ndarray:
  """Pixel offsets [..., 2] from the image centre of points seen by a camera at the origin with
  the world's axes (OpenGL: it looks down -z)."""
  return camera_utils.project_points(points_world, np.eye(4)[:3], focal_px, focal_px, 0.0, 0.0)


def test_lens_prior_blur_in_pixels_is_the_most_any_traced_lens_ray_moves():
  """Rays through lens points at distance A_max (traced with the training code), focused
  anywhere in [near, far]: where they cross any depth in it, their projection into the pinhole
  camera is at most the reported largest blur away from the chief ray's, and equals it at the
  extremes; the smallest blur is A_min's, and A is drawn from [A_min, A_max]."""
  lens = filters.LensFilter(aperture_range=(0.02, 0.3)).with_scene(2.0, 6.0, 1.5)
  focal = 80.0
  (blur,) = lens.prior_blur_px(focal)
  offsets = {}
  for a in (0.02, 0.3):
    a_scene = a * 1.5
    depths = np.linspace(2.0, 6.0, 9)
    moved = []
    for focus in depths:
      origins, directions, _ = (np.asarray(x) for x in ipe_filters.rays_through_lens(
          np.zeros(3), np.array([0.0, 0.0, -1.0]), np.array([a_scene, 0.0, 0.0]),
          np.array([focus])))
      points = origins + depths[:, None] * directions  # Camera-frame z = -1: t is the depth.
      moved.append(np.abs(_pixel(points, focal)[:, 0]))
    offsets[a] = np.max(moved)
  assert offsets[0.3] == pytest.approx(blur.largest_px, rel=1e-5)
  assert offsets[0.02] == pytest.approx(blur.smallest_px, rel=1e-5)
  drawn = lens.sample_params(jax.random.PRNGKey(0), _rays(20000)).lens[:, 1]
  drawn = np.asarray(drawn)[np.asarray(drawn) > 0] / 1.5
  assert drawn.min() == pytest.approx(0.02, rel=0.02)
  assert drawn.max() == pytest.approx(0.3, rel=0.02)


def test_motion_prior_streaks_in_pixels_match_exact_exposures_and_the_sampled_prior():
  """The camera moved by exp(s xi^) over s in [-1/2, 1/2] (exact exponential): a point at the
  near depth streaks |v| f / near under a sideways translation, the image centre about |w| f
  under a rotation about the camera's y axis; the reported smallest and largest streaks are
  those of the smallest and largest twists the prior draws."""
  motion = filters.MotionFilter(rotation_scale=0.05, translation_scale=0.2).with_scene(
      2.0, 6.0, 1.5)
  focal = 80.0
  rotation, translation = motion.prior_blur_px(focal)
  def streak(xi, point_world):
    ends = []
    for s in (-0.5, 0.5):
      pose = np.asarray(se3_blur.se3_exp(s * np.asarray(xi, np.float64)))  # Camera to world.
      ends.append(camera_utils.project_points(point_world, pose[:3], focal, focal, 0.0, 0.0))
    return float(np.linalg.norm(ends[1] - ends[0]))
  drawn = np.asarray(motion.sample_params(jax.random.PRNGKey(0), _rays(20000)).motion)
  for blur, part, scale in ((rotation, slice(0, 3), 1.0), (translation, slice(3, 6), 1.5)):
    magnitudes = np.linalg.norm(drawn[:, part], axis=-1) / scale
    magnitudes = magnitudes[magnitudes > 0]
    for value, px in ((magnitudes.min(), blur.smallest_px), (magnitudes.max(), blur.largest_px)):
      xi = np.zeros(6)
      if part.start == 0:
        xi[1] = value
        expected = streak(xi, np.array([0.0, 0.0, -1e4]))
      else:
        xi[3] = value * 1.5
        expected = streak(xi, np.array([0.0, 0.0, -2.0]))
      assert expected == pytest.approx(px, rel=0.02), blur.what


@pytest.mark.parametrize('magnitude_range', [50.0, 10.0])
def test_motion_prior_magnitudes_are_log_uniform_over_the_range_below_each_scale(
    magnitude_range):
  """Rotation and translation each absent on 1/3 of the rays, else log-uniform in
  [scale / magnitude_range, scale] (translations in scene units): the drawn log-magnitudes lie
  in that range and are uniform there (Kolmogorov-Smirnov distance under 0.02 for 20,000 draws;
  draws over a range of 10 read as over 50 are 0.41 away)."""
  motion = filters.MotionFilter(rotation_scale=0.05, translation_scale=0.2,
                                sharp_fraction=0.0, magnitude_range=magnitude_range)
  drawn = np.asarray(motion.with_scene(2.0, 6.0, 1.5).sample_params(
      jax.random.PRNGKey(3), _rays(20000)).motion, np.float64)
  for part, scale in ((slice(0, 3), 0.05), (slice(3, 6), 0.2 * 1.5)):
    magnitudes = np.linalg.norm(drawn[:, part], axis=-1)
    assert np.mean(magnitudes == 0) == pytest.approx(1 / 3, abs=0.015)
    # 0 for scale / magnitude_range, 1 for scale, uniform in between.
    u = np.sort(1 + np.log(magnitudes[magnitudes > 0] / scale) / np.log(magnitude_range))
    assert u.min() >= -1e-5 and u.max() <= 1 + 1e-5
    ks = np.max(np.abs(u - (np.arange(1, u.size + 1) - 0.5) / u.size))
    assert ks < 0.02, (part, ks)


def test_priors_in_the_wrong_units_are_warned_about():
  """Priors in dataset units: the bundled scene's priors get no warning; a capture whose units
  are 100x larger (or smaller) than the priors assume gets one naming the binding."""
  split = datasets.load_split('data/stilllife', 'train')
  focal, width = float(split.intrinsics[0][0]), split.width
  bundled = (filters.LensFilter().with_scene(split.near, split.far, 1.0),
             filters.MotionFilter().with_scene(split.near, split.far, 1.0))
  lines, warnings = filters.describe_priors(bundled, focal, width)
  assert len(lines) == 3 and warnings == []
  too_small = (filters.LensFilter().with_scene(100 * split.near, 100 * split.far, 1.0),)
  too_large = (filters.MotionFilter().with_scene(split.near / 100, split.far / 100, 1.0),)
  (warning,) = filters.describe_priors(too_small, focal, width)[1]
  assert 'LensFilter.aperture_range' in warning and 'at most' in warning
  warnings = filters.describe_priors(too_large, focal, width)[1]
  assert any('MotionFilter.translation_scale' in w and 'wide' in w for w in warnings)
  (warning,) = filters.describe_priors(
      (filters.LensFilter().with_scene(0.0, split.far, 1.0),), focal, width)[1]
  assert 'near depth is 0' in warning


def test_blur_scale_is_the_log_ratio_of_the_variances_across_the_ray():
  """log(1 + s^2 / r^2) for a filter spreading s^2 per axis across a ray of frustum variance
  r^2 per axis; the filter's part along the ray and the ray's length do not count."""
  directions = jnp.array([[0.0, 0.0, -2.0]])  # Not unit: only its direction may matter.
  frustum = jnp.diag(jnp.array([0.01, 0.01, 0.5]))[None, None]
  lens_like = jnp.diag(jnp.array([0.03, 0.03, 7.0]))[None, None]
  b = models.blur_scale(frustum, lens_like, directions)
  np.testing.assert_allclose(np.asarray(b), [[np.log1p(3.0)]], rtol=1e-6)
  np.testing.assert_array_equal(np.asarray(models.blur_scale(frustum, 0 * lens_like, directions)),
                                0.0)


def test_blurred_view_density_leaves_sharp_renders_alone(lens):
  """With Model.blurred_view_density, the density trunk's extra inputs are the blur scale b and
  b * viewdir: zero on a sharp ray, so any weights on them give the same sharp render; on a
  blurred ray they change it."""
  rays = _rays(32)
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,),
                       blurred_view_density=True)
  params = model.init(jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0)['params']
  plain = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,))
  plain_params = jax.eval_shape(lambda: plain.init(
      jax.random.PRNGKey(0), None, lens.identity_params(rays), 1.0))['params']
  extra = (params['NerfMLP']['Dense_0']['kernel'].shape[0]
           - plain_params['NerfMLP']['Dense_0']['kernel'].shape[0])
  assert extra == 4
  def with_extra_weights(scale):
    def edit(kernel):
      return kernel.at[-4:].set(scale * jax.random.normal(jax.random.PRNGKey(1), kernel[-4:].shape))
    return {mlp: {**p, 'Dense_0': {**p['Dense_0'], 'kernel': edit(p['Dense_0']['kernel'])}}
            if mlp in ('NerfMLP', 'PropMLP') else p for mlp, p in params.items()}
  with_lens = lambda a: rays.replace(lens=np.broadcast_to(np.float32([3.0, a]), (32, 2)))
  one_evaluation = jax.jit(lambda p, r: model.apply({'params': p}, None, r, 1.0)[-1]['rgb'])
  render = lambda p, a: np.asarray(one_evaluation(p, with_lens(a)))  # One compilation.
  zeroed, random = with_extra_weights(0.0), with_extra_weights(3.0)
  np.testing.assert_array_equal(render(zeroed, 0.0), render(random, 0.0))
  assert np.abs(render(zeroed, 0.3) - render(random, 0.3)).max() > 1e-4


def test_scaled_ray_features_are_the_dense_layer_of_the_concatenated_inputs():
  """The input layer takes per-sample extra inputs scale[n] * per_ray[ray of n] by multiplying
  per ray and scaling per sample: the same as nn.Dense (same parameters) on the inputs
  concatenated per sample, for 3 rays of 5 samples; without extra inputs, their kernel rows
  are unused."""
  rng = np.random.default_rng(0)
  x = jnp.asarray(rng.normal(size=(15, 7)), jnp.float32)
  extra = models.ScaledRayFeatures(scale=jnp.asarray(rng.uniform(size=15), jnp.float32),
                                   per_ray=jnp.asarray(rng.normal(size=(3, 4)), jnp.float32))
  layer = models._InputDense(features=6, num_extra=4)
  params = layer.init(jax.random.PRNGKey(0), x, extra)
  params = jax.tree_util.tree_map(lambda p: p + jnp.asarray(rng.normal(size=p.shape), p.dtype),
                                  params)  # A nonzero bias too.
  concatenated = jnp.concatenate(
      [x, extra.scale[:, None] * jnp.repeat(extra.per_ray, 5, axis=0)], -1)
  np.testing.assert_allclose(np.asarray(layer.apply(params, x, extra)),
                             np.asarray(nn.Dense(6).apply(params, concatenated)), atol=1e-5)
  np.testing.assert_allclose(np.asarray(layer.apply(params, x, None)),
                             np.asarray(nn.Dense(6).apply(params, jnp.concatenate(
                                 [x, jnp.zeros((15, 4))], -1))), atol=1e-5)


@pytest.mark.parametrize('blurred_view_density', [False, True])
def test_rays_without_filter_parameters_trace_no_blur_and_render_the_identity(
    lens, motion, monkeypatch, blurred_view_density):
  """A sharp render (rays without a filter's parameters) is decided when tracing: the filters'
  covariances are never called, and the render equals one with explicit identity parameters
  (zero covariances, zero blur features), which does call them."""
  rays = _rays(32)
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(motion, lens),
                       blurred_view_density=blurred_view_density)
  identity = motion.identity_params(lens.identity_params(rays))
  params = model.init(jax.random.PRNGKey(0), None, identity, 1.0)['params']
  # Render functions share one compilation per model; an equal model of another test may
  # already have traced these rays, and tracing is what this test watches.
  train_utils.clear_compiled_renders()
  render_fn = lambda r: np.asarray(train_utils.make_render_fn(model, params)(r)['rgb'])
  called = []
  for kind in (filters.LensFilter, filters.MotionFilter):
    original = kind.covariance
    def spy(self, *args, original=original):
      called.append(type(self).__name__)
      return original(self, *args)
    monkeypatch.setattr(kind, 'covariance', spy)
  explicit = render_fn(identity)
  assert sorted(set(called)) == ['LensFilter', 'MotionFilter']
  called.clear()
  np.testing.assert_allclose(render_fn(rays), explicit, atol=1e-6)
  assert called == []
  # One filter at its identity, the other blurring: only the blurring one's covariance.
  called.clear()
  render_fn(rays.replace(lens=np.broadcast_to(np.float32([3.0, 0.2]), (32, 2))))
  assert set(called) == {'LensFilter'}


def test_a_filter_whose_prior_is_always_sharp_is_traced_as_its_identity(lens, motion):
  """sharp_fraction = 1: training rays get no parameters of that filter (so the model traces
  none of its blur), and the other filter's draws are the same as with it blurring."""
  rays = _rays(64)
  model = models.Model(filters=(motion, lens))
  key = jax.random.PRNGKey(3)
  both = train_utils.apply_filter_kernels(model, key, rays, 0.25)
  always_sharp_lens = dataclasses.replace(lens, sharp_fraction=1.0)
  only_motion = train_utils.apply_filter_kernels(
      model.clone(filters=(motion, always_sharp_lens)), key, rays, 0.25)
  assert only_motion.lens is None and both.lens is not None
  np.testing.assert_array_equal(only_motion.motion, both.motion)
  assert np.asarray(only_motion.motion).any()


def test_sharp_rays_are_those_with_every_filter_at_its_identity(lens, motion):
  rays = _rays(4000)
  model = models.Model(filters=(motion, lens))
  kernels = train_utils.apply_filter_kernels(model, jax.random.PRNGKey(5), rays)
  lens_sharp = np.asarray(kernels.lens[:, 1]) == 0
  motion_sharp = ~np.asarray(kernels.motion).any(axis=-1)
  sharp = np.asarray(train_utils.sharp_rays(model, kernels))
  np.testing.assert_array_equal(sharp, lens_sharp & motion_sharp)
  # The lens's own sharp draw; the motion prior also leaves both parts out with probability
  # 1/9 (filters.MotionFilter); the two draws are independent.
  assert np.mean(lens_sharp) == pytest.approx(lens.sharp_fraction, abs=0.03)
  assert np.mean(motion_sharp) == pytest.approx(
      motion.sharp_fraction + (1 - motion.sharp_fraction) / 9, abs=0.03)
  assert np.mean(sharp) == pytest.approx(np.mean(lens_sharp) * np.mean(motion_sharp), abs=0.02)
  assert train_utils.sharp_rays(models.Model(), rays) is None
  only_motion = model.clone(filters=(motion, dataclasses.replace(lens, sharp_fraction=1.0)))
  np.testing.assert_array_equal(
      np.asarray(train_utils.sharp_rays(
          only_motion, train_utils.apply_filter_kernels(only_motion, jax.random.PRNGKey(5), rays))),
      motion_sharp)


def test_identity_features_are_the_features_of_every_identity_ray(lens, motion):
  rng = np.random.default_rng(4)
  rays = _rays(16).replace(far=rng.uniform(2.5, 60.0, (16, 1)).astype(np.float32))
  for f in (lens, motion, filters.LensFilter(aperture_shape='disk').with_scene(2.0, 6.0, 1.0)):
    expected = np.broadcast_to(f.identity_features(), (16, f.num_features))
    np.testing.assert_array_equal(np.asarray(f.features(f.identity_params(rays))), expected)
