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
  - R, c (`rotation` [..., 3, 3], `centre` [..., 3]): the rotation and centre of T0. A world point
    X has camera-frame coordinates p = R^T (X - c); a camera-frame point p is the world point
    T0 p = R p + c.

The motion-blur filter (DESIGN.md section 4), linearised:
  - Fix a pixel and a camera-frame point p on its ray (the ray's camera-frame coordinates do not
    change while the camera moves). At exposure time s that ray, cast from the moved camera T(s),
    passes through the WORLD point T(s) p = T0 exp(s xi^) p = T0 (p + s (omega x p + v) + O(s^2)):
    the world point the pixel sees at p moves by s R (omega x p + v) = s R J(p) xi, with the
    point Jacobian J(p) = [-[p]_x, I] [3, 6]. (Equivalently the world is fixed and its camera-frame
    coordinates move the opposite way, by -s J(p) xi: the pixel sees what lies at p + s J(p) xi.)
  - Over s uniform in [-1/2, 1/2] (variance 1/12) that displacement has covariance
    (1/12) R J(p) xi xi^T J(p)^T R^T (rank one); for a Gaussian prior over twists with
    covariance S [6, 6] it is R J(p) S J(p)^T R^T. It is added to each sample's world-space
    Gaussian, with p the sample's mean in the camera frame. Its relative error against the exact
    exponential grows like theta^2: ~5% at theta = 1 rad per exposure, 10% near 1.35 rad
    (tests/test_se3_blur.py measures it).
  - Training moves rays with the exact exponential instead (`move_rays`), and the MLPs receive
    the twist through `encode_motion`.

Everything here is a pure function of arrays (jax.numpy; numpy inputs work too), batched over
leading dimensions, and safe to differentiate at the zero twist: near theta = 0 the closed forms
are replaced by Taylor series under `jnp.where`, and the discarded branch is fed safe inputs so
its gradient is finite too.
"""

import jax
import jax.numpy as jnp

# Below this value of theta^2 the Taylor series (to theta^6) replace the closed forms. Their
# truncation error is below 1e-13 there, and the closed forms lose no precision above it.
_TAYLOR_THETA2 = 1e-2

# Variance of the exposure time s ~ U[-1/2, 1/2].
_EXPOSURE_TIME_VARIANCE = 1.0 / 12.0

_EPS = jnp.finfo(jnp.float32).eps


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


def point_jacobian(p: jax.Array) -> jax.Array:
  """J(p) = [-[p]_x, I]: the first-order motion of what a pixel sees at camera-frame point p.

  The world is fixed and the camera moves, T(s) = T0 exp(s xi^). A pixel's ray keeps its
  camera-frame coordinates, so the world point its ray passes through at camera-frame point p is
  T(s) p = T0 (p + s J(p) xi + O(s^2)), since exp(s xi^) p = p + s (omega x p + v) + O(s^2) and
  omega x p = -[p]_x omega. In world coordinates that point moves by s R J(p) xi (R the rotation
  of T0); it is the spread of this displacement over the exposure that blurs the pixel.

  Args:
    p: [..., 3] points in the camera frame (OpenGL axes), world units.

  Returns:
    [..., 3, 6] Jacobians d(exp(s xi^) p)/d(s xi) at s = 0, columns ordered (omega, v) like xi:
    the first three in world units per radian, the last three dimensionless.
  """
  p = jnp.asarray(p)
  eye = jnp.broadcast_to(jnp.eye(3, dtype=p.dtype), p.shape[:-1] + (3, 3))
  return jnp.concatenate([-skew(p), eye], axis=-1)


def world_to_camera_points(points_world: jax.Array, rotation: jax.Array,
                           centre: jax.Array) -> jax.Array:
  """Camera-frame coordinates p = R^T (X - c) of world points X.

  Args:
    points_world: [..., S, 3] world points X (e.g. the means of a ray's samples), world units.
    rotation: [..., 3, 3] camera-to-world rotations R of T0.
    centre: [..., 3] camera centres c of T0, world units.

  Returns:
    [..., S, 3] points in the camera frame (OpenGL axes: x right, y up, looking down -z).
  """
  offsets = jnp.asarray(points_world) - jnp.asarray(centre)[..., None, :]
  return jnp.einsum('...ji,...sj->...si', rotation, offsets)


def constant_velocity_twist_covariance(xi: jax.Array) -> jax.Array:
  """Second moment S = xi xi^T / 12 of the twist s xi over the exposure (s ~ U[-1/2, 1/2]).

  Args:
    xi: [..., 6] twists (omega, v), camera frame, rotation first (radians and world units per
      exposure).

  Returns:
    [..., 6, 6] symmetric positive semi-definite, rank one (zero for xi = 0).
  """
  xi = jnp.asarray(xi)
  return _EXPOSURE_TIME_VARIANCE * xi[..., :, None] * xi[..., None, :]


def motion_covariance(p_cam: jax.Array, rotation: jax.Array,
                      twist_cov: jax.Array) -> jax.Array:
  """World-space covariance that camera motion adds to each sample: R J(p) S J(p)^T R^T.

  The linearised spread of the world point that the pixel sees at the sample's camera-frame
  mean p (see `point_jacobian`). Add it to the sample's frustum covariance (`render.cast_rays`)
  before contraction and IPE, like the lens covariance. Accurate while theta is small: against
  the exact exponential its relative error grows like theta^2 (about 5% at theta = 1 radian per
  exposure for a constant-velocity twist).

  Args:
    p_cam: [..., S, 3] sample means in the camera frame of T0 (`world_to_camera_points`),
      world units.
    rotation: [..., 3, 3] camera-to-world rotations R of T0.
    twist_cov: [..., 6, 6] second moment S of the exposure's twist s xi, camera frame, rotation
      first (`constant_velocity_twist_covariance`, or a Gaussian prior's covariance); symmetric
      positive semi-definite.

  Returns:
    [..., S, 3, 3] symmetric positive semi-definite, world units squared.
  """
  jac = point_jacobian(p_cam)  # [..., S, 3, 6]
  world_jac = jnp.einsum('...ij,...sjk->...sik', rotation, jac)  # R J(p), [..., S, 3, 6].
  cov = jnp.einsum('...sik,...kl,...sjl->...sij', world_jac, twist_cov, world_jac)
  return 0.5 * (cov + jnp.swapaxes(cov, -1, -2))  # Exactly symmetric despite rounding.


def constant_velocity_motion_covariance(points_world: jax.Array, rotation: jax.Array,
                                        centre: jax.Array, xi: jax.Array,
                                        ray_directions: jax.Array | None = None) -> jax.Array:
  """`motion_covariance` for a constant-velocity exposure, computed as a rank-one product.

  With S = xi xi^T / 12 the covariance R J(p) S J(p)^T R^T is u u^T / 12 for the world-space
  velocity u = R J(p) xi = R (omega x p + v) = (R omega) x (X - c) + R v of the point X the pixel
  sees. Rotating the twist into the world frame once per ray avoids both the camera-frame points
  and the [..., S, 3, 6] Jacobians: the same result in a few per-sample multiply-adds, which is
  what keeps the motion filter cheap when it is traced (benchmarks/cost_of_features.py).

  With `ray_directions` (the rays the points lie on), u loses its component along its ray,
  u - (u . d) d: that part (from a translation with a component along the ray;
  a rotation about c moves X = c + t d across the ray) slides the point along its own ray, and
  the moved ray is the same line as the ray offset across itself by the rest. A pixel's image
  only depends on the line, so the covariance across the ray is the blur the image sees, while
  the part along the ray would smear the field in depth, where the sample's Gaussian already
  spans its frustum section.

  Args:
    points_world: [..., S, 3] sample means X, world units.
    rotation: [..., 3, 3] camera-to-world rotations R of T0.
    centre: [..., 3] camera centres c of T0, world units.
    xi: [..., 6] twists (omega, v) per exposure, camera frame, rotation first.
    ray_directions: [..., 3] unit directions of the points' rays (`Rays.viewdirs`), or None to
      keep the full velocity (DESIGN.md section 4's covariance).

  Returns:
    [..., S, 3, 3] symmetric positive semi-definite (rank one, zero for xi = 0), world units
    squared.
  """
  xi = jnp.asarray(xi)
  omega_world = jnp.einsum('...ij,...j->...i', rotation, xi[..., :3])
  v_world = jnp.einsum('...ij,...j->...i', rotation, xi[..., 3:])
  offsets = jnp.asarray(points_world) - jnp.asarray(centre)[..., None, :]
  velocity = jnp.cross(omega_world[..., None, :], offsets) + v_world[..., None, :]
  if ray_directions is not None:
    d = jnp.asarray(ray_directions)[..., None, :]
    velocity = velocity - jnp.sum(velocity * d, axis=-1, keepdims=True) * d
  return _EXPOSURE_TIME_VARIANCE * velocity[..., :, None] * velocity[..., None, :]


def move_rays(origins: jax.Array, directions: jax.Array, rotation: jax.Array, xi: jax.Array,
              s: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
  """The same pixels' rays cast from the moved camera T(s) = T0 exp(s xi^) (exact exponential).

  With exp(s xi^) = [[R_m, t_m], [0, 1]], the moved camera has rotation R' = R R_m and centre
  c' = c + R t_m. A pixel's ray keeps its camera-frame direction R^T d, so in world space
  d' = R' R^T d = d + R (R_m - I) R^T d: its camera-frame z stays -1 in the moved camera's frame
  (t stays depth), and it is exactly d when s xi = 0.

  The origins are taken to be the camera centre c (chief rays): they move to c' = o + R t_m. For
  rays whose origin is off the centre (e.g. after a lens perturbation, o = c + a), move the chief
  ray first and perturb it with the moved camera's lens axes (the columns of R R_m) afterwards;
  moving the lens-perturbed ray here would neglect the rotation of a, (R R_m R^T - I) a.

  Args:
    origins: [..., 3] chief-ray origins, the camera centre c of T0, world units.
    directions: [..., 3] chief-ray directions d (camera-frame z = -1, unnormalised), world space.
    rotation: [..., 3, 3] camera-to-world rotations R of T0.
    xi: [..., 6] twists (omega, v), camera frame, rotation first (radians and world units per
      exposure).
    s: [..., 1] exposure times, usually in [-1/2, 1/2].

  Returns:
    origins c' [..., 3], directions d' [..., 3] (camera-frame z = -1 in the moved frame) and
    unit viewdirs d'/|d'| [..., 3], world space, broadcast over the inputs' leading dimensions.
  """
  origins, directions, rotation, xi = (jnp.asarray(x) for x in (origins, directions, rotation,
                                                                xi))
  s = jnp.asarray(s, dtype=xi.dtype)
  motion = se3_exp(s * xi)  # [..., 4, 4]
  delta_rot = motion[..., :3, :3] - jnp.eye(3, dtype=motion.dtype)  # Exactly 0 at s xi = 0.
  d_cam = jnp.einsum('...ji,...j->...i', rotation, directions)  # R^T d.
  new_origins = origins + jnp.einsum('...ij,...j->...i', rotation, motion[..., :3, 3])
  new_directions = directions + jnp.einsum(
      '...ij,...jk,...k->...i', rotation, delta_rot, d_cam)
  norm = jnp.sqrt(jnp.maximum(_EPS**2, jnp.sum(new_directions**2, axis=-1, keepdims=True)))
  return new_origins, new_directions, new_directions / norm


def encode_motion(xi: jax.Array, rotation_scale: float, translation_scale: float) -> jax.Array:
  """MLP conditioning features for the exposure's twist: asinh(omega / rs), asinh(v / ts).

  The twist is already in the camera frame, so the features describe the blur relative to the
  camera and one model serves every camera (the same motion of any camera gives the same
  features). Each component is divided by a typical magnitude (radians for omega, world units
  for v, e.g. the prior's standard deviations), so typical twists map to about unit range, and
  compressed with asinh: linear near zero (asinh(x) = x - x^3/6 + ...), logarithmic for large
  values (asinh(x) ~ sign(x) log(2|x|)), odd, strictly increasing, with slope 1/sqrt(1 + x^2), so
  every finite twist gives finite features and gradients (a twist of 1e6 with scale 1e-3 gives
  about 21.4). Zero twist, i.e. no motion blur, gives exactly zero features.

  The blur of xi and -xi is the same (s is symmetric about 0), but their features differ; the
  model learns that symmetry from a prior that is itself symmetric under xi -> -xi.

  Args:
    xi: [..., 6] twists (omega, v), camera frame, rotation first (radians and world units per
      exposure).
    rotation_scale: typical |omega| component, radians per exposure, > 0.
    translation_scale: typical |v| component, world units per exposure, > 0.

  Returns:
    [..., 6] features, feature i a function of xi_i only.

  Raises:
    ValueError: for a non-positive scale.
  """
  if not (rotation_scale > 0 and translation_scale > 0):
    raise ValueError('encode_motion needs positive scales, got rotation_scale='
                     f'{rotation_scale}, translation_scale={translation_scale}.')
  xi = jnp.asarray(xi)
  inv_scale = jnp.array([1 / rotation_scale] * 3 + [1 / translation_scale] * 3, dtype=xi.dtype)
  return jnp.arcsinh(xi * inv_scale)
