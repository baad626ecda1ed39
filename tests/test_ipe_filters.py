"""Tests of internal/ipe_filters.py: the thin-lens covariance against traced rays, and the
geometry, symmetry, encoding and gradients of the lens filter."""

import functools

import hypothesis
from hypothesis import strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal import camera_utils
from internal import ipe_filters
from internal import render

_N_RAYS = 200_000  # Monte Carlo rays per traced-ray comparison.

# The functions under test, jitted: one compilation per input shape costs far less CPU time than
# eager op-by-op dispatch, and it checks that they trace (strings and near/far are static).
_aperture_second_moment = jax.jit(ipe_filters.aperture_second_moment, static_argnames='shape')
_defocus_scale = jax.jit(ipe_filters.defocus_scale)
_lens_covariance = jax.jit(ipe_filters.lens_covariance)
_sample_lens_offsets = jax.jit(ipe_filters.sample_lens_offsets, static_argnames='shape')
_rays_through_lens = jax.jit(ipe_filters.rays_through_lens)
_encode_lens = jax.jit(ipe_filters.encode_lens,
                       static_argnames=('near', 'far', 'shape', 'min_angle', 'max_angle'))


def _camera():
  """A camera with a non-trivial rotation (its axes are not the world axes), and a chief ray.

  Returns:
    camtoworld [3, 4] (float64), origin o [3], direction d [3] (camera-frame z = -1), float64.
  """
  camtoworld = camera_utils.look_at([3.0, -2.0, 1.5], [0.2, 0.1, -0.3], [0.0, 0.0, 1.0])
  rotation = camtoworld[:, :3]
  assert np.abs(np.abs(rotation) - np.eye(3)).max() > 0.3  # Really rotated.
  d_camera = np.array([0.21, -0.13, -1.0])  # An off-axis pixel.
  return camtoworld, camtoworld[:, 3], rotation @ d_camera


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
  q, r = np.linalg.qr(rng.normal(size=(3, 3)))
  q = q * np.sign(np.diag(r))
  return q if np.linalg.det(q) > 0 else -q


def _trace(key, camtoworld, origin, direction, aperture, focus, shape, n):
  """Samples n lens points and returns the perturbed rays (numpy float64) and the lens points."""
  lens_x, lens_y = (jnp.asarray(v, jnp.float32) for v in ipe_filters.lens_axes(camtoworld))
  aperture = jnp.full((n, 1), aperture, jnp.float32)
  a = _sample_lens_offsets(key, aperture, shape, lens_x, lens_y)
  o2, d2, v2 = _rays_through_lens(
      jnp.asarray(origin, jnp.float32), jnp.asarray(direction, jnp.float32), a,
      jnp.asarray([focus], jnp.float32))
  return tuple(np.asarray(x, np.float64) for x in (o2, d2, v2, a))


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
@pytest.mark.parametrize('depth,focus,aperture', [(2.0, 4.0, 0.3), (7.0, 3.0, 0.1),
                                                  (3.5, 3.0, 0.05)])
def test_lens_covariance_matches_traced_rays_in_a_depth_plane(shape, depth, focus, aperture):
  """Perturbed rays cut by the plane at depth t: their spread about the chief ray's point."""
  camtoworld, o, d = _camera()
  o2, d2, _, _ = _trace(jax.random.PRNGKey(0), camtoworld, o, d, aperture, focus, shape, _N_RAYS)
  # Intersect each perturbed ray with the plane at depth `depth` (camera-frame z = -depth).
  axis = -camtoworld[:, 2]  # Optical axis, world space.
  lam = (depth - (o2 - o) @ axis) / (d2 @ axis)
  points = o2 + lam[:, None] * d2
  offsets = points - (o + depth * d)  # About the chief ray's point.
  lens_x, lens_y = ipe_filters.lens_axes(jnp.asarray(camtoworld, jnp.float32))
  s2 = _aperture_second_moment(jnp.array([aperture]), shape)
  cov = _lens_covariance(jnp.array([depth]), jnp.array([0.0]), jnp.array([focus]), s2,
                                    lens_x, lens_y)[0]
  mc_cov = offsets.T @ offsets / len(offsets)
  scale = np.abs(mc_cov).max()
  assert scale > 1e-5
  np.testing.assert_allclose(offsets.mean(0), 0.0, atol=1e-2 * np.sqrt(scale))
  np.testing.assert_allclose(cov, mc_cov, atol=1.5e-2 * scale)


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
@pytest.mark.parametrize('t0,t1,focus,aperture', [(1.0, 3.0, 4.0, 0.2), (2.0, 6.0, 3.0, 0.3),
                                                  (3.8, 4.4, 4.0, 0.5)])
def test_lens_covariance_matches_traced_rays_over_a_section(shape, t0, t1, focus, aperture):
  """Points at depths t drawn like a conical frustum's (density ~ t^2) on traced perturbed rays.

  Their covariance is the section's along-ray term t_var d d^T plus the lens covariance at the
  frustum moments (t_mean, t_var): this checks E[(1 - t/F)^2] = ((t_mean - F)^2 + t_var) / F^2.
  """
  camtoworld, o, d = _camera()
  key_lens, key_t = jax.random.split(jax.random.PRNGKey(1))
  o2, d2, _, _ = _trace(key_lens, camtoworld, o, d, aperture, focus, shape, _N_RAYS)
  u = np.asarray(jax.random.uniform(key_t, (_N_RAYS,)), np.float64)
  t = (t0**3 + u * (t1**3 - t0**3))**(1 / 3)
  points = o2 + t[:, None] * d2
  t_mean, t_var, _ = render.conical_frustum_moments(jnp.array([t0]), jnp.array([t1]))
  lens_x, lens_y = ipe_filters.lens_axes(jnp.asarray(camtoworld, jnp.float32))
  s2 = _aperture_second_moment(jnp.array([aperture]), shape)
  cov = (np.asarray(t_var[0]) * np.outer(d, d)
         + _lens_covariance(t_mean, t_var, jnp.array([focus]), s2, lens_x, lens_y)[0])
  mc_cov = np.cov(points.T)
  scale = np.abs(mc_cov).max()
  np.testing.assert_allclose(points.mean(0), o + np.asarray(t_mean[0]) * d,
                             atol=1e-2 * np.sqrt(scale))
  np.testing.assert_allclose(cov, mc_cov, atol=2e-2 * scale)
  # The lens part alone, about the chief ray's point at the same depth.
  lens_offsets = points - (o + t[:, None] * d)
  mc_lens = lens_offsets.T @ lens_offsets / len(t)
  np.testing.assert_allclose(cov - np.asarray(t_var[0]) * np.outer(d, d), mc_lens,
                             atol=2e-2 * np.abs(mc_lens).max())


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_perturbed_ray_passes_through_in_focus_point_and_lens_point(shape):
  camtoworld, o, d = _camera()
  focus, aperture = 3.7, 0.4
  o2, d2, v2, a = _trace(jax.random.PRNGKey(2), camtoworld, o, d, aperture, focus, shape, 1000)
  np.testing.assert_allclose(o2 + focus * d2, np.broadcast_to(o + focus * d, o2.shape), atol=1e-5)
  np.testing.assert_allclose(o2, o + a, atol=1e-6)
  rotation = camtoworld[:, :3]
  np.testing.assert_allclose((d2 @ rotation)[:, 2], -1.0, atol=1e-6)  # Camera-frame z.
  np.testing.assert_allclose(np.linalg.norm(v2, axis=-1), 1.0, atol=1e-6)
  np.testing.assert_allclose(v2, d2 / np.linalg.norm(d2, axis=-1, keepdims=True), atol=1e-6)
  assert np.abs(a).max() > 0.1 * aperture  # The rays really were perturbed.


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_lens_points_lie_in_the_lens_plane_with_the_right_distribution(shape):
  camtoworld, _, _ = _camera()
  aperture = 0.5
  lens_x, lens_y = (jnp.asarray(v, jnp.float32) for v in ipe_filters.lens_axes(camtoworld))
  a = np.asarray(_sample_lens_offsets(
      jax.random.PRNGKey(3), jnp.full((100_000, 1), aperture), shape, lens_x, lens_y), np.float64)
  np.testing.assert_allclose(a @ camtoworld[:, 2], 0.0, atol=1e-6)
  radius = np.linalg.norm(a, axis=-1)
  if shape == 'disk':
    assert radius.max() <= aperture * (1 + 1e-6)
    # Uniform in the disk: a quarter of the points within half the radius.
    np.testing.assert_allclose(np.mean(radius < aperture / 2), 0.25, atol=0.01)
  else:
    # |u|^2 is chi-squared with 2 degrees of freedom: P(|u| < 1) = 1 - exp(-1/2).
    np.testing.assert_allclose(np.mean(radius < aperture), 1 - np.exp(-0.5), atol=0.01)


def test_sample_lens_offsets_broadcasts():
  lens_x, lens_y = jnp.array([1.0, 0.0, 0.0]), jnp.array([0.0, 0.0, 1.0])
  a = _sample_lens_offsets(jax.random.PRNGKey(0), jnp.ones((4, 5, 1)), 'disk', lens_x, lens_y)
  assert a.shape == (4, 5, 3)
  np.testing.assert_array_equal(a[..., 1], 0.0)


def test_unknown_aperture_shape_raises():
  with pytest.raises(ValueError, match='hexagon'):
    ipe_filters.aperture_second_moment(jnp.ones(1), 'hexagon')
  with pytest.raises(ValueError, match='hexagon'):
    ipe_filters.sample_lens_offsets(jax.random.PRNGKey(0), jnp.ones((1, 1)), 'hexagon',
                                    jnp.eye(3)[0], jnp.eye(3)[1])
  with pytest.raises(ValueError, match='hexagon'):
    ipe_filters.encode_lens(jnp.ones(1), jnp.ones(1), 1.0, 2.0, shape='hexagon')


def test_aperture_second_moment():
  a = jnp.array([0.0, 0.5, 2.0])
  np.testing.assert_allclose(_aperture_second_moment(a, 'gaussian'), a**2)
  np.testing.assert_allclose(_aperture_second_moment(a, 'disk'), a**2 / 4)


def test_lens_covariance_vanishes_at_focus_and_grows_away_from_it():
  camtoworld, _, _ = _camera()
  lens_x, lens_y = ipe_filters.lens_axes(jnp.asarray(camtoworld, jnp.float32))
  focus = jnp.array([2.5])
  t = jnp.concatenate([jnp.linspace(0.1, 2.4, 30), focus, jnp.linspace(2.6, 8.0, 30)])
  cov = _lens_covariance(t, jnp.zeros_like(t), focus, jnp.array([0.09]), lens_x,
                                    lens_y)
  size = np.asarray(jnp.trace(cov, axis1=-2, axis2=-1))
  at_focus = int(np.flatnonzero(np.asarray(t) == 2.5)[0])
  np.testing.assert_array_equal(np.asarray(cov[at_focus]), 0.0)
  assert np.all(np.diff(size[:at_focus + 1]) < 0)  # Shrinks towards the focus...
  assert np.all(np.diff(size[at_focus:]) > 0)  # ... and grows behind it.
  # A thicker section (t_var > 0) is blurrier than a thin one at the same mean depth.
  thick = _defocus_scale(t, jnp.full_like(t, 0.1), focus)
  assert np.all(np.asarray(thick) > np.asarray(_defocus_scale(t, 0 * t, focus)))


def test_lens_covariance_is_exactly_zero_for_zero_aperture():
  rng = np.random.default_rng(4)
  rotation = _random_rotation(rng)
  t_mean = jnp.asarray(rng.uniform(0.1, 10, (7, 16)), jnp.float32)
  t_var = jnp.asarray(rng.uniform(0, 0.1, (7, 16)), jnp.float32)
  focus = jnp.asarray(rng.uniform(0.5, 5, (7, 1)), jnp.float32)
  for shape in ipe_filters.APERTURE_SHAPES:
    s2 = _aperture_second_moment(jnp.zeros((7, 1)), shape)
    cov = _lens_covariance(t_mean, t_var, focus, s2, jnp.asarray(rotation[:, 0]),
                                      jnp.asarray(rotation[:, 1]))
    assert cov.shape == (7, 16, 3, 3)
    np.testing.assert_array_equal(np.asarray(cov), 0.0)


@hypothesis.given(st.integers(0, 2**31 - 1))
@hypothesis.settings(max_examples=25, deadline=None)
def test_lens_covariance_is_symmetric_psd_with_the_lens_plane_as_eigenspace(seed):
  rng = np.random.default_rng(seed)
  rotation = _random_rotation(rng)
  t_mean = rng.uniform(1e-3, 100, (4, 8))
  t_var = rng.uniform(0, 1, (4, 8)) * t_mean**2 / 12
  focus = np.exp(rng.uniform(np.log(1e-3), np.log(1e3), (4, 1)))
  s2 = rng.uniform(0, 1, (4, 1))**4
  f32 = functools.partial(jnp.asarray, dtype=jnp.float32)
  cov = np.asarray(_lens_covariance(
      f32(t_mean), f32(t_var), f32(focus), f32(s2), f32(rotation[:, 0]), f32(rotation[:, 1])),
      np.float64)
  np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
  expected = s2 * ((t_mean - focus)**2 + t_var) / focus**2
  eigenvalues = np.linalg.eigvalsh(cov)  # Ascending: 0, then the lens term twice.
  tol = 1e-5 * np.abs(eigenvalues).max(-1, keepdims=True) + 1e-30
  assert np.all(eigenvalues >= -tol)
  np.testing.assert_allclose(eigenvalues[..., 0], 0.0, atol=tol[..., 0].max())
  np.testing.assert_allclose(eigenvalues[..., 1:], np.repeat(expected[..., None], 2, -1),
                             rtol=1e-4, atol=1e-30)
  # The optical axis is the null direction: no blur along it.
  np.testing.assert_allclose(cov @ rotation[:, 2], 0.0, atol=tol.max())


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_kernel_is_symmetric_minus_offset_gives_back_the_chief_ray(shape):
  camtoworld, o, d = _camera()
  focus = 2.9
  o2, d2, _, a = _trace(jax.random.PRNGKey(5), camtoworld, o, d, 0.3, focus, shape, 1000)
  o3, d3, v3 = _rays_through_lens(
      jnp.asarray(o2, jnp.float32), jnp.asarray(d2, jnp.float32), -jnp.asarray(a, jnp.float32),
      jnp.asarray([focus]))
  np.testing.assert_allclose(np.asarray(o3), np.broadcast_to(o, o3.shape), atol=1e-6)
  np.testing.assert_allclose(np.asarray(d3), np.broadcast_to(d, d3.shape), atol=1e-6)
  np.testing.assert_allclose(np.asarray(v3), np.broadcast_to(d / np.linalg.norm(d), v3.shape),
                             atol=1e-6)


def test_defocus_scale_matches_its_formula_and_its_derivative():
  t_mean, t_var = jnp.array([0.5, 3.0, 7.0]), jnp.array([0.01, 0.2, 0.0])
  focus = jnp.array([2.0])
  np.testing.assert_allclose(_defocus_scale(t_mean, t_var, focus),
                             ((t_mean - 2.0)**2 + t_var) / 4.0, rtol=1e-6)
  grad = jax.jit(jax.grad(lambda f: _defocus_scale(t_mean, t_var, f).sum()))(focus)
  expected = np.sum(-2 * t_mean * (t_mean - 2.0) / 8.0 - 2 * t_var / 8.0)
  np.testing.assert_allclose(grad, [expected], rtol=1e-5)


@jax.jit
def _defocus_value_and_grad(t_mean, t_var, focus):
  return jax.value_and_grad(lambda f: ipe_filters.defocus_scale(t_mean, t_var, f).sum())(focus)


@pytest.mark.parametrize('focus', [0.0, 1e-30, 1e-8, 1e-4, 1.0, 1e6, np.inf])
def test_defocus_scale_is_finite_for_tiny_focus(focus):
  t_mean, t_var = jnp.array([1e-3, 1.0, 1e3]), jnp.array([0.0, 0.1, 10.0])
  value, grad = _defocus_value_and_grad(t_mean, t_var, jnp.array([focus]))
  assert np.isfinite(value) and np.all(np.isfinite(grad))


_NEAR, _FAR = 2.0, 6.0


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_encode_lens_finite_and_monotone_in_focus(shape):
  focus = jnp.asarray(np.logspace(-4, 6, 101), jnp.float32)[:, None]
  for aperture in [0.0, 0.1]:
    features = np.asarray(_encode_lens(
        focus, jnp.full_like(focus, aperture), _NEAR, _FAR, shape))
    assert features.shape == (101, 2)
    assert np.all(np.isfinite(features))
    if aperture == 0:  # A pinhole has no focus: every F gives the same features (0, -1).
      np.testing.assert_array_equal(features[:, 0], 0.0)
    else:
      assert np.all(np.diff(features[:, 0]) < 0)  # Strictly decreasing in F.
    np.testing.assert_array_equal(features[:, 1], features[0, 1])  # The aperture's is not F's.
  # Inside the scene the focus feature spans [-1, 1] (at full aperture weight); outside it stays
  # moderate.
  inside = _encode_lens(jnp.array([[_NEAR], [_FAR]]), jnp.full((2, 1), 100.0), _NEAR, _FAR)
  np.testing.assert_allclose(inside[:, 0], [1.0, -1.0], atol=1e-6)
  assert np.abs(features[:, 0]).max() < 20
  extremes = _encode_lens(jnp.array([[0.0], [1e-30], [np.inf]]), jnp.zeros((3, 1)),
                                     _NEAR, _FAR)
  assert np.all(np.isfinite(np.asarray(extremes)))


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_encode_lens_finite_and_monotone_in_aperture(shape):
  aperture = jnp.asarray(np.concatenate([[0.0], np.logspace(-6, 2, 81)]), jnp.float32)[:, None]
  features = np.asarray(_encode_lens(
      jnp.full_like(aperture, 3.0), aperture, _NEAR, _FAR, shape))
  assert np.all(np.isfinite(features))
  assert np.all(np.diff(features[:, 1]) > 0)  # Strictly increasing in A.
  assert features[0, 1] == -1.0  # A pinhole maps to exactly -1.
  np.testing.assert_array_equal(features[:, 0], features[0, 0])
  # alpha = rms * (1/near - 1/far) = max_angle maps to +1.
  rms = 0.1 / (1 / _NEAR - 1 / _FAR)
  top = _encode_lens(jnp.array([3.0]), jnp.array([rms * (2 if shape == 'disk' else 1)]),
                                _NEAR, _FAR, shape)
  np.testing.assert_allclose(top[1], 1.0, atol=1e-5)


def test_encode_lens_disk_uses_its_second_moment():
  gaussian = _encode_lens(jnp.array([3.0]), jnp.array([0.2]), _NEAR, _FAR, 'gaussian')
  disk = _encode_lens(jnp.array([3.0]), jnp.array([0.4]), _NEAR, _FAR, 'disk')
  np.testing.assert_allclose(gaussian, disk, rtol=1e-6)


def test_encode_lens_rejects_bad_range():
  with pytest.raises(ValueError, match='near'):
    ipe_filters.encode_lens(jnp.ones(1), jnp.ones(1), 0.0, 1.0)
  with pytest.raises(ValueError, match='near'):
    ipe_filters.encode_lens(jnp.ones(1), jnp.ones(1), 3.0, 1.0)


@pytest.mark.parametrize('shape', ipe_filters.APERTURE_SHAPES)
def test_gradients_wrt_focus_and_aperture_are_finite(shape):
  camtoworld, _, _ = _camera()
  lens_x, lens_y = ipe_filters.lens_axes(jnp.asarray(camtoworld, jnp.float32))
  t_mean, t_var = jnp.array([0.5, 2.0, 3.0, 10.0]), jnp.array([0.0, 0.01, 0.1, 1.0])

  def covariance_sum(f, a):
    s2 = _aperture_second_moment(a, shape)
    return _lens_covariance(t_mean, t_var, f, s2, lens_x, lens_y).sum()

  def encoding_sum(f, a):
    return _encode_lens(f, a, _NEAR, _FAR, shape).sum()

  def aperture_feature(f, a):
    return _encode_lens(f, a, _NEAR, _FAR, shape)[1]

  grad_fns = [jax.jit(jax.grad(fn, argnums=(0, 1)))
              for fn in [covariance_sum, encoding_sum, aperture_feature]]
  for focus in [0.0, 1e-4, 0.7, 3.0, 1e5, np.inf]:
    for aperture in [0.0, 0.25]:
      args = (jnp.array([focus]), jnp.array([aperture]))
      for grad_fn in grad_fns:
        grads = grad_fn(*args)
        assert all(np.all(np.isfinite(np.asarray(g))) for g in grads), (focus, aperture, grads)
      # The log-aperture feature has a non-zero slope at A = 0: a pinhole is not a flat spot.
      assert grad_fns[2](*args)[1][0] > 0
