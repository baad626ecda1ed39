"""Step functions along rays: ray warps, histogram resampling, and the proposal and distortion
losses of Mip-NeRF 360. Pure functions of arrays.

Notation: a step function is endpoints `t` [..., N+1] (sorted) with weights `w` [..., N] (mass per
interval, not density) or logits `w_logits` (unnormalised log-weights). `s` is the normalised
distance in [0, 1] that proposal sampling works in; `t` is depth.
"""

from typing import Callable

import jax
import jax.numpy as jnp

_EPS = jnp.finfo(jnp.float32).eps


def construct_ray_warps(
    warp: str, t_near: jax.Array, t_far: jax.Array
) -> tuple[Callable[[jax.Array], jax.Array], Callable[[jax.Array], jax.Array]]:
  """The maps between depth t in [near, far] and normalised distance s in [0, 1].

  Args:
    warp: 'linear' (bounded scenes: s uniform in depth) or 'reciprocal' (unbounded scenes:
      s uniform in disparity 1/t, so far-away content gets few samples).
    t_near, t_far: [..., 1] per-ray bounds, broadcast against t and s.

  Returns:
    (t_to_s, s_to_t).
  """
  if warp == 'linear':
    fn, fn_inv = (lambda x: x), (lambda x: x)
  elif warp == 'reciprocal':
    fn = lambda x: 1 / jnp.maximum(_EPS, x)
    fn_inv = fn
  else:
    raise ValueError(f'unknown ray warp {warp!r}; expected "linear" or "reciprocal"')
  s_near, s_far = fn(t_near), fn(t_far)
  t_to_s = lambda t: (fn(t) - s_near) / (s_far - s_near)
  s_to_t = lambda s: fn_inv(s * s_far + (1 - s) * s_near)
  return t_to_s, s_to_t


def integrate_weights(w: jax.Array) -> jax.Array:
  """The CDF [..., N+1] of weights [..., N] that sum to 1: starts at 0 and ends at exactly 1."""
  cw = jnp.minimum(1, jnp.cumsum(w[..., :-1], axis=-1))
  zeros, ones = jnp.zeros_like(w[..., :1]), jnp.ones_like(w[..., :1])
  return jnp.concatenate([zeros, cw, ones], axis=-1)


def invert_cdf(u: jax.Array, t: jax.Array, w_logits: jax.Array) -> jax.Array:
  """Inverse-transform sampling of the piecewise-constant density (t, softmax(w_logits)).

  Args:
    u: [..., M] values in [0, 1).
    t: [..., N+1]; w_logits: [..., N].

  Returns:
    [..., M] samples, linear within each interval.
  """
  # A row whose logits are all -inf (an empty proposal) is sampled uniformly over its range. Its
  # softmax would be NaN, and so would its gradient even where the `where` below discards it:
  # give the softmax zeros there instead.
  empty = jnp.all(w_logits == -jnp.inf, axis=-1, keepdims=True)
  w = jax.nn.softmax(jnp.where(empty, 0.0, w_logits), axis=-1)
  uniform = (t[..., 1:] - t[..., :-1]) / jnp.maximum(_EPS, t[..., -1:] - t[..., :1])
  w = jnp.where(jnp.all(jnp.isfinite(w), axis=-1, keepdims=True) & ~empty, w, uniform)
  return _interp_rows(u, integrate_weights(w), t)


def _interp_rows(x: jax.Array, xp: jax.Array, fp: jax.Array) -> jax.Array:
  """jnp.interp applied independently to every leading row of (x, xp, fp)."""
  lead = x.shape[:-1]
  interp = jax.vmap(jnp.interp)(
      x.reshape(-1, x.shape[-1]), xp.reshape(-1, xp.shape[-1]), fp.reshape(-1, fp.shape[-1]))
  return interp.reshape(lead + (x.shape[-1],))


def sample(
    rng: jax.Array | None, t: jax.Array, w_logits: jax.Array, num_samples: int,
    single_jitter: bool = False) -> jax.Array:
  """Stratified samples from a step function.

  Args:
    rng: a PRNG key for jittered strata, or None for the deterministic stratum centres (rendering).
    t: [..., N+1]; w_logits: [..., N].
    num_samples: M.
    single_jitter: one jitter per ray instead of one per stratum.

  Returns:
    [..., M] sorted samples.
  """
  if rng is None:
    u = (jnp.arange(num_samples) + 0.5) / num_samples
    u = jnp.broadcast_to(u, t.shape[:-1] + (num_samples,))
  else:
    max_jitter = (1 - _EPS) / num_samples
    jitter_shape = t.shape[:-1] + ((1,) if single_jitter else (num_samples,))
    u = (jnp.arange(num_samples) / num_samples
         + jax.random.uniform(rng, jitter_shape, maxval=max_jitter))
  return invert_cdf(u, t, w_logits)


def sample_intervals(
    rng: jax.Array | None, t: jax.Array, w_logits: jax.Array, num_samples: int,
    single_jitter: bool = False, domain: tuple[float, float] = (0.0, 1.0)) -> jax.Array:
  """Interval endpoints [..., M+1] whose M intervals are centred on `sample`d points.

  Endpoints are the midpoints between consecutive samples, the outer two reflected about the
  first and last sample and clipped to `domain`.
  """
  centres = sample(rng, t, w_logits, num_samples, single_jitter)
  mids = (centres[..., 1:] + centres[..., :-1]) / 2
  first = 2 * centres[..., :1] - mids[..., :1]
  last = 2 * centres[..., -1:] - mids[..., -1:]
  endpoints = jnp.concatenate([first, mids, last], axis=-1)
  return jnp.clip(endpoints, *domain)


def _searchsorted(a: jax.Array, v: jax.Array) -> tuple[jax.Array, jax.Array]:
  """For each v, the indices of the endpoints of a that bracket it.

  Returns (idx_lo, idx_hi) [..., M]: idx_lo is the last index with a[idx_lo] <= v (0 if none),
  idx_hi the first with a[idx_hi] > v (len(a)-1 if none). Brute-force comparison, which beats a
  binary search at the few dozen endpoints a ray has.
  """
  below = v[..., :, None] >= a[..., None, :]
  n = a.shape[-1]
  idx = jnp.arange(n)
  idx_lo = jnp.max(jnp.where(below, idx, 0), axis=-1)
  idx_hi = jnp.min(jnp.where(below, n - 1, idx), axis=-1)
  return idx_lo, idx_hi


def inner_outer(t0: jax.Array, t1: jax.Array, w1: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Bounds, per interval of t0, of the mass of the step function (t1, w1) inside it.

  Args:
    t0: [..., N+1] query endpoints; t1: [..., K+1]; w1: [..., K].

  Returns:
    (inner, outer) [..., N]: the mass of the intervals of t1 that lie wholly inside each interval
    of t0, and of those that overlap it at all.
  """
  cw1 = jnp.concatenate([jnp.zeros_like(w1[..., :1]), jnp.cumsum(w1, axis=-1)], axis=-1)
  idx_lo, idx_hi = _searchsorted(t1, t0)
  cw1_lo = jnp.take_along_axis(cw1, idx_lo, axis=-1)
  cw1_hi = jnp.take_along_axis(cw1, idx_hi, axis=-1)
  outer = cw1_hi[..., 1:] - cw1_lo[..., :-1]
  inner = jnp.where(idx_hi[..., :-1] <= idx_lo[..., 1:], cw1_lo[..., 1:] - cw1_hi[..., :-1], 0)
  return inner, outer


def lossfun_outer(t: jax.Array, w: jax.Array, t_env: jax.Array, w_env: jax.Array) -> jax.Array:
  """Mip-NeRF 360's interlevel loss: penalises proposal weights (t_env, w_env) that fail to bound
  the NeRF's weights (t, w) from above. Returns [...] per ray."""
  _, w_outer = inner_outer(t, t_env, w_env)
  return jnp.sum(jnp.maximum(0, w - w_outer)**2 / (w + _EPS), axis=-1)


def lossfun_distortion(t: jax.Array, w: jax.Array) -> jax.Array:
  """Mip-NeRF 360's distortion loss in closed form, [...] per ray:

  `sum_ij w_i w_j |m_i - m_j| + (1/3) sum_i w_i^2 (t_{i+1} - t_i)`, m the interval midpoints:
  the integral of |x - y| w(x) w(y) for the step function w with density w_i / (t_{i+1} - t_i).
  """
  mids = (t[..., 1:] + t[..., :-1]) / 2
  pairwise = jnp.abs(mids[..., :, None] - mids[..., None, :])
  loss_inter = jnp.sum(w[..., :, None] * w[..., None, :] * pairwise, axis=(-2, -1))
  loss_intra = jnp.sum(w**2 * (t[..., 1:] - t[..., :-1]), axis=-1) / 3
  return loss_inter + loss_intra


def anneal_exponent(train_frac: jax.Array | float, slope: float) -> jax.Array:
  """Mip-NeRF 360's annealing exponent a in [0, 1] for proposal weights (w -> w^a).

  It rises from 0 to 1 as `train_frac` goes 0 -> 1 (Schlick's bias curve with this slope), so
  early resampling explores the whole ray before it commits to the proposal's peaks.
  """
  x = jnp.clip(train_frac, 0, 1)
  return (slope * x) / ((slope - 1) * x + 1)
