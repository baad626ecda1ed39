"""Tests of internal/coord.py against Monte Carlo."""

import jax.numpy as jnp
import numpy as np
import pytest

from internal import coord


def test_integrated_pos_enc_matches_monte_carlo():
  rng = np.random.default_rng(0)
  mean = rng.normal(size=3)
  var = np.array([1e-4, 0.01, 0.3])
  samples = mean + np.sqrt(var) * rng.normal(size=(1_000_000, 3))
  min_deg, max_deg = 0, 5
  scales = 2.0**np.arange(min_deg, max_deg)
  scaled = (samples[:, None, :] * scales[:, None]).reshape(len(samples), -1)
  mc = np.concatenate([np.sin(scaled), np.cos(scaled)], -1).mean(0)
  ipe = coord.integrated_pos_enc(jnp.array(mean, jnp.float32), jnp.array(var, jnp.float32),
                                 min_deg, max_deg)
  np.testing.assert_allclose(ipe, mc, atol=4e-3)


def test_pos_enc_layout():
  x = jnp.array([[0.1, -0.2, 0.3]])
  enc = coord.pos_enc(x, 0, 2)
  np.testing.assert_allclose(enc[0, :3], x[0])
  np.testing.assert_allclose(enc[0, 3:6], np.sin(x[0]), rtol=1e-6)
  np.testing.assert_allclose(enc[0, 9:12], np.cos(x[0]), rtol=1e-5, atol=1e-6)


def test_contract_identity_inside_bounded_outside_and_continuous():
  rng = np.random.default_rng(0)
  inside = rng.normal(size=(100, 3))
  inside *= (0.99 * rng.random((100, 1)) / np.linalg.norm(inside, axis=-1, keepdims=True))
  np.testing.assert_allclose(coord.contract(jnp.array(inside)), inside, rtol=1e-6)
  far = rng.normal(size=(100, 3)) * 1e6
  assert np.all(np.linalg.norm(coord.contract(jnp.array(far)), axis=-1) < 2.0 + 1e-6)
  on_sphere = np.array([[0.6, 0.8, 0.0]])
  np.testing.assert_allclose(coord.contract(jnp.array(on_sphere * 1.0001)), on_sphere, atol=1e-3)


@pytest.mark.parametrize('radius', [0.5, 1.5, 4.0, 30.0])
def test_contracted_covariance_matches_monte_carlo(radius):
  rng = np.random.default_rng(1)
  mean = np.array([0.6, -0.48, 0.64]) * radius
  a = rng.normal(size=(3, 3))
  cov = a @ a.T * (0.01 * radius)**2  # Small relative to the distance: linearisation holds.
  samples = rng.multivariate_normal(mean, cov, 400_000)
  contracted = np.asarray(coord.contract(jnp.array(samples, jnp.float32)), np.float64)
  fn_mean, fn_cov = coord.track_linearize(coord.contract, jnp.array(mean, jnp.float32),
                                          jnp.array(cov, jnp.float32))
  np.testing.assert_allclose(fn_mean, contracted.mean(0), atol=1e-3 * max(1, 1 / radius))
  mc_cov = np.cov(contracted.T)
  np.testing.assert_allclose(fn_cov, mc_cov, atol=0.03 * np.abs(mc_cov).max())


def test_lift_and_diagonalize_projects_the_covariance():
  rng = np.random.default_rng(2)
  a = rng.normal(size=(3, 3))
  cov = a @ a.T
  basis = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :2]
  mean = rng.normal(size=3)
  proj_mean, proj_var = coord.lift_and_diagonalize(jnp.array(mean), jnp.array(cov),
                                                   jnp.array(basis))
  np.testing.assert_allclose(proj_mean, mean @ basis, rtol=1e-5)
  np.testing.assert_allclose(proj_var, np.diag(basis.T @ cov @ basis), rtol=1e-5)


@pytest.mark.parametrize('subdivisions,count', [(1, 6), (2, 21), (3, 46)])
def test_icosahedron_basis_is_a_tight_frame_of_distinct_unit_directions(subdivisions, count):
  basis = coord.icosahedron_basis(subdivisions)
  assert basis.shape == (3, count)
  np.testing.assert_allclose(np.linalg.norm(basis, axis=0), 1, atol=1e-6)
  cosines = np.abs(basis.T @ basis)[~np.eye(count, dtype=bool)]
  assert cosines.max() < 1 - 1e-3  # No direction twice, nor its antipode.
  np.testing.assert_allclose(basis @ basis.T, count / 3 * np.eye(3), atol=1e-5)


def test_icosahedron_basis_keeps_a_flat_gaussian_flat():
  # A disk-shaped covariance (a lens beam) in a plane tilted against the axes: along the axes its
  # variances are all alike, along the icosahedron's directions they range from ~0 to the disk's.
  normal = np.array([1.0, 1.0, 1.0]) / np.sqrt(3)
  disk = np.eye(3) - np.outer(normal, normal)
  _, axis_var = coord.lift_and_diagonalize(jnp.zeros(3), jnp.asarray(disk), coord.identity_basis())
  _, ico_var = coord.lift_and_diagonalize(jnp.zeros(3), jnp.asarray(disk),
                                          coord.icosahedron_basis(2))
  assert np.ptp(np.asarray(axis_var)) < 1e-6
  assert np.min(ico_var) < 0.15 and np.max(ico_var) > 0.99
