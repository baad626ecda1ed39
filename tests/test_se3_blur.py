"""Tests for internal/se3_blur.py: closed forms against scipy's matrix exponential."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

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
    got = np.asarray(se3_blur.se3_exp(jnp.asarray(xis)))
  np.testing.assert_allclose(got, expected, atol=1e-12 if x64 else 2e-6)


@pytest.mark.parametrize('x64', [False, True])
def test_so3_exp_matches_scipy_expm(x64):
  rng = np.random.default_rng(2)
  omegas = _random_twists(rng, _ANGLES)[:, :3]
  expected = np.stack([scipy.linalg.expm(_twist_matrix(np.r_[w, 0, 0, 0]))[:3, :3]
                       for w in omegas])
  with jax.enable_x64(x64):
    got = np.asarray(se3_blur.so3_exp(omegas))
  np.testing.assert_allclose(got, expected, atol=1e-12 if x64 else 2e-6)


def test_tiny_twist_exp_is_identity_plus_twist():
  xi = np.array([1e-8, -2e-8, 3e-8, 1e-8, 2e-8, -1e-8])
  with jax.enable_x64(True):
    got = np.asarray(se3_blur.se3_exp(xi))
  np.testing.assert_allclose(got, np.eye(4) + _twist_matrix(xi), atol=1e-15)


@pytest.mark.parametrize('x64', [False, True])
def test_se3_log_inverts_exp(x64):
  rng = np.random.default_rng(3)
  xis = _random_twists(rng, _ANGLES)
  with jax.enable_x64(x64):
    got = np.asarray(se3_blur.se3_log(se3_blur.se3_exp(xis)))
  # Near pi the rotation angle is ill-conditioned (d theta ~ d R / sin(theta)) in float32.
  np.testing.assert_allclose(got, xis, atol=1e-9 if x64 else 2e-4)


def test_se3_log_of_scipy_expm_at_pi_minus():
  """Log of an exact (float64, scipy) transform near theta = pi recovers the twist."""
  xi = np.array([0.0, 0.0, np.pi - 1e-6, 0.3, -0.2, 0.1])
  with jax.enable_x64(True):
    got = np.asarray(se3_blur.se3_log(scipy.linalg.expm(_twist_matrix(xi))))
  np.testing.assert_allclose(got, xi, atol=1e-6)


def test_se3_log_accepts_3x4():
  xi = np.array([0.1, 0.2, -0.3, 0.5, 0.0, -0.5], np.float32)
  t = se3_blur.se3_exp(xi)
  np.testing.assert_allclose(se3_blur.se3_log(t[:3]), se3_blur.se3_log(t), atol=1e-7)


def test_exp_and_log_gradients_finite_at_zero():
  def exp_sum(xi):
    return jnp.sum(se3_blur.se3_exp(xi) * jnp.arange(16.0).reshape(4, 4))

  grad = jax.grad(exp_sum)(jnp.zeros(6))
  assert np.all(np.isfinite(grad))
  # d exp(xi^)/d xi at 0 is the generator basis: check against the linear term.
  weights = np.arange(16.0).reshape(4, 4)
  expected = [np.sum(_twist_matrix(e) * weights) for e in np.eye(6)]
  np.testing.assert_allclose(grad, expected, atol=1e-5)

  jac = jax.jacfwd(se3_blur.so3_exp)(jnp.zeros(3))
  assert np.all(np.isfinite(jac))

  log_grad = jax.grad(lambda t: jnp.sum(se3_blur.se3_log(t)))(jnp.eye(4))
  assert np.all(np.isfinite(log_grad))


def test_pure_translation_moves_centre_by_s_r_v():
  rng = np.random.default_rng(4)
  rot = np.asarray(se3_blur.so3_exp(rng.normal(size=3)))
  c0 = rng.normal(size=3)
  c2w = np.concatenate([rot, c0[:, None]], axis=1)  # 3x4
  v = np.array([0.3, -0.1, 0.2])
  xi = np.r_[0.0, 0.0, 0.0, v]
  for s in [-0.5, -0.2, 0.0, 0.25, 0.5]:
    moved = np.asarray(se3_blur.apply_camera_motion(c2w, xi, s))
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
  moved = np.asarray(se3_blur.apply_camera_motion(c2w, xi, s))
  assert moved.shape == (5, 4, 4)
  for si, m in zip(s, moved):
    np.testing.assert_allclose(m, c2w @ scipy.linalg.expm(si * _twist_matrix(xi)), atol=1e-5)
  # Rotation first, camera frame: a rotation about the camera's own y axis keeps the centre.
  yaw = np.asarray(se3_blur.apply_camera_motion(c2w, np.r_[0, 0.3, 0, 0, 0, 0], 0.5))
  np.testing.assert_allclose(yaw[:3, 3], c2w[:3, 3], atol=1e-6)
  np.testing.assert_allclose(yaw[:3, 1], c2w[:3, 1], atol=1e-6)


def test_apply_camera_motion_rejects_bad_shape():
  with pytest.raises(ValueError):
    se3_blur.apply_camera_motion(np.eye(3), np.zeros(6), 0.0)
