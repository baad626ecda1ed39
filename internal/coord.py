"""Coordinates: the scene contraction, its linearised effect on Gaussians, and (integrated)
positional encodings. Pure functions of arrays.

Notation: `mean` [..., 3] and `cov` [..., 3, 3] are a sample's world-space Gaussian (mu, Sigma);
`var` [..., D] the variances along the encoding's D basis directions.
"""

from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

_EPS = jnp.finfo(jnp.float32).eps


def contract(x: jax.Array) -> jax.Array:
  """Mip-NeRF 360's contraction of R^3 into the ball of radius 2.

  Identity inside the unit ball; `(2 - 1/|x|) x/|x|` outside.
  """
  # Clamping |x|^2 from below keeps the gradient finite at the origin.
  x_mag_sq = jnp.maximum(_EPS, jnp.sum(x**2, axis=-1, keepdims=True))
  scale = jnp.where(x_mag_sq <= 1, 1.0, (2 * jnp.sqrt(x_mag_sq) - 1) / x_mag_sq)
  return scale * x


def track_linearize(
    fn: Callable[[jax.Array], jax.Array], mean: jax.Array, cov: jax.Array
) -> tuple[jax.Array, jax.Array]:
  """Pushes Gaussians through a pointwise map by linearisation: (fn(mu), J Sigma J^T).

  Args:
    fn: maps a point [3] to a point [3].
    mean: [..., 3]; cov: [..., 3, 3].

  Returns:
    The transformed mean [..., 3] and covariance [..., 3, 3], J the Jacobian of fn at `mean`.
  """
  flat_mean = mean.reshape(-1, 3)
  jac = jax.vmap(jax.jacfwd(fn))(flat_mean).reshape(mean.shape + (3,))
  fn_mean = jax.vmap(fn)(flat_mean).reshape(mean.shape)
  fn_cov = jac @ cov @ jnp.swapaxes(jac, -1, -2)
  return fn_mean, fn_cov


def lift_and_diagonalize(
    mean: jax.Array, cov: jax.Array, basis: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Projects Gaussians onto the encoding's basis directions.

  Args:
    mean: [..., 3]; cov: [..., 3, 3]; basis: [3, D] unit directions.

  Returns:
    The projected means [..., D] and the variances along each direction [..., D]
    (`diag(B^T Sigma B)`).
  """
  fn_mean = mean @ basis
  fn_var = jnp.sum(basis * (cov @ basis), axis=-2)
  return fn_mean, fn_var


def integrated_pos_enc(
    mean: jax.Array, var: jax.Array, min_deg: int, max_deg: int) -> jax.Array:
  """Integrated positional encoding: E[sin(2^l x)] over x ~ N(mean, var), per coordinate.

  `E[sin(a x)] = sin(a mu) exp(-a^2 var / 2)` and likewise for cos: frequencies finer than the
  Gaussian are attenuated towards zero.

  Args:
    mean, var: [..., D].
    min_deg, max_deg: frequencies 2^min_deg ... 2^(max_deg - 1).

  Returns:
    [..., 2 * D * (max_deg - min_deg)] features (sines, then cosines).
  """
  scales = 2.0 ** jnp.arange(min_deg, max_deg)
  shape = mean.shape[:-1] + (-1,)
  scaled_mean = (mean[..., None, :] * scales[:, None]).reshape(shape)
  scaled_var = (var[..., None, :] * scales[:, None]**2).reshape(shape)
  attenuation = jnp.exp(-0.5 * jnp.concatenate([scaled_var, scaled_var], axis=-1))
  phases = jnp.concatenate([scaled_mean, scaled_mean + 0.5 * jnp.pi], axis=-1)
  return attenuation * jnp.sin(phases)


def pos_enc(x: jax.Array, min_deg: int, max_deg: int, append_identity: bool = True) -> jax.Array:
  """Plain positional encoding [x, sin(2^l x), cos(2^l x)], for view directions."""
  scales = 2.0 ** jnp.arange(min_deg, max_deg)
  scaled_x = (x[..., None, :] * scales[:, None]).reshape(x.shape[:-1] + (-1,))
  features = jnp.sin(jnp.concatenate([scaled_x, scaled_x + 0.5 * jnp.pi], axis=-1))
  return jnp.concatenate([x, features], axis=-1) if append_identity else features


def identity_basis() -> np.ndarray:
  """The coordinate axes as an encoding basis, [3, 3]: Mip-NeRF's diagonal IPE."""
  return np.eye(3, dtype=np.float32)


def icosahedron_basis(subdivisions: int = 2) -> np.ndarray:
  """Directions of a subdivided icosahedron as an encoding basis, [3, D], one per antipodal pair.

  Every face of the regular icosahedron is split into subdivisions^2 triangles; their vertices,
  projected onto the unit sphere with antipodes merged, give D = 6, 21, 46, ... directions for 1,
  2, 3, ... subdivisions (Mip-NeRF 360's basis for 2). Unlike the coordinate axes they sample
  every orientation, so a flat or elongated Gaussian (a lens beam, a motion streak) keeps its
  shape in the encoding: the variance along each direction is b^T Sigma b. The set is a tight
  frame: sum_b b b^T = (D / 3) I.
  """
  phi = (1 + np.sqrt(5)) / 2
  vertices = np.array([[-1, phi, 0], [1, phi, 0], [-1, -phi, 0], [1, -phi, 0],
                       [0, -1, phi], [0, 1, phi], [0, -1, -phi], [0, 1, -phi],
                       [phi, 0, -1], [phi, 0, 1], [-phi, 0, -1], [-phi, 0, 1]], np.float64)
  edge = np.min([np.linalg.norm(vertices[0] - v) for v in vertices[1:]])
  faces = [(i, j, k) for i in range(12) for j in range(i + 1, 12) for k in range(j + 1, 12)
           if all(np.isclose(np.linalg.norm(vertices[a] - vertices[b]), edge)
                  for a, b in ((i, j), (j, k), (i, k)))]
  n = subdivisions
  points = [(i * vertices[a] + j * vertices[b] + (n - i - j) * vertices[c]) / n
            for a, b, c in faces for i in range(n + 1) for j in range(n + 1 - i)]
  directions = []
  for p in points:
    p = p / np.linalg.norm(p)
    if not any(abs(np.dot(p, q)) > 1 - 1e-6 for q in directions):
      directions.append(p)
  return np.array(directions, np.float32).T
