"""The thin-lens (depth of field) filter: its rays, its covariance and its encoding. Pure math.

Notation (DESIGN.md sections 1 and 3):
  - A chief ray is `o + t d`: `o` [..., 3] the camera centre, `d` [..., 3] unnormalised with
    camera-frame z-component -1, so the ray parameter t is depth along the optical axis (world
    units). Frames are OpenGL (camera x right, y up, looking down -z).
  - F > 0 (`focus`, [..., 1]): depth of the in-focus plane along the optical axis, world units.
  - A >= 0 (`aperture`, [..., 1]): the lens's size, world units.
  - e_x, e_y (`lens_x`, `lens_y`, [..., 3]): the camera's x and y axes in world coordinates
    (columns 0 and 1 of the camera-to-world rotation); they span the lens plane. Assumed
    orthonormal.
  - The lens point is `a = A (u1 e_x + u2 e_y)` [..., 3], world space, relative to `o`:
      'gaussian' aperture: u ~ N(0, I2), per-axis second moment s2 = A^2;
      'disk' aperture: `a` uniform in the disk of radius A, s2 = A^2 / 4.
    `s2` [..., 1] is the per-axis second moment E[(a . e_x)^2] = E[(a . e_y)^2].
  - The perturbed ray through the lens point `o + a` and the chief ray's in-focus point `o + F d`
    is `(o + a) + t (d - a/F)`; its camera-frame z-component is still -1, so t stays depth. Its
    point at depth t is `o + t d + (1 - t/F) a`: the beam is the chief ray's point plus the lens
    point scaled by (1 - t/F), which vanishes on the in-focus plane.
  - A ray section is summarised by its mean depth `t_mean` and depth variance `t_var` ([..., S],
    `render.conical_frustum_moments`). Because E[a] = 0 and a is independent of t, the lens adds
    `s2 E[(1 - t/F)^2] (e_x e_x^T + e_y e_y^T)` to the section's frustum covariance, with
    `E[(1 - t/F)^2] = ((t_mean - F)^2 + t_var) / F^2` (the "defocus scale").

Focus depths below `MIN_FOCUS` are treated as `MIN_FOCUS` everywhere in this module, which keeps
every output and gradient finite for F -> 0. Everything is jax.numpy and broadcasts over leading
dimensions.
"""

import jax
import jax.numpy as jnp

APERTURE_SHAPES = ('gaussian', 'disk')

# The lens point's per-axis root-mean-square extent, in units of the aperture A.
_RMS_PER_APERTURE = {'gaussian': 1.0, 'disk': 0.5}

# Smallest focus depth (world units) the module distinguishes. At 1e-6 the defocus scale of a
# sample at depth 1e4 is ~1e20 and its gradient ~1e26: large but finite in float32.
MIN_FOCUS = 1e-6

_EPS = jnp.finfo(jnp.float32).eps


def _check_shape(shape: str) -> None:
  if shape not in APERTURE_SHAPES:
    raise ValueError(f'Unknown aperture shape {shape!r}; expected one of {APERTURE_SHAPES}.')


def _safe_focus(focus: jax.Array) -> jax.Array:
  return jnp.maximum(focus, MIN_FOCUS)


def aperture_rms(aperture: jax.Array, shape: str) -> jax.Array:
  """Per-axis root-mean-square extent of the lens point, sqrt(s2): A (Gaussian) or A/2 (disk).

  Linear in A, so its gradient is finite at A = 0 (unlike sqrt(s2)).

  Args:
    aperture: [..., 1] (or any shape) A >= 0, world units.
    shape: one of APERTURE_SHAPES.

  Returns:
    Same shape as `aperture`, world units.

  Raises:
    ValueError: for an unknown shape.
  """
  _check_shape(shape)
  return _RMS_PER_APERTURE[shape] * jnp.asarray(aperture)


def aperture_second_moment(aperture: jax.Array, shape: str) -> jax.Array:
  """Per-axis second moment s2 of the lens point: A^2 (Gaussian) or A^2 / 4 (disk).

  Args:
    aperture: [..., 1] (or any shape) A >= 0, world units.
    shape: one of APERTURE_SHAPES.

  Returns:
    s2, same shape as `aperture`, world units squared.

  Raises:
    ValueError: for an unknown shape.
  """
  return aperture_rms(aperture, shape)**2


def defocus_scale(t_mean: jax.Array, t_var: jax.Array, focus: jax.Array) -> jax.Array:
  """E[(1 - t/F)^2] over a section: ((t_mean - F)^2 + t_var) / F^2.

  Written as ((F - t_mean)/F)^2 + t_var (1/F)^2: the first term is exactly zero at t_mean = F
  (even where XLA turns the division into a multiplication by 1/F) and accurate near it, and
  nothing is squared before it is divided by F. F is clamped below at MIN_FOCUS; F = inf (focus
  at infinity) gives 1 + 0, with zero gradients.

  Args:
    t_mean, t_var: [..., S] mean depth and depth variance of each section.
    focus: [..., 1] F, world units; inf allowed.

  Returns:
    [..., S], dimensionless, >= 0; zero at t_mean = F with t_var = 0.
  """
  focus = _safe_focus(focus)
  # (F - t)/F is inf - inf at F = inf: take its limit 1 there, keeping both branches NaN-free.
  finite = jnp.isfinite(focus)
  finite_focus = jnp.where(finite, focus, 1.0)
  one_minus_t_over_f = jnp.where(finite, (finite_focus - t_mean) / finite_focus, 1.0)
  # t_var (1/F)^2 rather than t_var / F^2, whose gradient is 0 * inf = NaN at F = inf.
  return one_minus_t_over_f**2 + t_var * (1 / focus)**2


def lens_plane_projector(lens_x: jax.Array, lens_y: jax.Array) -> jax.Array:
  """e_x e_x^T + e_y e_y^T [..., 3, 3]: the orthogonal projector onto the lens plane."""
  return (lens_x[..., :, None] * lens_x[..., None, :]
          + lens_y[..., :, None] * lens_y[..., None, :])


def lens_covariance(
    t_mean: jax.Array, t_var: jax.Array, focus: jax.Array, s2: jax.Array,
    lens_x: jax.Array, lens_y: jax.Array) -> jax.Array:
  """World-space covariance the lens adds to each section's Gaussian.

  `s2 * defocus_scale(t_mean, t_var, F) * (e_x e_x^T + e_y e_y^T)`. The model adds it to the
  frustum covariance of `render.cast_rays` before contraction and IPE.

  Args:
    t_mean, t_var: [..., S] section moments along the chief ray (depths, world units).
    focus: [..., 1] F, world units.
    s2: [..., 1] per-axis second moment of the lens point (`aperture_second_moment`).
    lens_x, lens_y: [..., 3] the camera's x and y axes in world coordinates.

  Returns:
    [..., S, 3, 3] symmetric positive semi-definite, world units squared.
  """
  scale = s2 * defocus_scale(t_mean, t_var, focus)
  return scale[..., None, None] * lens_plane_projector(lens_x, lens_y)[..., None, :, :]


def lens_axes(camtoworld: jax.Array) -> tuple[jax.Array, jax.Array]:
  """The lens-plane axes (e_x, e_y), each [..., 3], of OpenGL camera-to-world poses [..., 3, 4]."""
  return camtoworld[..., :3, 0], camtoworld[..., :3, 1]


def sample_lens_offsets(
    rng: jax.Array, aperture: jax.Array, shape: str, lens_x: jax.Array,
    lens_y: jax.Array) -> jax.Array:
  """Draws one lens point per ray, in world space relative to the ray origin.

  Gaussian: a = A (u1 e_x + u2 e_y), u ~ N(0, I2). Disk: a uniform in the disk of radius A, by
  sqrt-radius sampling (rho = A sqrt(U), angle 2 pi V, U, V ~ U[0, 1)).

  Args:
    rng: a jax.random key.
    aperture: [..., 1] A >= 0, world units.
    shape: one of APERTURE_SHAPES (static).
    lens_x, lens_y: [..., 3] the camera's x and y axes in world coordinates.

  Returns:
    a: [..., 3] (the broadcast leading shape of the inputs), world units.

  Raises:
    ValueError: for an unknown shape.
  """
  _check_shape(shape)
  batch = jnp.broadcast_shapes(aperture.shape[:-1], lens_x.shape[:-1], lens_y.shape[:-1])
  dtype = jnp.result_type(aperture, lens_x, lens_y, jnp.float32)
  if shape == 'gaussian':
    u = jax.random.normal(rng, batch + (2,), dtype)
  else:
    key_radius, key_angle = jax.random.split(rng)
    radius = jnp.sqrt(jax.random.uniform(key_radius, batch + (1,), dtype))
    angle = 2 * jnp.pi * jax.random.uniform(key_angle, batch + (1,), dtype)
    u = radius * jnp.concatenate([jnp.cos(angle), jnp.sin(angle)], axis=-1)
  return aperture * (u[..., 0:1] * lens_x + u[..., 1:2] * lens_y)


def rays_through_lens(
    origins: jax.Array, directions: jax.Array, offsets: jax.Array, focus: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The perturbed rays through the lens points and the chief rays' in-focus points o + F d.

  Args:
    origins: [..., 3] chief-ray origins o (camera centres), world space.
    directions: [..., 3] chief-ray directions d (camera-frame z = -1), world space.
    offsets: [..., 3] lens points a (in the lens plane), world space relative to o.
    focus: [..., 1] F, world units.

  Returns:
    origins o + a, directions d - a/F (camera-frame z still -1, so t is still depth), and unit
    viewdirs, each [..., 3].
  """
  new_origins = origins + offsets
  new_directions = directions - offsets / _safe_focus(focus)
  norm = jnp.sqrt(jnp.maximum(_EPS**2, jnp.sum(new_directions**2, axis=-1, keepdims=True)))
  return new_origins, new_directions, new_directions / norm


# encode_lens's default angular aperture range (radians), mapped to [-1, 1].
LENS_MIN_ANGLE, LENS_MAX_ANGLE = 1e-4, 0.1


def encode_lens(
    focus: jax.Array, aperture: jax.Array, near: float, far: float, shape: str = 'gaussian',
    min_angle: float = LENS_MIN_ANGLE, max_angle: float = LENS_MAX_ANGLE) -> jax.Array:
  """MLP conditioning features for (F, A), each of roughly unit range inside the scene.

  Feature 0, normalised inverse focus depth. Defocus at depth t is proportional to
  |1/t - 1/F| (the circle of confusion), so 1/F is the coordinate in which blur changes
  uniformly. `s = (2/F - 1/near - 1/far) / (1/near - 1/far)` maps F = far to -1 and F = near to
  +1 (F = inf to slightly below -1); outside [-1, 1] it is compressed logarithmically,
  `sign(s) (1 + log|s|)` (continuous with a continuous slope), so that focus depths far in front
  of the near plane stay of order ten instead of 1/F. Decreasing in F for A > 0. It is then
  multiplied by (feature 1 + 1)/2 in [0, 1]: blur depends on F only in proportion to A, so a
  pinhole (A = 0) has no focus, and every pinhole ray gets the same features (0, -1).

  Feature 1, log-aperture. The aperture is made dimensionless and scale-invariant as the angle
  `alpha = sqrt(s2) (1/near - 1/far)` (radians): the angular radius of the largest defocus blur
  the scene can show, between a focus at one end of [near, far] and content at the other (the
  lens point's rms extent sqrt(s2) is A or A/2 for the disk, as DESIGN.md section 3 asks).
  Its feature `2 log(1 + alpha/min_angle) / log(1 + max_angle/min_angle) - 1`, i.e.
  log(alpha + min_angle) shifted and scaled, is exactly -1 for A = 0 (a pinhole), about +1 at
  alpha = max_angle, finite with a finite gradient at A = 0, and increasing in A. Defaults:
  min_angle 1e-4 rad (a tenth of a pixel of a ~1000-pixel-wide, 50-degree image; blur below it is
  invisible), max_angle 0.1 rad (blur of a large fraction of the image).

  Args:
    focus: [..., 1] F > 0, world units; F < MIN_FOCUS is treated as MIN_FOCUS; inf is allowed.
    aperture: [..., 1] A >= 0, world units.
    near, far: the scene's depth range, 0 < near < far (far may be inf).
    shape: the aperture shape, one of APERTURE_SHAPES.
    min_angle, max_angle: the angular aperture range mapped to [-1, 1], 0 < min < max.

  Returns:
    [..., 2] features (inverse focus, log-aperture).

  Raises:
    ValueError: for an unknown shape or bad near/far/angles.
  """
  if not 0 < near < far:
    raise ValueError(f'encode_lens needs 0 < near < far, got near={near}, far={far}.')
  if not 0 < min_angle < max_angle:
    raise ValueError(f'encode_lens needs 0 < min_angle < max_angle, got {min_angle}, {max_angle}.')
  disparity_range = 1 / near - 1 / far
  s = (2 / _safe_focus(focus) - 1 / near - 1 / far) / disparity_range
  # clip(s) + sign(s) log(max(|s|, 1)): s inside [-1, 1], +-(1 + log|s|) outside; no NaN branch.
  focus_feature = jnp.clip(s, -1, 1) + jnp.sign(s) * jnp.log(jnp.maximum(jnp.abs(s), 1))
  alpha = aperture_rms(aperture, shape) * disparity_range
  aperture_feature = 2 * jnp.log1p(alpha / min_angle) / jnp.log1p(max_angle / min_angle) - 1
  # Blur depends on F only in proportion to A: a pinhole's focus is meaningless, so the focus
  # feature fades with the aperture and every pinhole ray gets the same features (0, -1).
  focus_feature = focus_feature * jnp.clip((aperture_feature + 1) / 2, 0, 1)
  focus_feature, aperture_feature = jnp.broadcast_arrays(focus_feature, aperture_feature)
  return jnp.concatenate([focus_feature, aperture_feature], axis=-1)
