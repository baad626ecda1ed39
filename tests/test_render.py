"""Tests of internal/render.py against brute force."""

import jax
import numpy as np
import pytest

from internal import render

jax.config.update('jax_enable_x64', False)


def _sample_cone_section(rng, origin, direction, radius, t0, t1, n):
  """Points uniform in the volume of the section [t0, t1] of the cone o + t d, radius r t."""
  u = rng.random(n)
  t = (t0**3 + u * (t1**3 - t0**3))**(1 / 3)  # Cross-section area grows as t^2.
  rho = radius * t * np.sqrt(rng.random(n))
  phi = 2 * np.pi * rng.random(n)
  axis = direction / np.linalg.norm(direction)
  e1 = np.cross(axis, [0.3, 0.5, 0.8]); e1 /= np.linalg.norm(e1)
  e2 = np.cross(axis, e1)
  return (origin + t[:, None] * direction + (rho * np.cos(phi))[:, None] * e1
          + (rho * np.sin(phi))[:, None] * e2)


@pytest.mark.parametrize('t0,t1,radius', [(1.0, 1.5, 0.05), (0.2, 3.0, 0.2), (4.0, 4.01, 0.01)])
def test_frustum_gaussian_moments_match_monte_carlo(t0, t1, radius):
  rng = np.random.default_rng(0)
  origin = np.array([0.3, -0.2, 1.0])
  direction = np.array([0.4, -0.3, -1.0])  # Unnormalised, as our rays are.
  points = _sample_cone_section(rng, origin, direction, radius, t0, t1, 400_000)
  means, covs, _, _ = render.cast_rays(np.array([t0, t1], np.float32), origin.astype(np.float32),
                                 direction.astype(np.float32), np.array([radius], np.float32))
  np.testing.assert_allclose(means[0], points.mean(0), atol=3e-3 * (t1 - t0) + 1e-5)
  mc_cov = np.cov(points.T)
  scale = np.abs(mc_cov).max()
  np.testing.assert_allclose(covs[0], mc_cov, atol=2e-2 * scale)


def test_thin_section_is_stable_in_float32():
  # The textbook formulas cancel catastrophically for thin, far sections; ours must not.
  t0, t1 = np.float32(1000.0), np.float32(1000.01)
  t_mean, t_var, r_var = render.conical_frustum_moments(t0, t1)
  half_width = 0.005
  assert abs(float(t_mean) - 1000.005) < 1e-3
  assert float(t_var) > 0 and abs(float(t_var) / (half_width**2 / 3) - 1) < 0.05
  assert abs(float(r_var) / (1000.005**2 / 4) - 1) < 1e-4


def test_alpha_weights_match_numerical_transmittance():
  rng = np.random.default_rng(1)
  tdist = np.sort(rng.uniform(1, 5, 9)).astype(np.float32)
  density = rng.uniform(0, 3, 8).astype(np.float32)
  direction = np.array([0.3, 0.1, -1.0], np.float32)
  weights = np.asarray(render.compute_alpha_weights(density, tdist, direction))
  # Brute force: integrate sigma(t) T(t) |d| dt with the midpoint rule on a fine grid.
  grid = np.linspace(float(tdist[0]), float(tdist[-1]), 400_001)
  mids = (grid[1:] + grid[:-1]) / 2
  interval = np.clip(np.searchsorted(tdist, mids, side='right') - 1, 0, 7)
  sigma = density[interval]
  dt = np.diff(grid) * np.linalg.norm(direction)
  optical_at_mid = np.concatenate([[0], np.cumsum(sigma * dt)[:-1]]) + sigma * dt / 2
  expected = np.bincount(interval, sigma * np.exp(-optical_at_mid) * dt, minlength=8)
  np.testing.assert_allclose(weights, expected, atol=1e-4)


def test_opaque_ray_renders_its_surface():
  tdist = np.linspace(2, 6, 9, dtype=np.float32)
  density = np.zeros(8, np.float32)
  density[3] = 1e4
  rgbs = np.tile(np.array([0.2, 0.4, 0.6], np.float32), (8, 1))
  weights = render.compute_alpha_weights(density, tdist, np.array([0, 0, -1.0], np.float32))
  out = render.volumetric_rendering(rgbs, weights, tdist, np.ones(3, np.float32))
  np.testing.assert_allclose(out['acc'], 1.0, atol=1e-6)
  np.testing.assert_allclose(out['rgb'], [0.2, 0.4, 0.6], atol=1e-5)
  np.testing.assert_allclose(out['depth'], (tdist[3] + tdist[4]) / 2, atol=1e-4)


def test_empty_ray_renders_the_background_at_the_far_plane():
  tdist = np.linspace(2, 6, 9, dtype=np.float32)
  weights = render.compute_alpha_weights(np.zeros(8, np.float32), tdist,
                                         np.array([0, 0, -1.0], np.float32))
  out = render.volumetric_rendering(np.zeros((8, 3), np.float32), weights, tdist,
                                    np.array([1.0, 0.5, 0.0], np.float32))
  np.testing.assert_allclose(out['rgb'], [1.0, 0.5, 0.0])
  np.testing.assert_allclose(out['depth'], 6.0)


def test_occupancy_weights_match_the_sequential_definition():
  """w_i = alpha_i prod_{j<i} (1 - alpha_j), alpha_i = max(0, 1 - u_i / u_{i-1}), u_{-1} = 1,
  computed by a plain loop, for a free share u that falls, rises and falls again."""
  u = np.float32([0.95, 0.9, 0.6, 0.5, 0.7, 0.2, 0.2, 1e-6])
  weights = np.asarray(render.compute_occupancy_weights(np.log(u)))
  expected, transmittance, previous = [], 1.0, 1.0
  for free in u.astype(np.float64):
    alpha = max(0.0, 1 - free / previous)
    expected.append(transmittance * alpha)
    transmittance *= 1 - alpha
    previous = free
  np.testing.assert_allclose(weights, expected, atol=1e-6)
  assert np.all(weights >= 0) and weights.sum() <= 1 + 1e-6


@pytest.mark.parametrize('samples_inside', [2, 40])
def test_a_blurred_occluder_in_occupancy_passes_the_share_it_does_not_cover(samples_inside):
  """An opaque slab that covers a share c of a pixel's footprint, in front of an opaque wall:
  the rays that Monte Carlo averages hit the slab with probability c and the wall otherwise, so
  the pixel is c * slab + (1 - c) * wall. The slab's blurred occupancy is c at every sample
  inside it; rendered as occupancy it gives that pixel for any number of samples inside the slab,
  where the slab's blurred density (c times its sharp density) turns it opaque."""
  c = 0.3
  slab, wall = np.float32([0.9, 0.1, 0.1]), np.float32([0.1, 0.2, 0.8])
  inside, before = samples_inside, 5
  occupancy = np.concatenate([np.zeros(before), np.full(inside, c), np.zeros(5),
                              np.ones(3)]).astype(np.float32)
  rgbs = np.concatenate([np.zeros((before, 3)), np.tile(slab, (inside, 1)), np.zeros((5, 3)),
                         np.tile(wall, (3, 1))]).astype(np.float32)
  tdist = np.concatenate([np.linspace(1, 2, before + 1)[:-1], np.linspace(2, 2.5, inside + 1)[:-1],
                          np.linspace(2.5, 3, 6)[:-1], np.linspace(3, 3.3, 4)]).astype(np.float32)
  weights = render.compute_occupancy_weights(np.log1p(-np.minimum(occupancy, 1 - 1e-7)))
  out = render.volumetric_rendering(rgbs, weights, tdist, np.zeros(3, np.float32))
  np.testing.assert_allclose(out['rgb'], c * slab + (1 - c) * wall, atol=1e-5)
  np.testing.assert_allclose(out['acc'], 1.0, atol=1e-5)
  sharp_density = 1e3  # Opaque over any of the slab's sections.
  blurred_density = np.where(rgbs[:, 0] == slab[0], c * sharp_density, occupancy * 1e4)
  density_weights = render.compute_alpha_weights(blurred_density.astype(np.float32), tdist,
                                                 np.float32([0, 0, -1]))
  density_out = render.volumetric_rendering(rgbs, density_weights, tdist, np.zeros(3, np.float32))
  assert np.abs(density_out['rgb'] - slab).max() < 1e-3  # The slab hides the wall.
