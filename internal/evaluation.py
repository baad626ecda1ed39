"""Rendering a split's views and scoring them (DESIGN.md section 7: 8-bit sRGB PSNR and SSIM)."""

from typing import Callable, Iterator

import numpy as np
import tqdm

from internal import camera_utils
from internal import datasets
from internal import image
from internal import models


def render_views(
    render_fn: Callable[[camera_utils.Rays], dict], split: datasets.SceneSplit, chunk_size: int,
    desc: str | None = None) -> Iterator[dict[str, np.ndarray]]:
  """Yields the rendering ('rgb' [H, W, 3] linear, 'depth', 'acc') of each view, in order."""
  for index in tqdm.trange(len(split.names), desc=desc, leave=False, disable=desc is None):
    yield models.render_image(render_fn, split.rays(index), chunk_size)


def image_metrics(rendered_linear: np.ndarray, reference_linear: np.ndarray) -> dict[str, float]:
  """PSNR and SSIM of two linear-RGB images, judged as 8-bit sRGB."""
  rendered, reference = image.quantize_srgb(rendered_linear), image.quantize_srgb(reference_linear)
  return {'psnr': image.psnr(rendered, reference), 'ssim': image.ssim(rendered, reference)}


def evaluate_split(
    render_fn: Callable[[camera_utils.Rays], dict], split: datasets.SceneSplit,
    chunk_size: int, desc: str | None = None) -> dict:
  """Per-view and mean metrics of a split's renders against its images."""
  renders = (out['rgb'] for out in render_views(render_fn, split, chunk_size, desc))
  return score_images(split.names, renders, split.images)


def score_images(names, renders, references) -> dict:
  """{'mean': {psnr, ssim}, 'views': [{name, psnr, ssim}, ...]} of linear-RGB images."""
  per_view = [dict(name=name, **image_metrics(r, g))
              for name, r, g in zip(names, renders, references)]
  means = {k: float(np.mean([v[k] for v in per_view])) for k in ('psnr', 'ssim')}
  return {'mean': means, 'views': per_view}
