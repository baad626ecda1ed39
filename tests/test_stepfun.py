"""Tests of internal/stepfun.py against brute force."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal import stepfun


def _random_step(rng, n, lo=0.0, hi=1.0):
  t = np.sort(rng.uniform(lo, hi, n + 1))
  w = rng.random(n)
  return t.astype(np.float32), (w / w.sum()).astype(np.float32)


def test_samples_follow_the_histogram():
  rng = np.random.default_rng(0)
  t, w = _random_step(rng, 6)
  key = jax.random.PRNGKey(0)
  samples = stepfun.sample(key, jnp.tile(t, (2000, 1)), jnp.log(jnp.tile(w, (2000, 1))), 64)
  counts = np.histogram(np.asarray(samples).ravel(), bins=t)[0]
  np.testing.assert_allclose(counts / counts.sum(), w, atol=5e-3)


def test_deterministic_samples_are_stratum_centres_of_the_cdf():
  t = np.array([0.0, 1.0], np.float32)
  samples = stepfun.sample(None, t, np.zeros(1, np.float32), 4)
  np.testing.assert_allclose(samples, [0.125, 0.375, 0.625, 0.875], rtol=1e-6)


def test_an_empty_histogram_is_sampled_uniformly_not_as_nan():
  t = np.array([0.0, 0.5, 1.0], np.float32)
  logits = np.full(2, -np.inf, np.float32)  # All weights exactly zero: softmax alone gives nan.
  samples = stepfun.sample(None, t, logits, 4)
  np.testing.assert_allclose(samples, [0.125, 0.375, 0.625, 0.875], rtol=1e-6)


def test_an_empty_histogram_has_finite_gradients():
  # Regression (found by tests/test_stress.py): the discarded softmax of an all -inf row used to
  # make the gradient w.r.t. the logits NaN.
  t = np.array([0.0, 0.5, 1.0], np.float32)
  logits = np.full(2, -np.inf, np.float32)
  grad_t, grad_logits = jax.grad(lambda t, l: jnp.sum(stepfun.sample(None, t, l, 4)),
                                 argnums=(0, 1))(t, logits)
  assert np.all(np.isfinite(grad_t)) and np.all(np.isfinite(grad_logits)), (grad_t, grad_logits)
  np.testing.assert_array_equal(grad_logits, 0.0)  # Uniform sampling ignores the logits.


def test_sample_intervals_are_sorted_and_inside_the_domain():
  rng = np.random.default_rng(1)
  t, w = _random_step(rng, 10)
  ends = stepfun.sample_intervals(jax.random.PRNGKey(3), jnp.tile(t, (50, 1)),
                                  jnp.log(jnp.tile(w, (50, 1))), 16)
  ends = np.asarray(ends)
  assert ends.shape == (50, 17)
  assert np.all(np.diff(ends, axis=-1) >= 0)
  assert ends.min() >= 0 and ends.max() <= 1


def _brute_inner_outer(t0, t1, w1):
  inner, outer = [], []
  for a, b in zip(t0[:-1], t0[1:]):
    overlaps = (t1[1:] > a) & (t1[:-1] < b)
    inside = (t1[:-1] >= a) & (t1[1:] <= b)
    outer.append(w1[overlaps].sum())
    inner.append(w1[inside].sum())
  return np.array(inner), np.array(outer)


@pytest.mark.parametrize('seed', range(5))
def test_inner_outer_match_brute_force(seed):
  rng = np.random.default_rng(seed)
  t0, _ = _random_step(rng, 7, -0.1, 1.1)
  t1, w1 = _random_step(rng, 13)
  inner, outer = stepfun.inner_outer(t0, t1, w1)
  expected_inner, expected_outer = _brute_inner_outer(t0, t1, w1)
  np.testing.assert_allclose(inner, expected_inner, atol=1e-6)
  np.testing.assert_allclose(outer, expected_outer, atol=1e-6)


def test_interlevel_loss_is_zero_for_a_bounding_proposal_and_positive_otherwise():
  rng = np.random.default_rng(2)
  t, w = _random_step(rng, 8)
  assert float(stepfun.lossfun_outer(t, w, t, w)) < 1e-7
  coarse_t = np.array([0.0, 1.0], np.float32)
  assert float(stepfun.lossfun_outer(t, w, coarse_t, np.ones(1, np.float32))) < 1e-7
  shifted = np.roll(w, 3)
  assert float(stepfun.lossfun_outer(t, w, t, shifted)) > 1e-3


@pytest.mark.parametrize('seed', range(3))
def test_distortion_loss_matches_numerical_double_integral(seed):
  rng = np.random.default_rng(seed)
  t, w = _random_step(rng, 5)
  grid = np.linspace(t[0], t[-1], 4001)
  mids = (grid[1:] + grid[:-1]) / 2
  interval = np.clip(np.searchsorted(t, mids, side='right') - 1, 0, 4)
  density = w[interval] / np.diff(t)[interval]
  mass = density * np.diff(grid)
  expected = np.sum(mass[:, None] * mass[None, :] * np.abs(mids[:, None] - mids[None, :]))
  np.testing.assert_allclose(stepfun.lossfun_distortion(t, w), expected, rtol=2e-3)


def test_ray_warps_invert_each_other():
  near, far = jnp.array([[0.5]]), jnp.array([[100.0]])
  t = jnp.array([[0.5, 1.0, 7.0, 100.0]])
  for warp in ('linear', 'reciprocal'):
    t_to_s, s_to_t = stepfun.construct_ray_warps(warp, near, far)
    s = t_to_s(t)
    np.testing.assert_allclose(s[0, [0, -1]], [0, 1], atol=1e-6)
    np.testing.assert_allclose(s_to_t(s), t, rtol=1e-5)


def test_anneal_exponent_runs_from_zero_to_one():
  assert float(stepfun.anneal_exponent(0.0, 10.0)) == 0.0
  assert float(stepfun.anneal_exponent(1.0, 10.0)) == pytest.approx(1.0)
  assert 0.5 < float(stepfun.anneal_exponent(0.2, 10.0)) < 1.0
