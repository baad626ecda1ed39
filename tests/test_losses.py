"""Tests of `losses.filtered_mle_loss`, the filtered maximum-likelihood loss (DESIGN.md section 2).

Notation: `gt` the linear-RGB target of a batch of rays [B, 3], `pred` the rendered colour at the
kernel-perturbed rays, means over rays and channels. With the identity kernel the loss is minimised
at pred = gt; with a kernel k it is minimised at the normalised convolution of gt with k.
"""

import cv2
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
import skimage.data

from internal import coord
from internal import image
from internal import losses
from internal import stepfun


def random_target(seed: int, rays: int = 256, black_fraction: float = 0.0) -> np.ndarray:
  """[rays, 3] linear RGB in [0.01, 1], a `black_fraction` of its entries exactly zero."""
  rng = np.random.default_rng(seed)
  target = rng.uniform(0.01, 1.0, (rays, 3))
  target[rng.random((rays, 3)) < black_fraction] = 0.0
  return target.astype(np.float32)


def one_hot_target(rays: int = 1024) -> np.ndarray:
  """One bright ray (white) in an otherwise black batch."""
  target = np.zeros((rays, 3), np.float32)
  target[0] = 1.0
  return target


TARGETS = {
    'black': lambda: np.zeros((256, 3), np.float32),
    'one_hot': one_hot_target,
    'random': lambda: random_target(0),
}
PREDICTIONS = {
    'zeros': lambda shape: np.zeros(shape, np.float32),
    'random': lambda shape: np.random.default_rng(1).uniform(0.0, 1.0, shape).astype(np.float32),
}


@pytest.mark.parametrize('pred_name', sorted(PREDICTIONS))
@pytest.mark.parametrize('target_name', sorted(TARGETS))
def test_loss_and_its_gradient_are_finite(target_name, pred_name):
  target = TARGETS[target_name]()
  pred = PREDICTIONS[pred_name](target.shape)
  loss, grad = jax.value_and_grad(losses.filtered_mle_loss)(jnp.asarray(pred), target)
  assert loss.shape == ()
  assert np.isfinite(loss)
  assert grad.shape == pred.shape
  assert np.all(np.isfinite(grad))


def test_gradient_vanishes_where_prediction_equals_target():
  target = jnp.asarray(random_target(0))
  grad_fn = jax.grad(losses.filtered_mle_loss)
  grad_at_target = grad_fn(target, target)
  grad_nearby = grad_fn(target * np.random.default_rng(2).uniform(0.8, 1.2, target.shape), target)
  assert np.abs(grad_at_target).max() < 1e-4 * np.abs(grad_nearby).max()


@pytest.mark.parametrize('black_fraction', [0.0, 0.3])
def test_adam_on_log_prediction_converges_to_the_target(black_fraction):
  """Free prediction vector, identity kernel: the minimiser over pred is gt itself."""
  target = jnp.asarray(random_target(3, black_fraction=black_fraction))
  steps = 3000
  # b2 = 0.99: the gradients of the black entries shrink with pred; Adam's default b2 = 0.999
  # remembers their early size for too long and stalls them (the optimiser's limit, not the loss's).
  optimizer = optax.adam(optax.exponential_decay(5e-2, steps, 1e-2), b2=0.99)
  # Start from a constant prediction, far from the target in shape and scale.
  log_pred = jnp.full(target.shape, jnp.log(0.05))

  def step(carry, _):
    log_pred, state = carry
    grad = jax.grad(lambda p: losses.filtered_mle_loss(jnp.exp(p), target))(log_pred)
    updates, state = optimizer.update(grad, state)
    return (optax.apply_updates(log_pred, updates), state), None

  (log_pred, _), _ = jax.jit(lambda c: jax.lax.scan(step, c, None, steps))(
      (log_pred, optimizer.init(log_pred)))
  pred = np.exp(np.asarray(log_pred))
  lit = np.asarray(target) > 0
  np.testing.assert_allclose(pred[lit], np.asarray(target)[lit], rtol=1e-3)
  # Black targets are driven down to (about) the floor that the loss clips pred to.
  assert np.all(pred[~lit] < 1e-4)


SCALES = np.geomspace(0.25, 4.0, 81)  # Symmetric in log scale: the middle entry is c = 1.


def scaled_losses(target: np.ndarray) -> np.ndarray:
  """The loss of pred = c * gt for each c in SCALES."""
  scales = jnp.asarray(SCALES, jnp.float32)
  return np.asarray(jax.vmap(lambda c: losses.filtered_mle_loss(c * target, target))(scales))


@pytest.mark.parametrize('seed', range(3))
def test_loss_of_scaled_target_is_minimised_at_scale_one(seed):
  target = random_target(seed, black_fraction=0.2)
  values = scaled_losses(target)
  assert SCALES[np.argmin(values)] == pytest.approx(1.0)
  # Decreasing towards c = 1 from below, increasing after it: one minimum, no plateau.
  middle = len(SCALES) // 2
  assert np.all(np.diff(values[:middle + 1]) < 0)
  assert np.all(np.diff(values[middle:]) > 0)


def test_only_the_third_term_depends_on_the_scale():
  """For gt > 0 the likelihood terms are scale-invariant: L(c gt) - L(gt) = (c - 1)^2 mean(gt)^2."""
  target = random_target(4)
  values = scaled_losses(target)
  expected = (SCALES - 1.0)**2 * np.mean(target, dtype=np.float64)**2
  np.testing.assert_allclose(values - values[len(SCALES) // 2], expected, rtol=1e-3, atol=1e-5)


def test_dark_sparse_batch_keeps_the_likelihood_scale_invariant():
  # One lit ray in 1024: the likelihood terms must not depend on the scale c at all (clipping
  # black rays inside mean(pred) once made the optimum c ~ 25). What remains is the weak scale
  # pin (c - 1)^2 mean(gt)^2, here at the level of float32 rounding of the loss (~1e-6).
  target = one_hot_target()
  values = scaled_losses(target)
  expected = (SCALES - 1.0)**2 * np.mean(target, dtype=np.float64)**2
  np.testing.assert_allclose(values - values[len(SCALES) // 2], expected, atol=3e-6)


# The image-field test: a 2-D neural field trained with the filtered loss learns the blurred image.
FIELD_SIZE = 64  # Pixels per side.
FIELD_SIGMA = 2.0  # Kernel standard deviation, pixels.
FIELD_STEPS = 2000
FIELD_BATCH = 2048  # Pixels per step.
FIELD_BANDS = 7  # Octaves 2^0 .. 2^6: the highest is 0.5 cycles/pixel, the grid's Nyquist limit.


def astronaut_linear(size: int) -> np.ndarray:
  """skimage's astronaut, area-downsampled to [size, size, 3] and sRGB-decoded to linear RGB."""
  srgb = cv2.resize(skimage.data.astronaut(), (size, size), interpolation=cv2.INTER_AREA)
  return image.srgb_to_linear(srgb / 255.0).astype(np.float32)


class ImageField(nn.Module):
  """pred(y): positional encoding of continuous pixel coordinates y -> ReLU MLP -> softplus RGB.

  y = (row, column) in pixels, pixel centres at integers. Coordinates are mapped to
  u in (-1, 1) over the image and encoded at u * pi / 2, so even the lowest octave is not periodic
  over the image and its margin (perturbed coordinates fall up to a few sigma outside).
  """
  size: int
  bands: int
  width: int = 64
  depth: int = 3

  @nn.compact
  def __call__(self, y: jax.Array) -> jax.Array:
    u = (y + 0.5) / self.size * 2.0 - 1.0
    h = coord.pos_enc(u * (jnp.pi / 2), 0, self.bands)
    for _ in range(self.depth):
      h = nn.relu(nn.Dense(self.width)(h))
    return nn.softplus(nn.Dense(3)(h))


def train_filtered_field(gt: np.ndarray, sigma: float, steps: int, batch: int, bands: int,
                         seed: int = 0) -> np.ndarray:
  """Fits an `ImageField` with the filtered loss under a N(0, sigma^2 I2) kernel; returns pred
  evaluated on the pixel grid, [H, W, 3]."""
  size = gt.shape[0]
  field = ImageField(size=size, bands=bands)
  init_key, train_key = jax.random.split(jax.random.PRNGKey(seed))
  params = field.init(init_key, jnp.zeros((1, 2)))
  optimizer = optax.adam(optax.exponential_decay(1e-2, steps, 1e-2))
  gt = jnp.asarray(gt)

  def step(carry, key):
    params, state = carry
    pixel_key, kernel_key = jax.random.split(key)
    x = jax.random.randint(pixel_key, (batch, 2), 0, size)  # Training pixels, uniformly.
    y = x + sigma * jax.random.normal(kernel_key, (batch, 2))  # Perturbed, continuous.
    target = gt[x[:, 0], x[:, 1]]
    loss, grad = jax.value_and_grad(
        lambda p: losses.filtered_mle_loss(field.apply(p, y), target))(params)
    updates, state = optimizer.update(grad, state)
    return (optax.apply_updates(params, updates), state), loss

  train = jax.jit(lambda carry, key: jax.lax.scan(step, carry, jax.random.split(key, steps)))
  (params, _), _ = train((params, optimizer.init(params)), train_key)
  rows, cols = np.meshgrid(np.arange(size), np.arange(size), indexing='ij')
  grid = np.stack([rows, cols], -1).reshape(-1, 2).astype(np.float32)
  return np.asarray(field.apply(params, grid)).reshape(gt.shape)


def normalised_gaussian_blur(signal: np.ndarray, sigma: float) -> np.ndarray:
  """sum_x gt(x) k(y - x) / sum_x k(y - x) over the image's pixels x, at every pixel y."""
  def blur(a):
    return cv2.GaussianBlur(a, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)  # Zero outside.
  return blur(signal) / blur(np.ones_like(signal))


def test_filtered_loss_optimum_is_the_gaussian_blur_of_a_photograph():
  """The loss's optimum is the normalised convolution of the signal with the kernel.

  With x uniform over the N pixels and y = x + v, v ~ k, the batch means tend to expectations:
  the loss is -int q log pred + log int u pred (+ the scale term), with q(y) = sum_x gt(x) k(y - x)
  / (N mean(gt)) the gt-weighted density of y and u(y) = sum_x k(y - x) / N its density. It is
  minimised by pred proportional to q / u, i.e. the normalised convolution above, and the scale
  term makes the factor 1. Away from the borders u is constant and this is the plain Gaussian
  blur; at the borders the kernel is renormalised over the image (not reflected), so the whole
  image is compared, no crop. PSNR on 8-bit sRGB images (DESIGN.md section 7).
  """
  gt = astronaut_linear(FIELD_SIZE)
  pred = train_filtered_field(gt, FIELD_SIGMA, FIELD_STEPS, FIELD_BATCH, FIELD_BANDS)
  blurred = normalised_gaussian_blur(gt, FIELD_SIGMA)
  psnr_blurred = image.psnr(image.quantize_srgb(pred), image.quantize_srgb(blurred))
  psnr_sharp = image.psnr(image.quantize_srgb(pred), image.quantize_srgb(gt))
  assert psnr_blurred >= 30.0, (psnr_blurred, psnr_sharp)
  # The field learned the blur, not the image: the unblurred photograph is far from it ...
  assert psnr_sharp < psnr_blurred - 10.0, (psnr_blurred, psnr_sharp)
  # ... and the blur of the kernel's width: blurs 20% narrower or 25% wider are farther from it.
  for sigma in (0.8 * FIELD_SIGMA, 1.25 * FIELD_SIGMA):
    psnr_other = image.psnr(image.quantize_srgb(pred),
                            image.quantize_srgb(normalised_gaussian_blur(gt, sigma)))
    assert psnr_other < psnr_blurred - 3.0, (sigma, psnr_other, psnr_blurred)


def test_distortion_loss_counts_rays_outside_the_mask_as_zero():
  rng = np.random.default_rng(2)
  sdist = np.sort(rng.uniform(0, 1, (6, 9)), axis=-1).astype(np.float32)
  weights = rng.uniform(0, 0.2, (6, 8)).astype(np.float32)
  renderings = [{'sdist': sdist, 'weights': weights}]
  per_ray = np.asarray(stepfun.lossfun_distortion(sdist, weights))
  assert np.all(per_ray > 0)
  mask = np.array([True, False, True, True, False, False])
  assert float(losses.distortion_loss(renderings)) == pytest.approx(per_ray.mean(), rel=1e-6)
  assert float(losses.distortion_loss(renderings, mask)) == pytest.approx(
      per_ray[mask].sum() / 6, rel=1e-6)
