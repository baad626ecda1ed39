"""SE(3) camera motion for motion blur: exponential and logarithm maps.

Notation (DESIGN.md section 4):
  - A pose is a camera-to-world matrix T = [[R, c], [0, 1]], 4x4 (or its top 3x4 rows), in the
    OpenGL camera convention: camera x right, y up, the camera looks down -z.
  - A twist is xi = (omega, v), shape [..., 6], ROTATION FIRST, expressed in the camera frame:
    omega in radians (per exposure), v in world units (per exposure).
  - xi^ is the 4x4 matrix [[ [omega]_x, v ], [0, 0]], with [w]_x the skew (cross-product) matrix.
  - During an exposure the pose is T(s) = T0 exp(s xi^), s in [-1/2, 1/2]. Because the twist
    multiplies T0 on the right it acts in the camera frame: a pure translation twist (0, v)
    moves the camera centre by s R v in world coordinates.
  - theta = |omega| is the rotation angle.

Everything here is a pure function of arrays (jax.numpy; numpy inputs work too), batched over
leading dimensions, and safe to differentiate at the zero twist: near theta = 0 the closed forms
are replaced by Taylor series under `jnp.where`, and the discarded branch is fed safe inputs so
its gradient is finite too.
"""

import jax.numpy as jnp

# Below this value of theta^2 the Taylor series (to theta^6) replace the closed forms. Their
# truncation error is below 1e-13 there, and the closed forms lose no precision above it.
_TAYLOR_THETA2 = 1e-2


def skew(w: jnp.ndarray) -> jnp.ndarray:
  """Cross-product matrix [w]_x, so that [w]_x p = w x p.

  Args:
    w: [..., 3] vectors.

  Returns:
    [..., 3, 3] skew-symmetric matrices.
  """
  w = jnp.asarray(w)
  zero = jnp.zeros_like(w[..., 0])
  wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
  rows = [
      jnp.stack([zero, -wz, wy], axis=-1),
      jnp.stack([wz, zero, -wx], axis=-1),
      jnp.stack([-wy, wx, zero], axis=-1),
  ]
  return jnp.stack(rows, axis=-2)


def _vee(m: jnp.ndarray) -> jnp.ndarray:
  """Inverse of `skew` applied to the antisymmetric part times two: vee(M - M^T).

  Args:
    m: [..., 3, 3] matrices.

  Returns:
    [..., 3] vectors w with [w]_x = M - M^T.
  """
  return jnp.stack([
      m[..., 2, 1] - m[..., 1, 2],
      m[..., 0, 2] - m[..., 2, 0],
      m[..., 1, 0] - m[..., 0, 1],
  ], axis=-1)


def _exp_coefficients(theta2: jnp.ndarray):
  """Coefficients of the SO(3)/SE(3) exponentials as functions of theta^2.

  a = sin(theta)/theta, b = (1 - cos(theta))/theta^2, c = (theta - sin(theta))/theta^3.

  Args:
    theta2: [...] squared rotation angles (radians^2), >= 0.

  Returns:
    (a, b, c), each shaped like theta2.
  """
  small = theta2 < _TAYLOR_THETA2
  t2 = jnp.where(small, 1.0, theta2)  # Safe input for the closed form.
  t = jnp.sqrt(t2)
  half_sin = jnp.sin(0.5 * t)
  a_closed = jnp.sin(t) / t
  b_closed = 2.0 * half_sin**2 / t2  # 1 - cos(t) without cancellation.
  c_closed = (t - jnp.sin(t)) / (t2 * t)
  x = theta2
  a_taylor = 1.0 - x / 6.0 * (1.0 - x / 20.0 * (1.0 - x / 42.0))
  b_taylor = 0.5 * (1.0 - x / 12.0 * (1.0 - x / 30.0 * (1.0 - x / 56.0)))
  c_taylor = (1.0 - x / 20.0 * (1.0 - x / 42.0 * (1.0 - x / 72.0))) / 6.0
  return (jnp.where(small, a_taylor, a_closed),
          jnp.where(small, b_taylor, b_closed),
          jnp.where(small, c_taylor, c_closed))


def so3_exp(omega: jnp.ndarray) -> jnp.ndarray:
  """Rodrigues' formula, R = I + a [w]_x + b [w]_x^2.

  Args:
    omega: [..., 3] rotation vectors (axis times angle, radians).

  Returns:
    [..., 3, 3] rotation matrices.
  """
  omega = jnp.asarray(omega)
  k = skew(omega)
  a, b, _ = _exp_coefficients(jnp.sum(omega**2, axis=-1))
  eye = jnp.eye(3, dtype=k.dtype)
  return eye + a[..., None, None] * k + b[..., None, None] * (k @ k)


def se3_exp(xi: jnp.ndarray) -> jnp.ndarray:
  """Exponential of a twist: exp(xi^) = [[R, V v], [0, 1]], V = I + b [w]_x + c [w]_x^2.

  Args:
    xi: [..., 6] twists (omega, v), rotation first (radians, world units).

  Returns:
    [..., 4, 4] rigid transforms.
  """
  xi = jnp.asarray(xi)
  omega, v = xi[..., :3], xi[..., 3:]
  k = skew(omega)
  k2 = k @ k
  a, b, c = _exp_coefficients(jnp.sum(omega**2, axis=-1))
  eye = jnp.eye(3, dtype=k.dtype)
  rot = eye + a[..., None, None] * k + b[..., None, None] * k2
  vmat = eye + b[..., None, None] * k + c[..., None, None] * k2
  trans = jnp.einsum('...ij,...j->...i', vmat, v)
  top = jnp.concatenate([rot, trans[..., None]], axis=-1)
  bottom = jnp.broadcast_to(
      jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), top.shape[:-2] + (1, 4))
  return jnp.concatenate([top, bottom], axis=-2)


def so3_log(rot: jnp.ndarray) -> jnp.ndarray:
  """Rotation vector of a rotation matrix, angle in [0, pi].

  Three regimes: a Taylor series near theta = 0, the antisymmetric part
  (R - R^T = 2 sin(theta) [n]_x) at moderate angles, and the symmetric part
  ((R + R^T)/2 - cos(theta) I = (1 - cos(theta)) n n^T) near pi, where sin(theta) vanishes.

  Args:
    rot: [..., 3, 3] rotation matrices.

  Returns:
    [..., 3] rotation vectors omega with so3_exp(omega) == rot.
  """
  rot = jnp.asarray(rot)
  vee = _vee(rot)  # 2 sin(theta) n.
  vee_sq = jnp.sum(vee**2, axis=-1)
  nonzero = vee_sq > 0.0
  # |vee| / 2 with a finite gradient at vee = 0 (where the Taylor branch needs only vee / 2).
  sin_t = jnp.where(nonzero, 0.5 * jnp.sqrt(jnp.where(nonzero, vee_sq, 1.0)), 0.0)
  cos_t = 0.5 * (jnp.trace(rot, axis1=-2, axis2=-1) - 1.0)
  theta = jnp.arctan2(sin_t, cos_t)
  theta2 = theta**2

  # theta / (2 sin(theta)), Taylor near 0.
  small = theta2 < _TAYLOR_THETA2
  near_pi = cos_t < -0.7
  regular = ~(small | near_pi)
  sin_safe = jnp.where(regular, sin_t, 1.0)
  theta_safe = jnp.where(regular, theta, 1.0)
  x = theta2
  scale_taylor = 0.5 + x / 12.0 + 7.0 * x**2 / 720.0 + 31.0 * x**3 / 30240.0
  scale = jnp.where(small, scale_taylor, theta_safe / (2.0 * sin_safe))
  omega_antisym = scale[..., None] * vee

  # Near pi: the axis from the column of the symmetric part with the largest diagonal.
  one_minus_cos = jnp.where(near_pi, 1.0 - cos_t, 1.0)
  eye = jnp.eye(3, dtype=rot.dtype)
  sym = 0.5 * (rot + jnp.swapaxes(rot, -1, -2)) - cos_t[..., None, None] * eye
  diag = jnp.diagonal(sym, axis1=-2, axis2=-1)
  k = jnp.argmax(diag, axis=-1)
  col = jnp.take_along_axis(sym, k[..., None, None], axis=-1)[..., 0]
  col_k = jnp.take_along_axis(diag, k[..., None], axis=-1)[..., 0]
  denom = jnp.sqrt(jnp.where(near_pi, jnp.maximum(col_k, 1e-30) * one_minus_cos, 1.0))
  axis = col / denom[..., None]
  sign = jnp.where(jnp.sum(axis * vee, axis=-1) < 0.0, -1.0, 1.0)
  omega_sym = (sign * theta)[..., None] * axis

  return jnp.where(near_pi[..., None], omega_sym, omega_antisym)


def se3_log(transform: jnp.ndarray) -> jnp.ndarray:
  """Twist of a rigid transform: omega = log(R), v = V^-1 t.

  V^-1 = I - [w]_x / 2 + d [w]_x^2 with d = (1 - (theta/2) cot(theta/2)) / theta^2, which is
  regular for theta in [0, pi] (Taylor series near 0).

  Args:
    transform: [..., 4, 4] or [..., 3, 4] rigid transforms.

  Returns:
    [..., 6] twists (omega, v), rotation first, with se3_exp(xi) == transform.
  """
  transform = jnp.asarray(transform)
  rot, trans = transform[..., :3, :3], transform[..., :3, 3]
  omega = so3_log(rot)
  theta2 = jnp.sum(omega**2, axis=-1)
  small = theta2 < _TAYLOR_THETA2
  t2 = jnp.where(small, 1.0, theta2)
  half = 0.5 * jnp.sqrt(t2)
  d_closed = (1.0 - half * jnp.cos(half) / jnp.sin(half)) / t2
  x = theta2
  d_taylor = 1.0 / 12.0 + x / 720.0 + x**2 / 30240.0 + x**3 / 1209600.0
  d = jnp.where(small, d_taylor, d_closed)
  k = skew(omega)
  eye = jnp.eye(3, dtype=k.dtype)
  vinv = eye - 0.5 * k + d[..., None, None] * (k @ k)
  v = jnp.einsum('...ij,...j->...i', vinv, trans)
  return jnp.concatenate([omega, v], axis=-1)


def apply_camera_motion(camtoworld: jnp.ndarray, xi: jnp.ndarray,
                        s: jnp.ndarray) -> jnp.ndarray:
  """Pose at exposure time s: T(s) = T0 exp(s xi^), twist in the camera frame.

  Args:
    camtoworld: [..., 3, 4] or [..., 4, 4] camera-to-world poses T0 (OpenGL axes).
    xi: [..., 6] twists (omega, v) in the camera frame, rotation first (radians and world units
      per exposure). Broadcasts against the batch shape of camtoworld.
    s: [...] exposure times (usually in [-1/2, 1/2]); broadcasts likewise.

  Returns:
    The moved poses, with the batch shape broadcast and the same number of rows (3 or 4) as
    camtoworld.
  """
  camtoworld = jnp.asarray(camtoworld)
  xi = jnp.asarray(xi)
  s = jnp.asarray(s, dtype=xi.dtype)
  rows = camtoworld.shape[-2]
  if camtoworld.shape[-1] != 4 or rows not in (3, 4):
    raise ValueError(f'camtoworld must be [..., 3, 4] or [..., 4, 4], got {camtoworld.shape}.')
  motion = se3_exp(s[..., None] * xi)  # [..., 4, 4]
  # T0 @ M, using only the top 3 rows of T0 (its last row is [0, 0, 0, 1]).
  moved = jnp.einsum('...ij,...jk->...ik', camtoworld[..., :3, :], motion)
  if rows == 4:
    bottom = jnp.broadcast_to(
        jnp.array([0.0, 0.0, 0.0, 1.0], dtype=moved.dtype), moved.shape[:-2] + (1, 4))
    moved = jnp.concatenate([moved, bottom], axis=-2)
  return moved
