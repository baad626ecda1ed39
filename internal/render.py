"""Ray sections as Gaussians, and volume rendering (pure functions of arrays).

Notation (DESIGN.md section 1): a ray is `o + t d` with `d` unnormalised so that t is depth along
the optical axis; `tdist` [..., S+1] are the section endpoints along the ray; a section
[t0, t1] of the pixel's cone (radius `r` at t = 1) is the Gaussian (mu, Sigma) in world space, with
mean depth `t_mean`, variance `t_var` along the ray and `r_var` perpendicular to it. Weights `w`
[..., S] are the volume-rendering weights of the sections; colours are linear radiance.
"""

import jax
import jax.numpy as jnp

_EPS = jnp.finfo(jnp.float32).eps


def conical_frustum_moments(
    t0: jax.Array, t1: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Mean depth, depth variance and (unit-radius) perpendicular variance of a cone section.

  Mip-NeRF's stable parametrisation in the section's midpoint `t_mu` and half-width `t_delta`,
  which avoids the catastrophic cancellation of the textbook formulas for thin sections.

  Args:
    t0, t1: [...] section endpoints along the ray, 0 <= t0 <= t1.

  Returns:
    t_mean, t_var, r_var: [...]; multiply r_var by the cone's radius at t = 1, squared.
  """
  t_mu = (t0 + t1) / 2
  t_delta = (t1 - t0) / 2
  denom = jnp.maximum(_EPS, 3 * t_mu**2 + t_delta**2)
  t_mean = t_mu + (2 * t_mu * t_delta**2) / denom
  t_var = t_delta**2 / 3 - (4 / 15) * t_delta**4 * (12 * t_mu**2 - t_delta**2) / denom**2
  r_var = t_mu**2 / 4 + (5 / 12) * t_delta**2 - (4 / 15) * t_delta**4 / denom
  return t_mean, t_var, r_var


def lift_gaussian(
    d: jax.Array, t_mean: jax.Array, t_var: jax.Array, r_var: jax.Array
) -> tuple[jax.Array, jax.Array]:
  """Lifts per-section moments along a ray into world-space Gaussians relative to the origin.

  Args:
    d: [..., 3] ray directions (unnormalised).
    t_mean, t_var, r_var: [..., S] moments, r_var already scaled by the radius squared.

  Returns:
    mean [..., S, 3] (add the ray origin), cov [..., S, 3, 3]:
    `t_var d d^T + r_var (I - d d^T / |d|^2)`.
  """
  mean = d[..., None, :] * t_mean[..., None]
  d_outer = d[..., :, None] * d[..., None, :]
  d_mag_sq = jnp.maximum(_EPS, jnp.sum(d**2, axis=-1))[..., None, None]
  perp_outer = jnp.eye(3) - d_outer / d_mag_sq
  cov = (t_var[..., None, None] * d_outer[..., None, :, :]
         + r_var[..., None, None] * perp_outer[..., None, :, :])
  return mean, cov


def cast_rays(
    tdist: jax.Array, origins: jax.Array, directions: jax.Array, radii: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
  """World-space Gaussians of the sections of each ray's cone.

  Args:
    tdist: [..., S+1] section endpoints (depths).
    origins, directions: [..., 3].
    radii: [..., 1] cone radius at t = 1.

  Returns:
    means [..., S, 3], covs [..., S, 3, 3] in world space, and the sections' mean depths t_mean
    and depth variances t_var [..., S] (which filters' covariances depend on).
  """
  t_mean, t_var, r_var = conical_frustum_moments(tdist[..., :-1], tdist[..., 1:])
  means, covs = lift_gaussian(directions, t_mean, t_var, r_var * radii**2)
  return means + origins[..., None, :], covs, t_mean, t_var


def compute_alpha_weights(
    density: jax.Array, tdist: jax.Array, directions: jax.Array) -> jax.Array:
  """Volume-rendering weights w_i = alpha_i prod_{j<i} (1 - alpha_j).

  Args:
    density: [..., S] non-negative densities (per unit world length).
    tdist: [..., S+1] section endpoints.
    directions: [..., 3]; |d| converts depth intervals into world lengths.

  Returns:
    weights [..., S], summing to at most 1 along the ray.
  """
  delta = (tdist[..., 1:] - tdist[..., :-1]) * jnp.linalg.norm(directions[..., None, :], axis=-1)
  density_delta = density * delta
  alpha = 1 - jnp.exp(-density_delta)
  # Transmittance from the exclusive cumulative sum, which is stable for large densities.
  optical_depth_before = jnp.concatenate(
      [jnp.zeros_like(density_delta[..., :1]), jnp.cumsum(density_delta[..., :-1], axis=-1)],
      axis=-1)
  return alpha * jnp.exp(-optical_depth_before)


def compute_occupancy_weights(log_free: jax.Array) -> jax.Array:
  """Volume-rendering weights of an occupancy field, w_i = alpha_i prod_{j<i} (1 - alpha_j),
  with alpha_i = max(0, 1 - u_i / u_{i-1}), u_i = 1 - o_i the free share at sample i (NeuS's
  discrete opacity, with the occupancy in place of its sigmoid of a signed distance; u = 1 before
  the first sample).

  Where u falls monotonically the product telescopes: the transmittance past samples i..j is
  u_j / u_{i-1}, whatever the spacing or number of the samples between. A blurred occluder whose
  occupancy is the share of the footprint it covers therefore lets through exactly the rest, as
  the rays that Monte Carlo averages do, where a blurred density, integrated along the ray
  through the occluder's thickness, turns nearly opaque.

  Args:
    log_free: [..., S] log(1 - o_i) <= 0 at the sections (in order along the ray).

  Returns:
    weights [..., S], summing to at most 1 along the ray.
  """
  previous = jnp.concatenate([jnp.zeros_like(log_free[..., :1]), log_free[..., :-1]], axis=-1)
  log_pass = jnp.minimum(log_free - previous, 0.0)  # log(1 - alpha_i).
  log_transmittance = jnp.concatenate(
      [jnp.zeros_like(log_pass[..., :1]), jnp.cumsum(log_pass[..., :-1], axis=-1)], axis=-1)
  return -jnp.expm1(log_pass) * jnp.exp(log_transmittance)


def volumetric_rendering(
    rgbs: jax.Array, weights: jax.Array, tdist: jax.Array, bg_rgb: jax.Array
) -> dict[str, jax.Array]:
  """Composites per-section colours into a pixel.

  Args:
    rgbs: [..., S, 3] linear radiance of each section.
    weights: [..., S].
    tdist: [..., S+1].
    bg_rgb: [3] or [..., 3] linear background radiance behind the far plane.

  Returns:
    {'rgb': [..., 3], 'acc': [...] opacity, 'depth': [...] expected depth of the visible surface
     (weights renormalised; the far plane where the ray is empty)}.
  """
  acc = jnp.sum(weights, axis=-1)
  rgb = jnp.sum(weights[..., None] * rgbs, axis=-2) + (1 - acc[..., None]) * bg_rgb
  t_mids = (tdist[..., 1:] + tdist[..., :-1]) / 2
  depth = jnp.sum(weights * t_mids, axis=-1) + (1 - acc) * tdist[..., -1]
  return {'rgb': rgb, 'acc': acc, 'depth': depth}
