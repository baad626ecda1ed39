"""Property tests over extreme inputs: every value and every gradient of the math modules stays
finite (float32, JAX's default).

Each test draws its inputs with hypothesis from ranges far wider than a scene produces (depths
1e-6 to 1e6, variances 1e-12 to 1e12, densities up to 1e10, points up to 1e10 from the origin,
twists up to 1e3, ...), always including the exact edge values (zero aperture, zero density,
samples exactly at the focus, all-black batches). It checks the function's outputs and the
gradient of the sum of all its outputs with respect to every continuous input.

Two profiles: the default suite runs a small derandomised (fixed-seed) sweep of each test; the
`stress` marker runs the large random sweep (`python -m pytest -m stress tests/test_stress.py
--hypothesis-show-statistics` prints how many cases each test tried).
"""

import functools

import hypothesis
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from internal import coord
from internal import grid_encoding
from internal import ipe_filters
from internal import losses
from internal import render
from internal import se3_blur
from internal import stepfun

jax.config.update('jax_enable_x64', False)

_COMMON = dict(deadline=None, database=None, print_blob=True,
               suppress_health_check=[hypothesis.HealthCheck.too_slow,
                                      hypothesis.HealthCheck.data_too_large])
QUICK = hypothesis.settings(max_examples=30, derandomize=True, **_COMMON)
STRESS = hypothesis.settings(max_examples=1200, **_COMMON)

NUM_SECTIONS = 4  # Sections per generated ray.


# ----------------------------------------------------------------------------------------------
# Strategies.


def _f32(x: float) -> float:
  return float(np.float32(x))


def floats32(lo: float, hi: float) -> st.SearchStrategy[float]:
  """Float32 values in [lo, hi] (bounds rounded to float32, inwards)."""
  lo32, hi32 = np.float32(lo), np.float32(hi)
  lo32 = lo32 if lo32 >= lo else np.nextafter(lo32, np.float32(np.inf))
  hi32 = hi32 if hi32 <= hi else np.nextafter(hi32, np.float32(-np.inf))
  return st.floats(float(lo32), float(hi32), width=32)


def magnitudes(lo: float, hi: float, zero: bool = True) -> st.SearchStrategy[float]:
  """Float32 values in [lo, hi] (and 0 if `zero`): hypothesis's own float choice, which favours
  the bounds, mixed with log-uniform draws, which cover every decade evenly."""
  lo32, hi32 = np.float32(lo), np.float32(hi)
  log_uniform = st.floats(np.log10(lo), np.log10(hi)).map(
      lambda e: float(np.clip(np.float32(10.0**e), lo32, hi32)))
  options = [floats32(lo, hi), log_uniform]
  return st.one_of(*options, *([st.just(0.0)] if zero else []))


def signed(lo: float, hi: float, zero: bool = True) -> st.SearchStrategy[float]:
  """+-magnitudes(lo, hi)."""
  return st.tuples(magnitudes(lo, hi, zero), st.booleans()).map(lambda m: -m[0] if m[1] else m[0])


def arrays(elements: st.SearchStrategy[float], shape: tuple[int, ...]
           ) -> st.SearchStrategy[np.ndarray]:
  return hnp.arrays(np.float32, shape, elements=elements)


@st.composite
def rotations(draw) -> np.ndarray:
  """A rotation matrix [3, 3] from a random quaternion."""
  q = draw(arrays(floats32(-1, 1), (4,))).astype(np.float64)
  q = q if np.linalg.norm(q) > 0.1 else q + [1, 0, 0, 0]  # Not near 0: any direction will do.
  w, x, y, z = q / np.linalg.norm(q)
  return np.array([
      [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]], np.float32)


@st.composite
def camera_directions(draw, rotation=None) -> np.ndarray:
  """A chief-ray direction R (x, y, -1): camera-frame z is -1, as our rays' directions are."""
  rotation = draw(rotations()) if rotation is None else rotation
  xy = draw(arrays(floats32(-2, 2), (2,)))
  return (rotation @ np.array([xy[0], xy[1], -1.0], np.float32)).astype(np.float32)


@st.composite
def unit_vectors(draw) -> np.ndarray:
  v = draw(arrays(floats32(-1, 1), (3,))).astype(np.float64)
  v = v if np.linalg.norm(v) > 0.1 else v + [1, 0, 0]
  return (v / np.linalg.norm(v)).astype(np.float32)


@st.composite
def sorted_depths(draw, n: int, lo: float, hi: float) -> np.ndarray:
  """n sorted depths in {0} U [lo, hi] (repeats allowed: empty sections)."""
  return np.sort(draw(arrays(magnitudes(lo, hi), (n,))))


# ----------------------------------------------------------------------------------------------
# Checking.


def values_and_grads(fn):
  """jit of args -> (fn(*args), the gradients w.r.t. every arg of the sum of all fn's outputs)."""
  def total(*args):
    out = fn(*args)
    return sum(jnp.sum(leaf) for leaf in jax.tree_util.tree_leaves(out)), out

  def both(*args):
    grads, out = jax.grad(total, argnums=tuple(range(len(args))), has_aux=True)(*args)
    return out, grads
  return jax.jit(both)


def assert_finite(tree, what: str, inputs) -> None:
  for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
    leaf = np.asarray(leaf)
    assert np.all(np.isfinite(leaf)), (
        f'{what}{jax.tree_util.keystr(path)} is not finite: {leaf}\ninputs: {inputs}')


def check_finite(fn, inputs: tuple):
  """Runs `fn` (from values_and_grads) on inputs, asserts its outputs and gradients are finite,
  and returns the outputs."""
  out, grads = fn(*inputs)
  assert_finite(out, 'output', inputs)
  assert_finite(grads, 'gradient', inputs)
  return out


def sweeps(strategy: st.SearchStrategy, check):
  """Two tests of `check(example)` over `strategy`: a fixed-seed QUICK sweep for the default suite
  and a random STRESS sweep marked `stress`."""
  given = hypothesis.given(strategy)
  return QUICK(given(check)), pytest.mark.stress(STRESS(given(check)))


# ----------------------------------------------------------------------------------------------
# Conical frustums (render.cast_rays): t from 1e-6 to 1e6 (and 0), radii from 1e-9 to 1e2.


@st.composite
def frustum_rays(draw):
  tdist = draw(sorted_depths(NUM_SECTIONS + 1, 1e-6, 1e6))
  origin = draw(arrays(floats32(-1e3, 1e3), (3,)))
  direction = draw(camera_directions())
  radius = draw(arrays(magnitudes(1e-9, 1e2, zero=False), (1,)))
  return tdist, origin, direction, radius


_cast_rays = values_and_grads(render.cast_rays)


def _check_frustums(inputs):
  check_finite(_cast_rays, inputs)


test_frustum_gaussians_are_finite, test_frustum_gaussians_are_finite_stress = sweeps(
    frustum_rays(), _check_frustums)


# ----------------------------------------------------------------------------------------------
# Integrated positional encoding (coord.integrated_pos_enc): variances from 1e-12 to 1e12 (and 0).

_ipe = values_and_grads(functools.partial(coord.integrated_pos_enc, min_deg=0, max_deg=16))


def _check_ipe(inputs):
  features = check_finite(_ipe, inputs)
  assert np.all(np.abs(np.asarray(features)) <= 1 + 1e-6), inputs


test_integrated_pos_enc_is_finite, test_integrated_pos_enc_is_finite_stress = sweeps(
    st.tuples(arrays(signed(1e-6, 1e4), (3,)), arrays(magnitudes(1e-12, 1e12), (3,))),
    _check_ipe)


# ----------------------------------------------------------------------------------------------
# The scene contraction and its linearised covariance (coord.contract, coord.track_linearize):
# point coordinates from 0 to 1e10.


@st.composite
def gaussians_near_and_far(draw):
  """A mean with coordinates 0 or +-1e-10 to 1e10, and a covariance s M M^T (s from 1e-12 to
  1e12, M in [-1, 1]^(3x3), singular ones included)."""
  mean = draw(arrays(signed(1e-10, 1e10), (3,)))
  m = draw(arrays(floats32(-1, 1), (3, 3)))
  scale = draw(magnitudes(1e-12, 1e12))
  return mean, (scale * (m @ m.T)).astype(np.float32)


def _contract(mean, cov):
  return coord.contract(mean), coord.track_linearize(coord.contract, mean, cov)


_contract_fn = values_and_grads(_contract)


def _check_contraction(inputs):
  contracted, _ = check_finite(_contract_fn, inputs)
  assert np.linalg.norm(np.asarray(contracted)) <= 2 + 1e-5, inputs


test_contraction_is_finite, test_contraction_is_finite_stress = sweeps(
    gaussians_near_and_far(), _check_contraction)


# ----------------------------------------------------------------------------------------------
# The thin lens (ipe_filters): covariance, encoding and perturbed rays; A = 0 or 1e-6 to 1e2, F
# from 1e-4 to 1e6, sections exactly at, just around, before and far beyond F.


@st.composite
def lens_cases(draw):
  focus = draw(magnitudes(1e-4, 1e6, zero=False))
  ratio = st.one_of(st.just(1.0), floats32(1 - 1e-3, 1 + 1e-3), floats32(0, 1),
                    magnitudes(1.0, 1e6, zero=False))
  t_mean = np.array([draw(ratio) for _ in range(NUM_SECTIONS)], np.float32) * np.float32(focus)
  t_var = draw(arrays(magnitudes(1e-12, 1e12), (NUM_SECTIONS,)))
  aperture = draw(magnitudes(1e-6, 1e2))
  rotation = draw(rotations())
  direction = draw(camera_directions(rotation))
  origin = draw(arrays(floats32(-1e3, 1e3), (3,)))
  u = draw(arrays(floats32(-4, 4), (2,)))  # The lens point, in units of A.
  scalar = lambda x: np.array([x], np.float32)
  return (t_mean, t_var, scalar(focus), scalar(aperture), rotation[:, 0], rotation[:, 1],
          origin, direction, u)


def _lens(shape, near, far, t_mean, t_var, focus, aperture, lens_x, lens_y, origin, direction,
          u):
  s2 = ipe_filters.aperture_second_moment(aperture, shape)
  cov = ipe_filters.lens_covariance(t_mean, t_var, focus, s2, lens_x, lens_y)
  features = ipe_filters.encode_lens(focus, aperture, near, far, shape)
  offset = aperture * (u[0] * lens_x + u[1] * lens_y)
  return cov, features, ipe_filters.rays_through_lens(origin, direction, offset, focus)


# Every aperture shape with three depth ranges: the bundled scene's, a 360 capture's, a tiny one.
_lens_fns = {(shape, near, far): values_and_grads(functools.partial(_lens, shape, near, far))
             for shape in ipe_filters.APERTURE_SHAPES
             for near, far in [(2.0, 6.0), (0.2, 1e6), (1e-3, 1.0)]}


def _check_lens(case):
  key, inputs = case
  cov, _, _ = check_finite(_lens_fns[key], inputs)
  cov = np.asarray(cov)
  t_mean, t_var, focus, aperture = inputs[0], inputs[1], inputs[2][0], inputs[3][0]
  if aperture == 0:  # A pinhole adds nothing, wherever the focus is.
    np.testing.assert_array_equal(cov, 0.0)
  np.testing.assert_array_equal(cov[(t_mean == focus) & (t_var == 0)], 0.0)  # In focus.


test_lens_filter_is_finite, test_lens_filter_is_finite_stress = sweeps(
    st.tuples(st.sampled_from(sorted(_lens_fns)), lens_cases()), _check_lens)


# ----------------------------------------------------------------------------------------------
# SE(3) (se3_blur): exp/log round trips for angles from 0 to pi, and the motion filter's
# covariance, moved rays and encoding for twists with components up to 1e3.


@st.composite
def rotation_angles(draw) -> float:
  """Angles in [0, pi], crowding where the formulas switch regimes: near 0 and near pi."""
  near_pi = magnitudes(1e-7, 0.5).map(lambda e: _f32(np.pi - e))
  return draw(st.one_of(st.just(0.0), st.just(_f32(np.pi)), magnitudes(1e-9, 0.3),
                        floats32(0, np.pi), near_pi))


@st.composite
def bounded_twists(draw) -> np.ndarray:
  omega = draw(unit_vectors()) * np.float32(draw(rotation_angles()))
  return np.concatenate([omega, draw(arrays(signed(1e-6, 1e3), (3,)))]).astype(np.float32)


def _exp_log(xi):
  transform = se3_blur.se3_exp(xi)
  return transform, se3_blur.se3_log(transform)


_exp_log_fn = values_and_grads(_exp_log)
_se3_exp = jax.jit(se3_blur.se3_exp)


def _check_exp_log(xi):
  transform, log = check_finite(_exp_log_fn, (xi,))
  # exp(log(T)) == T: the logarithm found a twist of the same motion.
  np.testing.assert_allclose(np.asarray(_se3_exp(log)), np.asarray(transform),
                             atol=1e-4 * (1 + np.abs(xi[3:]).max()))


test_se3_exp_log_is_finite, test_se3_exp_log_is_finite_stress = sweeps(
    bounded_twists(), _check_exp_log)


@st.composite
def motion_cases(draw):
  """A camera (rotation vector, centre), sample points up to 1e6 away in its frame, a twist with
  components 0 or +-1e-6 to 1e3 (any angle), an exposure time and a pixel's direction."""
  omega0 = draw(arrays(floats32(-np.pi, np.pi), (3,)))
  origin = draw(arrays(floats32(-1e3, 1e3), (3,)))
  points = draw(arrays(signed(1e-6, 1e6), (NUM_SECTIONS, 3)))
  xi = draw(arrays(signed(1e-6, 1e3), (6,)))
  s = np.array([draw(floats32(-0.5, 0.5))], np.float32)
  xy = draw(arrays(floats32(-2, 2), (2,)))
  return omega0, origin, points, xi, s, xy


def _motion(omega0, origin, points, xi, s, xy):
  rotation = se3_blur.so3_exp(omega0)
  p_cam = se3_blur.world_to_camera_points(origin + points @ rotation.T, rotation, origin)
  cov = se3_blur.motion_covariance(p_cam, rotation,
                                   se3_blur.constant_velocity_twist_covariance(xi))
  rank_one = se3_blur.constant_velocity_motion_covariance(origin + points @ rotation.T, rotation,
                                                          origin, xi)
  direction = rotation @ jnp.concatenate([xy, -jnp.ones(1)])
  moved = se3_blur.move_rays(origin, direction, rotation, xi, s)
  pose = se3_blur.apply_camera_motion(jnp.concatenate([rotation, origin[:, None]], -1), xi, s[0])
  features = se3_blur.encode_motion(xi, rotation_scale=0.06, translation_scale=0.3)
  return cov, rank_one, moved, pose, features


_motion_fn = values_and_grads(_motion)


def _check_motion(inputs):
  check_finite(_motion_fn, inputs)


test_motion_filter_is_finite, test_motion_filter_is_finite_stress = sweeps(
    motion_cases(), _check_motion)


# ----------------------------------------------------------------------------------------------
# Volume rendering (render.compute_alpha_weights, render.volumetric_rendering): densities 0 or
# 1e-6 to 1e10, sections from 1e-6 to 1e6 (empty ones included).


@st.composite
def volume_cases(draw):
  density = draw(arrays(magnitudes(1e-6, 1e10), (NUM_SECTIONS,)))
  tdist = draw(sorted_depths(NUM_SECTIONS + 1, 1e-6, 1e6))
  direction = draw(camera_directions())
  rgbs = draw(arrays(floats32(-1e-3, 1 + 1e-3), (NUM_SECTIONS, 3)))  # The MLP's padded range.
  background = draw(arrays(floats32(0, 1), (3,)))
  return density, tdist, direction, rgbs, background


def _volume(density, tdist, direction, rgbs, background):
  weights = render.compute_alpha_weights(density, tdist, direction)
  return weights, render.volumetric_rendering(rgbs, weights, tdist, background)


_volume_fn = values_and_grads(_volume)


def _check_volume(inputs):
  weights, _ = check_finite(_volume_fn, inputs)
  weights = np.asarray(weights)
  assert np.all(weights >= 0) and weights.sum() <= 1 + 1e-5, (weights, inputs)


test_volume_rendering_is_finite, test_volume_rendering_is_finite_stress = sweeps(
    volume_cases(), _check_volume)


# The occupancy variant (Model.nerf_opacity = 'occupancy'): the NeRF's raw outputs from -3e38 to
# 3e38 through its activation log(1 - sigmoid(raw)), then render.compute_occupancy_weights.


@st.composite
def occupancy_cases(draw):
  raw = draw(arrays(st.one_of(floats32(-1e6, 1e6), st.sampled_from([-3e38, 0.0, 3e38])),
                    (NUM_SECTIONS,)))
  tdist = draw(sorted_depths(NUM_SECTIONS + 1, 1e-6, 1e6))
  rgbs = draw(arrays(floats32(-1e-3, 1 + 1e-3), (NUM_SECTIONS, 3)))
  background = draw(arrays(floats32(0, 1), (3,)))
  return raw, tdist, rgbs, background


def _occupancy_volume(raw, tdist, rgbs, background):
  weights = render.compute_occupancy_weights(jax.nn.log_sigmoid(-raw))
  return weights, render.volumetric_rendering(rgbs, weights, tdist, background)


_occupancy_volume_fn = values_and_grads(_occupancy_volume)


def _check_occupancy_volume(inputs):
  weights, _ = check_finite(_occupancy_volume_fn, inputs)
  weights = np.asarray(weights)
  assert np.all(weights >= 0) and weights.sum() <= 1 + 1e-5, (weights, inputs)


test_occupancy_rendering_is_finite, test_occupancy_rendering_is_finite_stress = sweeps(
    occupancy_cases(), _check_occupancy_volume)


# ----------------------------------------------------------------------------------------------
# Proposal resampling and the proposal losses (stepfun), on histograms with empty intervals,
# empty rows and weights down to 1e-30.


@st.composite
def histogram_cases(draw):
  """Endpoints in [0, 1] (repeats: empty intervals), logits (-inf: empty; every logit of a row can
  be -inf, an empty proposal), weights and an envelope."""
  def endpoints():
    inner = draw(arrays(st.one_of(floats32(0, 1), st.sampled_from([0.0, 0.5, 1.0])),
                        (NUM_SECTIONS - 1,)))
    return np.concatenate([[0.0], np.sort(inner), [1.0]]).astype(np.float32)
  logits = draw(arrays(st.one_of(st.just(-np.inf), floats32(-1e4, 1e2)), (NUM_SECTIONS,)))
  weights = draw(arrays(magnitudes(1e-30, 1.0), (NUM_SECTIONS,)))
  weights = (weights / max(1.0, float(weights.sum()))).astype(np.float32)
  envelope = draw(arrays(magnitudes(1e-30, 1.0), (NUM_SECTIONS,)))
  return endpoints(), logits, weights, endpoints(), envelope


def _histograms(t, logits, weights, t_env, w_env):
  jittered = stepfun.sample_intervals(jax.random.PRNGKey(0), t, logits, 2 * NUM_SECTIONS)
  centres = stepfun.sample_intervals(None, t, logits, 2 * NUM_SECTIONS)
  return (jittered, centres, stepfun.lossfun_outer(t, weights, t_env, w_env),
          stepfun.lossfun_distortion(t, weights))


_histograms_fn = values_and_grads(_histograms)


def _check_histograms(inputs):
  jittered, centres, _, _ = check_finite(_histograms_fn, inputs)
  for samples in (np.asarray(jittered), np.asarray(centres)):
    assert np.all(np.diff(samples) >= 0) and 0 <= samples[0] and samples[-1] <= 1, samples


test_proposal_resampling_is_finite, test_proposal_resampling_is_finite_stress = sweeps(
    histogram_cases(), _check_histograms)


# ----------------------------------------------------------------------------------------------
# The filtered maximum-likelihood loss (losses.filtered_mle_loss) and the colour loss: all-black
# batches, one-hot pixels, predictions at exactly 0.

_BATCH = 8


@st.composite
def colour_batches(draw, rendered: bool) -> np.ndarray:
  """[B, 3] linear colours: all black, one-hot (one channel of one pixel lit), or random with
  exact zeros; rendered colours span the MLP's padded range [-1e-3, 1 + 1e-3]."""
  kind = draw(st.sampled_from(['black', 'one_hot', 'random']))
  batch = np.zeros((_BATCH, 3), np.float32)
  if kind == 'one_hot':
    batch[draw(st.integers(0, _BATCH - 1)), draw(st.integers(0, 2))] = draw(
        magnitudes(1e-6, 1.0, zero=False))
  elif kind == 'random':
    lo, hi = (-1e-3, 1 + 1e-3) if rendered else (0.0, 1.0)
    batch = draw(arrays(st.one_of(st.just(0.0), floats32(lo, hi), magnitudes(1e-9, 1e-3)),
                        (_BATCH, 3)))
  return batch


def _colour_losses(rendered, target):
  return (losses.filtered_mle_loss(rendered, target),
          losses.rgb_loss(rendered, target, 'srgb'), losses.rgb_loss(rendered, target, 'linear'))


_losses_fn = values_and_grads(_colour_losses)


def _check_losses(inputs):
  check_finite(_losses_fn, inputs)


test_filtered_mle_loss_is_finite, test_filtered_mle_loss_is_finite_stress = sweeps(
    st.tuples(colour_batches(rendered=True), colour_batches(rendered=False)), _check_losses)


# ----------------------------------------------------------------------------------------------
# Grid encoding (grid_encoding.encode, both attenuations): means anywhere (also outside the unit
# cube), covariances from streaks of 0 or 1e-6 to 1e3 plus isotropic parts of 0 or 1e-12 to 1e6
# (zero, rank one, rank two, full, and far wider than the cube).


_GRID_RESOLUTIONS = (4, 16, 64)


@st.composite
def grid_cases(draw):
  mean = draw(arrays(signed(1e-6, 1e3), (3,)))
  streak_a = draw(arrays(signed(1e-6, 1e3), (3,)))
  streak_b = draw(arrays(signed(1e-6, 1e3), (3,)))
  iso = draw(magnitudes(1e-12, 1e6))
  cov = (np.outer(streak_a, streak_a) + np.outer(streak_b, streak_b) + iso * np.eye(3))
  return mean, cov.astype(np.float32)


def _grid(tables, mean, cov):
  return tuple(grid_encoding.encode(tables, mean[None], cov[None], _GRID_RESOLUTIONS, 6, mode)
               for mode in grid_encoding.ATTENUATIONS)


_grid_fn = values_and_grads(_grid)
_GRID_TABLES = [jnp.asarray(np.random.default_rng(0).normal(size=(n, 2)).astype(np.float32))
                for n in grid_encoding.level_table_sizes(_GRID_RESOLUTIONS, 2**10)]


def _check_grid(inputs):
  mean, cov = inputs
  isotropic, residual = check_finite(_grid_fn, (_GRID_TABLES, mean, cov))
  bound = max(float(jnp.abs(t).max()) for t in _GRID_TABLES)  # Averages of trilinear lookups.
  assert np.all(np.abs(np.asarray(residual)) <= bound * (1 + 1e-5))
  assert np.all(np.abs(np.asarray(isotropic)) <= bound * (1 + 1e-5))


test_grid_encoding_is_finite, test_grid_encoding_is_finite_stress = sweeps(
    grid_cases(), _check_grid)
