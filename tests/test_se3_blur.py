"""Tests for internal/se3_blur.py: closed forms against scipy's matrix exponential, and the
linearised motion-blur filter against finite differences and exact exponentials."""

import hypothesis
from hypothesis import strategies as st
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from internal import camera_utils
from internal import se3_blur


def _twist_matrix(xi: np.ndarray) -> np.ndarray:
  """4x4 matrix xi^ = [[[omega]_x, v], [0, 0]] (float64, numpy)."""
  w, v = xi[:3], xi[3:]
  m = np.zeros((4, 4))
  m[:3, :3] = [[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]
  m[:3, 3] = v
  return m


def _random_twists(rng: np.random.Generator, angles: np.ndarray) -> np.ndarray:
  """Twists with random axes, rotation angles `angles` and translations in [-1, 1]^3."""
  axes = rng.normal(size=(len(angles), 3))
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  return np.concatenate([axes * angles[:, None], rng.uniform(-1, 1, (len(angles), 3))], -1)


# The functions under test, jitted: one compilation per input shape and dtype costs far less CPU
# time than eager op-by-op dispatch, and it checks that they trace.
_se3_exp = jax.jit(se3_blur.se3_exp)
_so3_exp = jax.jit(se3_blur.so3_exp)
_se3_log = jax.jit(se3_blur.se3_log)
_apply_camera_motion = jax.jit(se3_blur.apply_camera_motion)
_point_jacobian = jax.jit(se3_blur.point_jacobian)
_world_to_camera_points = jax.jit(se3_blur.world_to_camera_points)
_twist_cov = jax.jit(se3_blur.constant_velocity_twist_covariance)
_motion_covariance = jax.jit(se3_blur.motion_covariance)
_constant_velocity_cov = jax.jit(se3_blur.constant_velocity_motion_covariance)
_move_rays = jax.jit(se3_blur.move_rays)
_encode_motion = jax.jit(se3_blur.encode_motion,
                         static_argnames=('rotation_scale', 'translation_scale'))


_ANGLES = np.array([0.0, 1e-8, 1e-6, 1e-4, 1e-2, 0.05, 0.1, 0.3, 1.0, 2.0, 2.5, 3.0, 3.1])


def test_skew_is_cross_product():
  rng = np.random.default_rng(0)
  w, p = rng.normal(size=(2, 5, 3))
  np.testing.assert_allclose(
      np.einsum('nij,nj->ni', se3_blur.skew(w), p), np.cross(w, p), atol=1e-6)


@pytest.mark.parametrize('x64', [False, True])
def test_se3_exp_matches_scipy_expm(x64):
  rng = np.random.default_rng(1)
  xis = _random_twists(rng, _ANGLES)
  expected = np.stack([scipy.linalg.expm(_twist_matrix(xi)) for xi in xis])
  with jax.enable_x64(x64):
    got = np.asarray(_se3_exp(jnp.asarray(xis)))
  np.testing.assert_allclose(got, expected, atol=1e-12 if x64 else 2e-6)


@pytest.mark.parametrize('x64', [False, True])
def test_so3_exp_matches_scipy_expm(x64):
  rng = np.random.default_rng(2)
  omegas = _random_twists(rng, _ANGLES)[:, :3]
  expected = np.stack([scipy.linalg.expm(_twist_matrix(np.r_[w, 0, 0, 0]))[:3, :3]
                       for w in omegas])
  with jax.enable_x64(x64):
    got = np.asarray(_so3_exp(omegas))
  np.testing.assert_allclose(got, expected, atol=1e-12 if x64 else 2e-6)


def test_tiny_twist_exp_is_identity_plus_twist():
  xi = np.array([1e-8, -2e-8, 3e-8, 1e-8, 2e-8, -1e-8])
  with jax.enable_x64(True):
    got = np.asarray(_se3_exp(xi))
  np.testing.assert_allclose(got, np.eye(4) + _twist_matrix(xi), atol=1e-15)


@pytest.mark.parametrize('x64', [False, True])
def test_se3_log_inverts_exp(x64):
  rng = np.random.default_rng(3)
  xis = _random_twists(rng, _ANGLES)
  with jax.enable_x64(x64):
    got = np.asarray(_se3_log(_se3_exp(xis)))
  # Near pi the rotation angle is ill-conditioned (d theta ~ d R / sin(theta)) in float32.
  np.testing.assert_allclose(got, xis, atol=1e-9 if x64 else 2e-4)


def test_se3_log_of_scipy_expm_at_pi_minus():
  """Log of an exact (float64, scipy) transform near theta = pi recovers the twist."""
  xi = np.array([0.0, 0.0, np.pi - 1e-6, 0.3, -0.2, 0.1])
  with jax.enable_x64(True):
    got = np.asarray(_se3_log(scipy.linalg.expm(_twist_matrix(xi))))
  np.testing.assert_allclose(got, xi, atol=1e-6)


def test_se3_log_accepts_3x4():
  xi = np.array([0.1, 0.2, -0.3, 0.5, 0.0, -0.5], np.float32)
  t = _se3_exp(xi)
  np.testing.assert_allclose(_se3_log(t[:3]), _se3_log(t), atol=1e-7)


def test_exp_and_log_gradients_finite_at_zero():
  def exp_sum(xi):
    return jnp.sum(se3_blur.se3_exp(xi) * jnp.arange(16.0).reshape(4, 4))

  grad = jax.jit(jax.grad(exp_sum))(jnp.zeros(6))
  assert np.all(np.isfinite(grad))
  # d exp(xi^)/d xi at 0 is the generator basis: check against the linear term.
  weights = np.arange(16.0).reshape(4, 4)
  expected = [np.sum(_twist_matrix(e) * weights) for e in np.eye(6)]
  np.testing.assert_allclose(grad, expected, atol=1e-5)

  jac = jax.jit(jax.jacfwd(se3_blur.so3_exp))(jnp.zeros(3))
  assert np.all(np.isfinite(jac))

  log_grad = jax.jit(jax.grad(lambda t: jnp.sum(se3_blur.se3_log(t))))(jnp.eye(4))
  assert np.all(np.isfinite(log_grad))


def test_pure_translation_moves_centre_by_s_r_v():
  rng = np.random.default_rng(4)
  rot = np.asarray(_so3_exp(rng.normal(size=3)))
  c0 = rng.normal(size=3)
  c2w = np.concatenate([rot, c0[:, None]], axis=1)  # 3x4
  v = np.array([0.3, -0.1, 0.2])
  xi = np.r_[0.0, 0.0, 0.0, v]
  for s in [-0.5, -0.2, 0.0, 0.25, 0.5]:
    moved = np.asarray(_apply_camera_motion(c2w, xi, s))
    assert moved.shape == (3, 4)
    np.testing.assert_allclose(moved[:, 3], c0 + s * rot @ v, atol=1e-6)
    np.testing.assert_allclose(moved[:, :3], rot, atol=1e-6)


def test_apply_camera_motion_matches_matrix_product_and_broadcasts():
  rng = np.random.default_rng(5)
  xi = _random_twists(rng, np.array([0.4]))[0]
  c2w = np.eye(4)
  c2w[:3, :3] = scipy.linalg.expm(_twist_matrix(np.r_[rng.normal(size=3), 0, 0, 0]))[:3, :3]
  c2w[:3, 3] = rng.normal(size=3)
  s = np.linspace(-0.5, 0.5, 5)
  moved = np.asarray(_apply_camera_motion(c2w, xi, s))
  assert moved.shape == (5, 4, 4)
  for si, m in zip(s, moved):
    np.testing.assert_allclose(m, c2w @ scipy.linalg.expm(si * _twist_matrix(xi)), atol=1e-5)
  # Rotation first, camera frame: a rotation about the camera's own y axis keeps the centre.
  yaw = np.asarray(_apply_camera_motion(c2w, np.r_[0, 0.3, 0, 0, 0, 0], 0.5))
  np.testing.assert_allclose(yaw[:3, 3], c2w[:3, 3], atol=1e-6)
  np.testing.assert_allclose(yaw[:3, 1], c2w[:3, 1], atol=1e-6)


def test_apply_camera_motion_rejects_bad_shape():
  with pytest.raises(ValueError):
    se3_blur.apply_camera_motion(np.eye(3), np.zeros(6), 0.0)


def _camera():
  """A camera with a non-trivial rotation: camtoworld [3, 4], R [3, 3], c [3] (float64)."""
  camtoworld = camera_utils.look_at([3.0, -2.0, 1.5], [0.2, 0.1, -0.3], [0.0, 0.0, 1.0])
  rotation = camtoworld[:, :3]
  assert np.abs(np.abs(rotation) - np.eye(3)).max() > 0.3  # Really rotated.
  return camtoworld, rotation, camtoworld[:, 3]


def _points_in_view(rng: np.random.Generator, n: int) -> np.ndarray:
  """[n, 3] camera-frame points in front of the camera (depth 1 to 6, within a 53-degree cone)."""
  depth = rng.uniform(1.0, 6.0, n)
  xy = rng.uniform(-0.5, 0.5, (n, 2)) * depth[:, None]
  return np.concatenate([xy, -depth[:, None]], axis=-1)


def test_world_to_camera_points_inverts_camera_to_world():
  rng = np.random.default_rng(10)
  _, rotation, centre = _camera()
  p = _points_in_view(rng, 7)
  world = p @ rotation.T + centre
  with jax.enable_x64(True):
    got = np.asarray(_world_to_camera_points(world, rotation, centre))
  np.testing.assert_allclose(got, p, atol=1e-12)


def test_point_jacobian_matches_finite_differences_of_exponential():
  """d/ds [exp(s xi^) p] at s = 0 equals J(p) xi (central differences, float64)."""
  rng = np.random.default_rng(11)
  xis = _random_twists(rng, np.array([0.3, 1.0, 2.0, 0.05, 0.7]))
  p = rng.normal(size=(5, 3)) * 3.0
  h = 1e-5

  @jax.jit
  def action(s):
    m = se3_blur.se3_exp(s * xis)
    return jnp.einsum('nij,nj->ni', m[:, :3, :3], p) + m[:, :3, 3]

  with jax.enable_x64(True):
    numeric = (np.asarray(action(h)) - np.asarray(action(-h))) / (2 * h)
    jac = np.asarray(_point_jacobian(p))
  assert jac.shape == (5, 3, 6)
  np.testing.assert_allclose(np.einsum('nij,nj->ni', jac, xis), numeric, atol=1e-8)


# Rotation magnitudes |omega| (radians per exposure) swept against the exact exponential.
_SWEEP_ANGLES = (0.001, 0.01, 0.05, 0.1, 0.3, 1.0, 1.5, 2.0, 3.0)


def test_motion_covariance_matches_monte_carlo_over_exact_exponentials():
  """Linearised covariance R J S J^T R^T against exposures sampled with the exact exponential.

  For each |omega| (fixed random axis, fixed translation v), the world points X(s) = T0 exp(s xi^) p
  that the pixels see at fixed camera-frame points p are sampled over s ~ U[-1/2, 1/2] and their
  empirical covariance is compared with motion_covariance(p, R, xi xi^T / 12) (relative Frobenius
  error, worst over the points). The s are jittered-stratified (uniform marginally) and shared
  by all angles: plain Monte Carlo's relative noise on a variance, sqrt(0.8 / N), would swamp the
  linearisation error at small angles.

  Measured (this seed): the error grows like ~0.054 theta^2: 8e-8 at 0.001 rad, 4.6e-6 at 0.01,
  1.3e-4 at 0.05, 5.3e-4 at 0.1, 0.48% at 0.3, 5.4% at 1 rad, 12.5% at 1.5, 23% at 2, 59% at 3.
  The linearisation stops being useful (error > 10%) near theta = 1.35 rad per exposure (a
  +-39 degree swing during the exposure); at practical blur (theta < 0.3) it is below 0.5%.
  The printed `mean shift` is |E[X(s)] - X(0)| over the rms spread: the linearised filter also
  centres the blur at X(0), off by ~0.14 theta standard deviations.
  """
  rng = np.random.default_rng(12)
  camtoworld, rotation, centre = _camera()
  p = _points_in_view(rng, 8)
  world_points = p @ rotation.T + centre
  axis = rng.normal(size=3)
  axis /= np.linalg.norm(axis)
  v = np.array([0.05, 0.02, -0.03])  # World units per exposure.
  n = 20_000
  s = -0.5 + (np.arange(n) + rng.uniform(size=n)) / n

  errors, shifts = [], []
  with jax.enable_x64(True):
    p_cam = _world_to_camera_points(world_points, rotation, centre)
    for theta in _SWEEP_ANGLES:
      xi = np.r_[theta * axis, v]
      poses = np.asarray(_apply_camera_motion(camtoworld, xi, s))  # [n, 3, 4]
      exact = np.einsum('nij,pj->npi', poses[:, :, :3], p) + poses[:, None, :, 3]  # [n, P, 3]
      mean = exact.mean(axis=0)
      centred = exact - mean
      empirical = np.einsum('npi,npj->pij', centred, centred) / n
      linear = np.asarray(_motion_covariance(p_cam, rotation, _twist_cov(xi)))
      rel = np.linalg.norm(linear - empirical, axis=(-2, -1)) / np.linalg.norm(
          empirical, axis=(-2, -1))
      rms = np.sqrt(np.trace(empirical, axis1=-2, axis2=-1))
      errors.append(rel.max())
      shifts.append((np.linalg.norm(mean - world_points, axis=-1) / rms).max())

  print('\n|omega| (rad/exposure)  rel. Frobenius error  mean shift / rms spread')
  for theta, err, shift in zip(_SWEEP_ANGLES, errors, shifts):
    print(f'{theta:22.3f}  {err:20.2e}  {shift:23.3f}')
  errors = np.array(errors)
  angles = np.array(_SWEEP_ANGLES)
  assert np.all(errors[angles <= 0.3] < 0.02), errors
  assert np.all(np.diff(errors) > 0), errors  # Grows with the angle.
  assert errors[angles == 1.0][0] < 0.1 < errors[angles == 1.5][0], errors  # Useful up to ~1.35.


def test_rank_one_motion_covariance_equals_the_general_form():
  """The filter's rank-one path u u^T / 12 against R J(p) (xi xi^T / 12) J(p)^T R^T, per ray.

  Three rays (different poses and twists, one of them zero) with five samples each, in float64.
  """
  rng = np.random.default_rng(15)
  centres = rng.normal(size=(3, 3))
  points = centres[:, None, :] + rng.normal(size=(3, 5, 3)) * 3
  xi = _random_twists(rng, np.array([0.0, 0.2, 1.0]))
  xi[0] = 0.0
  with jax.enable_x64(True):
    rotations = np.asarray(_so3_exp(rng.normal(size=(3, 3))))  # Orthonormal to float64.
    general = np.asarray(_motion_covariance(
        _world_to_camera_points(points, rotations, centres), rotations, _twist_cov(xi)))
    rank_one = np.asarray(_constant_velocity_cov(points, rotations, centres, xi))
  assert rank_one.shape == (3, 5, 3, 3)
  assert np.all(rank_one[0] == 0)
  np.testing.assert_allclose(rank_one, general, rtol=1e-10, atol=1e-12)
  assert np.abs(general[1:]).max() > 1e-3  # Non-trivial.


def test_motion_covariance_across_rays_drops_only_the_motion_along_each_ray():
  """With ray directions: (I - d d^T) C (I - d d^T) of the full covariance C, which a rotation
  about the camera centre leaves unchanged for points on rays from that centre (float64)."""
  rng = np.random.default_rng(16)
  centres = rng.normal(size=(3, 3))
  directions = rng.normal(size=(3, 3))
  directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
  depths = rng.uniform(1.0, 6.0, size=(3, 5, 1))
  points = centres[:, None, :] + depths * directions[:, None, :]
  xi = _random_twists(rng, np.array([0.3, 0.2, 1.0]))
  with jax.enable_x64(True):
    rotations = np.asarray(_so3_exp(rng.normal(size=(3, 3))))
    full = np.asarray(_constant_velocity_cov(points, rotations, centres, xi))
    across = np.asarray(_constant_velocity_cov(points, rotations, centres, xi, directions))
    rotation_only = np.concatenate([xi[:, :3], np.zeros((3, 3))], axis=-1)
    rotation_full = np.asarray(_constant_velocity_cov(points, rotations, centres,
                                                      rotation_only))
    rotation_across = np.asarray(_constant_velocity_cov(points, rotations, centres,
                                                        rotation_only, directions))
  d = directions
  projector = np.eye(3) - d[:, None, :, None] * d[:, None, None, :]     # [3, 1, 3, 3]
  np.testing.assert_allclose(across, projector @ full @ projector, rtol=1e-10, atol=1e-14)
  np.testing.assert_allclose(np.einsum('rsij,rj->rsi', across, d), 0.0, atol=1e-14)
  np.testing.assert_allclose(rotation_across, rotation_full, rtol=1e-10, atol=1e-14)
  assert np.abs(full - across).max() > 1e-3  # The translations do move points along the rays.


def test_zero_twist_gives_zero_covariance_and_unmoved_rays():
  rng = np.random.default_rng(13)
  _, rotation, centre = _camera()
  p = _points_in_view(rng, 4).astype(np.float32)
  cov = np.asarray(_motion_covariance(p, rotation, _twist_cov(np.zeros(6, np.float32))))
  assert cov.shape == (4, 3, 3)
  assert np.all(cov == 0)

  origins = np.broadcast_to(centre, (4, 3)).astype(np.float32)
  directions = (np.c_[rng.uniform(-0.5, 0.5, (4, 2)), -np.ones(4)] @ rotation.T).astype(
      np.float32)
  rot = rotation.astype(np.float32)
  xi = _random_twists(rng, np.full(4, 0.4)).astype(np.float32)
  for twist, s in [(np.zeros((4, 6), np.float32), rng.uniform(-0.5, 0.5, (4, 1))),
                   (xi, np.zeros((4, 1)))]:
    o2, d2, v2 = (np.asarray(x) for x in _move_rays(origins, directions, rot, twist,
                                                    s.astype(np.float32)))
    np.testing.assert_array_equal(o2, origins)
    np.testing.assert_array_equal(d2, directions)
    np.testing.assert_allclose(v2, directions / np.linalg.norm(directions, axis=-1,
                                                                keepdims=True), rtol=1e-6)


def test_move_rays_keeps_camera_frame_z_and_moves_origin_to_moved_centre():
  rng = np.random.default_rng(14)
  camtoworld, rotation, centre = _camera()
  n = 6
  xi = _random_twists(rng, np.array([0.0, 1e-3, 0.1, 0.5, 1.0, 2.5]))
  s = rng.uniform(-0.5, 0.5, (n, 1))
  d_cam = np.c_[rng.uniform(-0.6, 0.6, (n, 2)), -np.ones(n)]
  directions = d_cam @ rotation.T
  origins = np.broadcast_to(centre, (n, 3))
  with jax.enable_x64(True):
    o2, d2, v2 = (np.asarray(x) for x in _move_rays(origins, directions, rotation, xi, s))
    moved = np.asarray(_apply_camera_motion(camtoworld, xi, s[:, 0]))  # [n, 3, 4]
  np.testing.assert_allclose(o2, moved[:, :, 3], atol=1e-12)
  # In the moved camera's frame the direction is the pixel's original camera-frame direction.
  d2_cam = np.einsum('nji,nj->ni', moved[:, :, :3], d2)
  np.testing.assert_allclose(d2_cam[:, 2], -1.0, atol=1e-12)
  np.testing.assert_allclose(d2_cam, d_cam, atol=1e-12)
  np.testing.assert_allclose(v2, d2 / np.linalg.norm(d2, axis=-1, keepdims=True), atol=1e-12)

  # A pure translation keeps the directions and shifts the origin by s R v.
  v = rng.uniform(-1, 1, (n, 3))
  with jax.enable_x64(True):
    o3, d3, _ = (np.asarray(x) for x in _move_rays(
        origins, directions, rotation, np.c_[np.zeros((n, 3)), v], s))
  np.testing.assert_array_equal(d3, directions)
  np.testing.assert_allclose(o3, centre + s * (v @ rotation.T), atol=1e-12)


@hypothesis.settings(max_examples=15, deadline=None, derandomize=True)
@hypothesis.given(seed=st.integers(0, 2**31 - 1),
                  log_scale=st.floats(-3.0, 3.0),
                  rank=st.integers(1, 6))
def test_motion_covariance_is_symmetric_psd(seed, log_scale, rank):
  """For random points, rotations and twist covariances S = L L^T of any rank (float32)."""
  rng = np.random.default_rng(seed)
  p = (rng.normal(size=(5, 3)) * 3.0).astype(np.float32)
  rotation = np.asarray(_so3_exp(rng.normal(size=3) * 2.0), np.float32)
  factor = rng.normal(size=(6, rank)) * 10.0**log_scale
  cov = np.asarray(_motion_covariance(p, rotation, (factor @ factor.T).astype(np.float32)),
                   np.float64)
  np.testing.assert_array_equal(cov, np.swapaxes(cov, -1, -2))
  eigenvalues = np.linalg.eigvalsh(cov)
  assert np.all(np.isfinite(eigenvalues))
  assert np.all(eigenvalues >= -1e-5 * np.abs(eigenvalues).max(axis=-1, keepdims=True))


def _covariance_total(xi, world, rotation, centre):
  """Sum of the motion covariances of world points for a constant-velocity twist xi."""
  p = se3_blur.world_to_camera_points(world, rotation, centre)
  return jnp.sum(se3_blur.motion_covariance(
      p, rotation, se3_blur.constant_velocity_twist_covariance(xi)))


def _moved_ray_total(xi, direction, rotation, centre):
  """Sum of the coordinates of a chief ray moved to the end of the exposure (s = 1/2)."""
  o, d, v = se3_blur.move_rays(centre, direction, rotation, xi, jnp.array([0.5]))
  return jnp.sum(o) + jnp.sum(d) + jnp.sum(v)


_covariance_value_and_grads = jax.jit(jax.value_and_grad(_covariance_total, argnums=(0, 1)))
_moved_ray_grad = jax.jit(jax.grad(_moved_ray_total))


@pytest.mark.parametrize('scale', [0.0, 1e-3, 1.0, 1e3])
def test_motion_covariance_values_and_gradients_finite(scale):
  """Float32 values and gradients (twist and sample positions) for zero up to 1e3 twists."""
  rng = np.random.default_rng(15)
  _, rotation, centre = _camera()
  rotation, centre = rotation.astype(np.float32), centre.astype(np.float32)
  world = (_points_in_view(rng, 4) @ rotation.T + centre).astype(np.float32)
  xi = (scale * _random_twists(rng, np.array([1.0]))[0]).astype(np.float32)
  value, (grad_xi, grad_world) = _covariance_value_and_grads(xi, world, rotation, centre)
  assert np.isfinite(value)
  assert np.all(np.isfinite(grad_xi)) and np.all(np.isfinite(grad_world))
  if scale == 0.0:
    assert value == 0
  assert np.all(np.isfinite(_moved_ray_grad(xi, world[0] - centre, rotation, centre)))


def test_encode_motion_is_finite_monotone_and_zero_at_rest():
  rotation_scale, translation_scale = 0.01, 0.05
  assert np.all(np.asarray(_encode_motion(np.zeros((2, 6), np.float32), rotation_scale=0.01,
                                          translation_scale=0.05)) == 0)
  # Each component swept over +-[1e-6, 1e6] (ratio ~1.8 per step), the others held at random values.
  magnitudes = np.logspace(-6, 6, 48)
  grid = np.r_[-magnitudes[::-1], 0.0, magnitudes].astype(np.float32)
  rng = np.random.default_rng(16)
  base = rng.normal(size=6).astype(np.float32)
  xis = np.tile(base, (6, len(grid), 1))
  for i in range(6):
    xis[i, :, i] = grid
  features = np.asarray(_encode_motion(xis, rotation_scale=rotation_scale,
                                       translation_scale=translation_scale))
  assert np.all(np.isfinite(features))
  for i in range(6):
    assert np.all(np.diff(features[i, :, i]) > 0), i  # Strictly increasing in its component.
    others = np.delete(features[i], i, axis=-1)
    np.testing.assert_array_equal(others, np.broadcast_to(others[0], others.shape))
  # Typical twists (one scale) map to unit range; the largest stay moderate.
  unit = np.asarray(_encode_motion(np.array([0.01] * 3 + [0.05] * 3, np.float32),
                                   rotation_scale=rotation_scale,
                                   translation_scale=translation_scale))
  np.testing.assert_allclose(unit, np.arcsinh(1.0), rtol=1e-6)
  assert np.abs(features).max() < 25
  grad = jax.jit(jax.vmap(jax.grad(lambda x: jnp.sum(se3_blur.encode_motion(
      x, rotation_scale, translation_scale)))))(xis.reshape(-1, 6))
  assert np.all(np.isfinite(grad))
  with pytest.raises(ValueError):
    se3_blur.encode_motion(np.zeros(6), rotation_scale=0.0, translation_scale=1.0)
