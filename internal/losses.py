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


def interlevel_loss(renderings: list[dict[str, jax.Array]]) -> jax.Array:
  """Proposal supervision: each proposal histogram must bound the NeRF's weights from above.

  The NeRF's weights are a fixed target (no gradient), so this trains only the proposal MLP.
  """
  sdist = jax.lax.stop_gradient(renderings[-1]['sdist'])
  weights = jax.lax.stop_gradient(renderings[-1]['weights'])
  losses = [jnp.mean(stepfun.lossfun_outer(sdist, weights, r['sdist'], r['weights']))
            for r in renderings[:-1]]
  return sum(losses, jnp.zeros(()))


def distortion_loss(renderings: list[dict[str, jax.Array]]) -> jax.Array:
  """Mip-NeRF 360's distortion loss on the NeRF level, in normalised distance s."""
  return jnp.mean(stepfun.lossfun_distortion(renderings[-1]['sdist'], renderings[-1]['weights']))
