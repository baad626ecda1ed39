"""A multi-resolution grid encoding of sample Gaussians, pre-filtered by them. Pure functions.

The grid analogue of the integrated positional encoding (DESIGN.md section 1): the features of a
sample are (an approximation of) the average of a multi-resolution grid's features over the
sample's Gaussian, so that lens and motion covariances blur the field in the directions they
spread, and levels much finer than the Gaussian fade out.

Notation:
  - `mean` [..., 3], `cov` [..., 3, 3]: a sample's Gaussian (mu, Sigma) in the grid's unit cube
    [0, 1]^3 (see `normalize_to_box`: world or contracted coordinates mapped affinely).
  - Level l has resolution n_l: n_l cells, n_l + 1 vertices per axis; its table holds T_l rows
    of F features. A vertex (i, j, k) reads row `i + (n+1) (j + (n+1) k)` when (n+1)^3 <= T_l
    (dense: no collisions; then T_l = (n+1)^3), else the spatial hash
    `(i * 1 ^ j * 2654435761 ^ k * 805459861) mod T_l` (instant-NGP's). Each level has its own
    [T_l, F] table.
  - f_l(x) [F]: trilinear interpolation of level l's vertex features at x (points outside the
    cube read the nearest boundary cell).

The encoding (`encode`) of (mu, Sigma) at level l is

    feature_l = w_l(Sigma) * mean_k f_l(mu + L u_k),

two approximations of E_{x ~ N(mu, Sigma)}[f_l(x)] combined:
  1. Multisampling: L L^T = Sigma (`cholesky_3x3`), and the u_k are K fixed offsets with mean 0
     and second moment I (`unit_offsets`): K = 6, the symmetric points +-sqrt(3) e_i (the
     unscented transform's sigma points; odd moments vanish, so the average is exact for every
     polynomial of degree <= 3), K = 12, six symmetric pairs whose coordinates on every axis are
     12 (nearly) evenly spaced values (also exact to degree 3, and a finer sampling of a long
     spread), or K = 4, a regular tetrahedron (exact to degree 2). The points
     mu + L u_k have exactly the Gaussian's mean and covariance. This captures what varies
     smoothly at the Gaussian's scale, in the directions Sigma spreads: an anisotropic Sigma (a
     lens beam, a motion streak) blurs along its long axes only. K = 1 (the mean alone) skips
     it, for K times fewer lookups, and keeps only part 2.
  2. Level attenuation (Zip-NeRF's): `w_l = erf(1 / sqrt(8 s2 n_l^2))` with `s2 = tr(Sigma)/3`,
     the Gaussian's mean per-axis variance. It is the probability that a 1-D Gaussian of variance
     s2 falls within the cell-wide interval (-1/(2 n_l), 1/(2 n_l)): ~1 for levels whose cells
     are wide compared with the Gaussian (their features are smooth at its scale, and part 1 is
     accurate), ~0.4 / (sqrt(s2) n_l) -> 0 for cells much finer than it, whose content a few
     points cannot average (hash collisions make fine levels rough at their cell scale). It is
     isotropic: the direction of a blur comes from part 1 only.
Zero covariance gives the plain trilinear lookup at mu (L = 0, w = 1; exactly for K = 1, to
float rounding of the mean of K equal values otherwise).

`attenuation='residual'` splits the Gaussian instead of applying both parts to all of it:
Sigma = (Sigma - h I) + h I with h = 1 / sum_i 1/lambda_i = det(Sigma) / e2(Sigma)
(`harmonic_variance`, in [lambda_min / 3, lambda_min], so Sigma - h I stays positive
semi-definite). The multisamples cover Sigma - h I and the level attenuation only the isotropic
residual h: E_N(mu, Sigma)[f] = E_{y ~ N(mu, Sigma - h I)} E_{z ~ N(y, h I)}[f(z)], each part
approximated as above. For a long thin Gaussian (a motion streak: rank one plus the pixel
cone's small variance) h is the small variance, so fine levels keep the detail across the streak
that the isotropic attenuation (s2 = tr/3 of the streak) erases in every direction; the
multisamples alone average along it. Its offsets (`spread_offsets`) must spread every axis: a
rank-one Sigma - h I places the points at mu + sqrt(r) d u_k0 (the Cholesky factor's first column
times the offsets' first coordinates), so K points along a streak need K distinct, evenly spread
coordinates. K = 12: the 12-point set, evenly spaced on its first and third axes by
construction. K = 6: +-sqrt(3) e_i turned by a fixed rotation (`ROTATED_OFFSETS_ROTVEC`) so that
every axis sees 6 distinct positions instead of 2 at the ends and 4 at the centre. They are only
roughly even (+-0.50, 0.79, 1.46 on the first axis, where the midpoints of 6 equal bins of the
box a constant-velocity exposure sweeps are +-0.29, 0.88, 1.46; no rotation makes all three
axes even). Points evenly spaced along the spread's principal axis average such box streaks
with 0.30-0.58 of this layout's RMS error, but a motion model trained so scored within the
retraining spread of this one (branch exp/principal-layout; docs/motion_blur.md).
Levels finer than the points' spacing would show K copies of their detail along a long streak,
so the level attenuation also covers the variance each point stands for, tr(Sigma - h I) / (K^2 - 1)
(`spacing_variance_fraction`: a box of the points' spacing, for K evenly spaced values of unit
second moment): s2 = h + tr(Sigma - h I) / (K^2 - 1).

Tested against brute force (tests/test_grid_encoding.py): the multisample average matches the
Monte Carlo Gaussian average to 0.02 for features varying over 12 cells under Gaussians up to
1.5 cells wide; the whole encoding matches it to 0.02 where sigma n_l <= 0.15; w_l matches the
Monte Carlo mass within a cell to 0.005; on a random level under Gaussians 2-4 cells wide, the
encoding's RMS is within a factor 2 of the Monte Carlo average's. The residual split: on a
level smooth over 12 cells under streaks 4 cells long, 0.1 cell wide, it matches the Monte Carlo
average to 0.02 where the isotropic one is off by more than 0.1; on random levels its RMS error
is under 0.7 of the isotropic one's (streaks 3 cells long) and, for streaks 12 cells long,
under 0.9 of the isotropic one's and of the same split's without the spacing term.

Everything broadcasts over leading dimensions; the table is the only learned input.
"""

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from internal import se3_blur

_HASH_PRIMES = (1, 2654435761, 805459861)
# Rotation vector (radians) of the residual mode's offsets: found by a numerical search (Nelder-Mead
# from 300 random starts) for the rotation whose rows' sorted |entries| are closest to
# (1, 3, 5) / sqrt(35), the spacing of 6 evenly spread symmetric values with unit second moment;
# tests/test_grid_encoding.py checks the spread it gives.
ROTATED_OFFSETS_ROTVEC = (1.484, -1.124, 0.481)
ATTENUATIONS = ('isotropic', 'residual')
# Multisample counts `unit_offsets` has offsets for.
NUM_POINTS = (1, 4, 6, 12)
# Half of the 12-point offsets (the other half is its negative): the first and third columns are
# signed permutations of (1, 3, 5, 7, 9, 11) * sqrt(3 / 143), the 12 evenly spaced symmetric
# values of unit second moment; no signed permutation of them is orthogonal to both, so the second
# column is the closest orthogonal one (each sorted |value| within 0.012 of them), found by a
# numerical search (Nelder-Mead from 400 random starts over the orthogonal complement).
# `unit_offsets` makes the moments exact; tests/test_grid_encoding.py checks the spacing.
_HALF_OFFSETS_12 = (
    (0.144841, -1.592281, 1.593255),
    (0.434524, -1.300565, -1.303572),
    (0.724207, 0.729289, 1.013890),
    (1.013890, 1.021005, -0.144841),
    (1.303572, -0.425419, -0.724207),
    (1.593255, -0.133703, 0.434524))
# Relative jitter added to the diagonal before the Cholesky factorisation, in units of the mean
# variance tr(Sigma)/3: keeps singular covariances (rank-1 streaks) factorisable, and is exactly
# zero for a zero covariance.
CHOLESKY_JITTER = 1e-6


def level_resolutions(num_levels: int, min_resolution: int, max_resolution: int
                      ) -> tuple[int, ...]:
  """Resolutions growing geometrically from min to max (both included), as instant-NGP's."""
  if num_levels == 1:
    return (int(min_resolution),)
  growth = (max_resolution / min_resolution) ** (1 / (num_levels - 1))
  return tuple(int(round(min_resolution * growth**l)) for l in range(num_levels))


def level_table_sizes(resolutions: Sequence[int], max_table_size: int) -> tuple[int, ...]:
  """Rows per level: every vertex (dense) when they fit in `max_table_size`, else hashed."""
  return tuple(min((n + 1)**3, max_table_size) for n in resolutions)


def vertex_index(ijk: jax.Array, resolution: int, table_size: int) -> jax.Array:
  """Table row [...] of integer vertices ijk [..., 3] of a level (dense or hashed, see above)."""
  return _combine_axes([ijk[..., a] for a in range(3)], resolution, table_size)


def _combine_axes(coords: Sequence[jax.Array], resolution: int, table_size: int) -> jax.Array:
  """Table rows of vertices given per-axis integer coordinates that broadcast together."""
  if (resolution + 1)**3 <= table_size:
    stride = resolution + 1
    return coords[0] + stride * (coords[1] + stride * coords[2])
  hashed = [c.astype(jnp.uint32) * np.uint32(p) for c, p in zip(coords, _HASH_PRIMES)]
  hashed = hashed[0] ^ hashed[1] ^ hashed[2]
  if table_size & (table_size - 1) == 0:  # A power of two: the modulo is a mask.
    return (hashed & np.uint32(table_size - 1)).astype(jnp.int32)
  return (hashed % np.uint32(table_size)).astype(jnp.int32)


def _cell_corners(x: jax.Array, resolution: int, table_size: int
                  ) -> tuple[jax.Array, jax.Array]:
  """Rows [N, 8] of the 8 vertices of the cell holding each x [N, 3] and their trilinear
  weights [N, 8]; corner 4 bx + 2 by + bz is the vertex lower + (bx, by, bz)."""
  pos = jnp.clip(x, 0.0, 1.0) * resolution
  base = jnp.clip(jnp.floor(pos), 0, resolution - 1)
  frac = pos - base
  lower = base.astype(jnp.int32)
  coords = jnp.stack([lower, lower + 1], axis=-1)            # [N, 3, 2]
  weights = jnp.stack([1 - frac, frac], axis=-1)             # [N, 3, 2]
  # Axis a varies along dimension a of a [N, 2, 2, 2] block: products/hashes by broadcasting.
  per_axis = lambda v, a: v[:, a].reshape((-1,) + tuple(2 if b == a else 1 for b in range(3)))
  rows = _combine_axes([per_axis(coords, a) for a in range(3)], resolution, table_size)
  w = per_axis(weights, 0) * per_axis(weights, 1) * per_axis(weights, 2)
  return rows.reshape(-1, 8), w.reshape(-1, 8)


def grid_lookup(tables: Sequence[jax.Array], x: jax.Array, resolutions: Sequence[int]
                ) -> jax.Array:
  """Plain trilinear lookup of every level at points x [N, 3] in the unit cube.

  Args:
    tables: per level, [T_l, F] (`level_table_sizes` rows; dense or hashed follows from it).
    x: [N, 3] points; outside the cube they read the nearest boundary cell.
    resolutions: static, per level.

  Returns:
    [N, L, F] features f_l(x).
  """
  features = []
  for table, n in zip(tables, resolutions):
    rows, weights = _cell_corners(x, n, table.shape[0])
    # Rows are in range by construction; an unchecked gather skips the out-of-range fill. One
    # gather (and one scatter-add in the backward pass) per level: XLA runs them in parallel.
    values = jnp.asarray(table).at[rows].get(mode='promise_in_bounds')   # [N, 8, F]
    features.append(jnp.einsum('nc,ncf->nf', weights, values))
  return jnp.stack(features, axis=1)


def _safe_sqrt(x: jax.Array) -> jax.Array:
  """sqrt(max(x, 0)) with a finite gradient everywhere (0 at x <= 0)."""
  positive = x > 0
  return jnp.where(positive, jnp.sqrt(jnp.where(positive, x, 1.0)), 0.0)


def _safe_div(a: jax.Array, b: jax.Array) -> jax.Array:
  """a / b where b > 0, else 0, with finite gradients."""
  positive = b > 0
  return jnp.where(positive, a / jnp.where(positive, b, 1.0), 0.0)


def cholesky_3x3(cov: jax.Array) -> jax.Array:
  """Lower-triangular L [..., 3, 3] with L L^T = Sigma (+ a relative jitter), in closed form.

  Robust to singular and zero covariances: the diagonal gains `CHOLESKY_JITTER * tr(Sigma)/3`
  (exactly zero for Sigma = 0, which gives L = 0), and negative pivots from round-off are
  clamped to zero. Elementwise arithmetic only (no batched LAPACK call), finite gradients.
  """
  jitter = CHOLESKY_JITTER * jnp.trace(cov, axis1=-2, axis2=-1) / 3
  a = cov + jitter[..., None, None] * jnp.eye(3, dtype=cov.dtype)
  l00 = _safe_sqrt(a[..., 0, 0])
  l10 = _safe_div(a[..., 1, 0], l00)
  l20 = _safe_div(a[..., 2, 0], l00)
  l11 = _safe_sqrt(a[..., 1, 1] - l10**2)
  l21 = _safe_div(a[..., 2, 1] - l20 * l10, l11)
  l22 = _safe_sqrt(a[..., 2, 2] - l20**2 - l21**2)
  zero = jnp.zeros_like(l00)
  return jnp.stack([jnp.stack([l00, zero, zero], -1),
                    jnp.stack([l10, l11, zero], -1),
                    jnp.stack([l20, l21, l22], -1)], -2)


def unit_offsets(num_points: int = 6) -> np.ndarray:
  """Multisample offsets u_k [K, 3] with mean 0 and second moment I (K = 12, 6 or 4), or the
  mean alone (K = 1).

  12: six pairs +-u whose coordinates on every axis are 12 (nearly) evenly spaced values
      (`_HALF_OFFSETS_12`), symmetric (exact for polynomials of degree <= 3);
  6: +-sqrt(3) e_i, symmetric (exact for degree <= 3);
  4: the regular tetrahedron (+-1, +-1, +-1) with an even number of minus signs (exact for
     degree <= 2);
  1: the origin: no multisampling, the encoding keeps only the level attenuation.
  """
  if num_points == 12:
    half = np.asarray(_HALF_OFFSETS_12, np.float64)
    # Whitened so that the second moment is I to float precision (the table is rounded).
    eigval, eigvec = np.linalg.eigh(half.T @ half / 6)
    half = half @ (eigvec / np.sqrt(eigval)) @ eigvec.T
    return np.concatenate([half, -half], axis=0).astype(np.float32)
  if num_points == 6:
    eye = np.sqrt(3.0) * np.eye(3, dtype=np.float32)
    return np.concatenate([eye, -eye], axis=0)
  if num_points == 4:
    return np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float32)
  if num_points == 1:
    return np.zeros((1, 3), np.float32)
  raise ValueError(f'num_points must be one of {NUM_POINTS}, got {num_points}')


@functools.cache
def rotated_offsets() -> np.ndarray:
  """The 6 offsets +-sqrt(3) e_i turned by `ROTATED_OFFSETS_ROTVEC` ([6, 3]): still mean 0,
  second moment I and symmetric, with 6 distinct coordinates on every axis. Computed once (a
  constant of every trace that uses it)."""
  # Evaluated eagerly even when first called while a function is traced (the cache then holds a
  # concrete array, not a tracer of that trace).
  with jax.ensure_compile_time_eval():
    rotation = np.asarray(se3_blur.so3_exp(np.asarray(ROTATED_OFFSETS_ROTVEC, np.float32)))
  offsets = unit_offsets(6) @ rotation.T
  offsets.flags.writeable = False  # Shared by every caller of the cache.
  return offsets


RESIDUAL_NUM_POINTS = (6, 12)


def spread_offsets(num_points: int) -> np.ndarray:
  """The residual mode's offsets [K, 3] (K in `RESIDUAL_NUM_POINTS`): K distinct, evenly spread
  coordinates on every axis (see the module docstring)."""
  if num_points == 6:
    return rotated_offsets()
  if num_points == 12:
    return unit_offsets(12)
  raise ValueError(f'attenuation "residual" needs num_points in {RESIDUAL_NUM_POINTS}, '
                   f'got {num_points}')


@functools.cache
def pattern_rotations(copies: int) -> np.ndarray:
  """[copies, 3, 3] fixed rotations of a multisample pattern: the identity first (the trained
  pattern), then copies - 1 uniformly random ones (unit quaternions from a seeded normal draw,
  turned into rotation vectors for `se3_blur.so3_exp`), the same on every call. Computed once
  per count (a constant of every trace that uses it)."""
  if copies < 1:
    raise ValueError(f'copies must be at least 1, got {copies}')
  q = np.random.default_rng(0).normal(size=(copies - 1, 4))
  q *= np.sign(q[:, :1]) / np.linalg.norm(q, axis=1, keepdims=True)  # Unit, w >= 0.
  half_angle = np.arccos(np.clip(q[:, 0], -1.0, 1.0))
  rotvecs = 2 * half_angle[:, None] * q[:, 1:] / np.linalg.norm(q[:, 1:], axis=1, keepdims=True)
  with jax.ensure_compile_time_eval():  # Concrete even when first called inside a trace.
    turned = np.asarray(se3_blur.so3_exp(rotvecs.astype(np.float32)))
  rotations = np.concatenate([np.eye(3, dtype=np.float32)[None], turned]).astype(np.float32)
  rotations.flags.writeable = False  # Shared by every caller of the cache.
  return rotations


def copy_pattern(offsets: np.ndarray, copies: int) -> np.ndarray:
  """[copies * K, 3]: the offsets [K, 3] under each of `pattern_rotations(copies)`, the
  unturned pattern first. Each copy has the pattern's mean 0 and second moment I, so their union
  does too: a finer quadrature of the same Gaussian (copies = 1: the offsets unchanged)."""
  if copies == 1:
    return offsets
  return np.concatenate([offsets @ r.T for r in pattern_rotations(copies)]).astype(offsets.dtype)


def spacing_variance_fraction(num_points: int) -> float:
  """1 / (K^2 - 1): the variance of a box as wide as the spacing of K evenly spaced values of
  unit second moment (K = 6: 1/35), the share of a rank-one spread each residual point stands
  for."""
  return 1 / (num_points**2 - 1)


def multisample(mean: jax.Array, cov: jax.Array, offsets: np.ndarray) -> jax.Array:
  """Points [..., K, 3] mu + L u_k for offsets u_k [K, 3] with mean 0 and second moment I
  (`unit_offsets`, `rotated_offsets`): they have the Gaussian's mean and covariance. A single
  offset (K = 1, the origin) gives the mean alone, without factorising Sigma."""
  if len(offsets) == 1:
    return mean[..., None, :]
  chol = cholesky_3x3(cov)
  return mean[..., None, :] + jnp.einsum('...ij,kj->...ki', chol, offsets)


def harmonic_variance(cov: jax.Array) -> jax.Array:
  """h = 1 / sum_i 1/lambda_i = det(Sigma) / e2(Sigma) [...] of symmetric PSD Sigma [..., 3, 3].

  e2 is the sum of the principal 2x2 minors (lambda_1 lambda_2 + lambda_1 lambda_3 +
  lambda_2 lambda_3). lambda_min / 3 <= h <= lambda_min, so Sigma - h I is positive semi-definite;
  0 for a singular Sigma. Elementwise closed form (no eigendecomposition), finite gradients:
  computed on Sigma / (tr(Sigma) / 3), whose determinant and minors neither underflow nor
  overflow in float32, then scaled back.
  """
  scale = jnp.trace(cov, axis1=-2, axis2=-1) / 3
  a = _safe_div(cov, scale[..., None, None])
  minors = (a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
            + a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
            + a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
  det = (
      a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
      - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
      + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]))
  # Round-off can make det slightly negative.
  return scale * jnp.maximum(_safe_div(det, minors), 0.0)


def level_weights_of_variance(s2: jax.Array, resolutions: Sequence[int]) -> jax.Array:
  """Attenuation w_l = erf(1 / sqrt(8 s2 n_l^2)) [..., L] of isotropic variances s2 [...];
  1 at s2 = 0."""
  arg = 8 * s2[..., None] * jnp.asarray(resolutions, s2.dtype)**2
  positive = arg > 0
  return jnp.where(positive, jax.lax.erf(jax.lax.rsqrt(jnp.where(positive, arg, 1.0))), 1.0)


def level_weights(cov: jax.Array, resolutions: Sequence[int]) -> jax.Array:
  """Attenuation w_l = erf(1 / sqrt(8 s2 n_l^2)), s2 = tr(Sigma)/3, [..., L]; 1 at Sigma = 0."""
  return level_weights_of_variance(jnp.trace(cov, axis1=-2, axis2=-1) / 3, resolutions)


def encode(tables: Sequence[jax.Array], mean: jax.Array, cov: jax.Array,
           resolutions: Sequence[int], num_points: int = 6,
           attenuation: str = 'isotropic', average: bool = True,
           pattern_copies: int = 1) -> jax.Array:
  """Features of Gaussians pre-filtered by them: w_l * mean_k f_l(mu + L u_k), see the module.

  Args:
    tables: per level, [T_l, F].
    mean: [N, 3] Gaussian means in the unit cube; cov: [N, 3, 3] their covariances there.
    resolutions: static, per level.
    num_points: multisamples per Gaussian (`unit_offsets`); the cost grows linearly with it.
    attenuation: 'isotropic' (multisamples and level attenuation both of Sigma) or 'residual'
      (multisamples of Sigma - h I with `spread_offsets`, attenuation of h and of the
      points' spacing; num_points in `RESIDUAL_NUM_POINTS`).

    average: False keeps the multisamples apart, each attenuated: [N, K, L * F] (an MLP that
      averages its outputs over them instead of reading their mean feature).
    pattern_copies: the multisample pattern and `pattern_copies - 1` fixed rotations of it
      (`copy_pattern`), K * pattern_copies lookups: a finer quadrature of each Gaussian with
      the same level attenuation (that of K points), for measuring what the K-point pattern's
      own quadrature error costs a trained model (docs/depth_of_field.md). 1: the pattern alone.

  Returns:
    [N, L * F] features, level-major ([N, K * pattern_copies, L * F] when not `average`).
  """
  if attenuation == 'isotropic':
    points = multisample(mean, cov, copy_pattern(unit_offsets(num_points), pattern_copies))
    weights = level_weights(cov, resolutions)
  elif attenuation == 'residual':
    offsets = copy_pattern(spread_offsets(num_points), pattern_copies)
    # The split point is held constant under differentiation: the gradient through h is not
    # needed (covariances carry no trained parameters) and overflows for nearly singular Sigma.
    residual = jax.lax.stop_gradient(harmonic_variance(cov))
    spread = cov - residual[..., None, None] * jnp.eye(3, dtype=cov.dtype)
    points = multisample(mean, spread, offsets)
    # Each of the K points stands for a K-th of the spread: levels finer than the points'
    # spacing along a long streak would show K copies of their detail, so they fade too.
    spacing_variance = (jnp.trace(spread, axis1=-2, axis2=-1)
                        * spacing_variance_fraction(num_points))
    weights = level_weights_of_variance(residual + spacing_variance, resolutions)
  else:
    raise ValueError(f'attenuation must be one of {ATTENUATIONS}, got {attenuation!r}')
  num, k = points.shape[:2]
  features = grid_lookup(tables, points.reshape(num * k, 3), resolutions)
  features = features.reshape((num, k) + features.shape[1:])  # [N, K, L, F]
  if average:
    return (weights[..., None] * jnp.mean(features, axis=1)).reshape(num, -1)
  return (weights[:, None, :, None] * features).reshape(num, k, -1)


def normalize_to_box(mean: jax.Array, cov: jax.Array, box: jax.Array
                     ) -> tuple[jax.Array, jax.Array]:
  """Maps Gaussians affinely from the box [lo, hi] ([2, 3]) onto the unit cube."""
  scale = 1.0 / (box[1] - box[0])
  return (mean - box[0]) * scale, cov * (scale[:, None] * scale[None, :])


def frustum_box(origins: np.ndarray, directions: np.ndarray, near: float, far: float,
                padding: float = 0.05) -> np.ndarray:
  """The axis-aligned box [2, 3] of every point o + t d, t in [near, far], of the given rays,
  widened by `padding` times its extent on each side: every sample of these rays lies in it.

  Args:
    origins, directions: [..., 3] rays (t is depth: the box of the segments is the box of their
      endpoints).
    near, far: the depth range.
  """
  ends = np.concatenate([(origins + near * directions).reshape(-1, 3),
                         (origins + far * directions).reshape(-1, 3)])
  lo, hi = ends.min(axis=0), ends.max(axis=0)
  pad = padding * (hi - lo) + 1e-6 * max(1.0, float(np.abs(ends).max()))
  return np.stack([lo - pad, hi + pad]).astype(np.float32)
