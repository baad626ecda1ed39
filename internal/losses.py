"""Training losses. Pure functions of arrays.

Colours are linear radiance [..., 3]. `renderings` is the list of per-level dicts that
`models.Model` returns (proposal levels first, NeRF last).
"""

import jax
import jax.numpy as jnp

from internal import image
from internal import stepfun


def rgb_loss(rendered: jax.Array, target: jax.Array, space: str) -> jax.Array:
  """Mean squared error of colours, in 'srgb' (what PSNR judges) or 'linear' radiance."""
  if space == 'srgb':
    rendered, target = image.linear_to_srgb(rendered), image.linear_to_srgb(target)
  elif space != 'linear':
    raise ValueError(f'unknown loss space {space!r}; expected "srgb" or "linear"')
  return jnp.mean((rendered - target)**2)


def filtered_mle_loss(rendered: jax.Array, target: jax.Array, min_rendered: float = 1e-6
                      ) -> jax.Array:
  """The filtered maximum-likelihood loss of DESIGN.md section 2, over a batch.

  `mean(-gt * log(pred)) / mean(gt) + log(mean(pred)) + (mean(pred) - mean(gt))^2`, means over
  rays and channels, `pred` rendered at the kernel-perturbed rays. The first two terms are the
  negative log-likelihood of the samples under `pred` read as a density (optimum: pred
  proportional to the normalised convolution gt * k); the third pins the overall scale.

  Args:
    rendered: [B, 3] linear RGB at the perturbed rays.
    target: [B, 3] linear RGB of the unperturbed training pixels (non-negative).
    min_rendered: `pred` is clipped from below before the log.

  Returns:
    A scalar; finite for an all-black batch (its mean is never divided by).
  """
  gt_mean = jnp.mean(target)
  # The mean is of the unclipped prediction: clipping it too would add min_rendered per dark
  # ray and bias the scale of sparse, dark batches. Clip only inside the logs.
  pred_mean = jnp.mean(rendered)
  nll = (jnp.mean(-target * jnp.log(jnp.maximum(rendered, min_rendered)))
         / jnp.maximum(gt_mean, min_rendered))
  return nll + jnp.log(jnp.maximum(pred_mean, min_rendered)) + (pred_mean - gt_mean)**2


def interlevel_loss(renderings: list[dict[str, jax.Array]]) -> jax.Array:
  """Proposal supervision: each proposal histogram must bound the NeRF's weights from above.

  The NeRF's weights are a fixed target (no gradient), so this trains only the proposal MLP.
  """
  sdist = jax.lax.stop_gradient(renderings[-1]['sdist'])
  weights = jax.lax.stop_gradient(renderings[-1]['weights'])
  losses = [jnp.mean(stepfun.lossfun_outer(sdist, weights, r['sdist'], r['weights']))
            for r in renderings[:-1]]
  return sum(losses, jnp.zeros(()))


def distortion_loss(renderings: list[dict[str, jax.Array]],
                    ray_mask: jax.Array | None = None) -> jax.Array:
  """Mip-NeRF 360's distortion loss on the NeRF level, in normalised distance s: the mean over
  rays, where a ray outside `ray_mask` ([R] bool, None: every ray) counts as zero."""
  per_ray = stepfun.lossfun_distortion(renderings[-1]['sdist'], renderings[-1]['weights'])
  return jnp.mean(per_ray if ray_mask is None else jnp.where(ray_mask, per_ray, 0.0))
