"""Rendering a split's views and scoring them (DESIGN.md section 7: 8-bit sRGB PSNR and SSIM)."""

import time
from typing import Callable, Iterator

import cv2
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


# A render time is one sample of a noisy machine: after the scored views, the last view is
# rendered again, timed and not scored, until there are this many timings after compilation or
# they add up to this many seconds (a slow method is not repeated for long).
MIN_TIMINGS = 3
MIN_TIMING_SECONDS = 2.0


def time_and_score(
    render_fn: Callable[[camera_utils.Rays], dict], views: list[camera_utils.Rays],
    references: list[np.ndarray], chunk_size: int,
    finish: Callable[[dict, int], np.ndarray] | None = None,
    renders: list | None = None,
    yardstick: Callable[[], float] | None = None) -> dict[str, float]:
  """Renders views, scores them against references and times them.

  Args:
    render_fn: chunk renderer (see models.render_image).
    views: rays [H, W, ...] per view.
    references: linear RGB [H, W, 3] per view.
    chunk_size: rays per render_fn call.
    finish: optional post-process (rendering, view index) -> linear RGB [H, W, 3], timed as
      part of the render; by default the rendering's 'rgb'.
    renders: if given, each view's scored linear RGB [H, W, 3] is appended to it (for figures
      of exactly what was scored).
    yardstick: optional, already compiled reference job returning the seconds it took (e.g.
      a sharp render of the same model), run after every render, so that each timing is read
      against the yardstick timed just before and just after it: methods timed minutes apart
      on a machine whose speed drifts compare by their ratios to it, not by their seconds.

  Returns:
    Mean 'psnr' and 'ssim' over the views, each view's 'psnr_per_view', and the median
    'seconds_per_image' over the renders after the first (whose time includes compilation):
    the views after the first and repeats of the last view (`MIN_TIMINGS`,
    `MIN_TIMING_SECONDS`); 'timed_renders', how many renders that median is over. With a
    yardstick also 'yardstick_ratio', the median over those renders of their seconds over the
    mean of the yardstick's seconds on either side, and 'yardstick_seconds', the median of
    the yardstick's own timings.
  """
  def timed_render(rays, index):
    rgb, elapsed = _timed_render(render_fn, rays, chunk_size, finish, index)
    if yardstick is not None:
      yardstick_seconds.append(yardstick())
    return rgb, elapsed

  metrics, seconds, yardstick_seconds = [], [], []
  for index, (rays, reference) in enumerate(zip(views, references)):
    rgb, elapsed = timed_render(rays, index)
    seconds.append(elapsed)
    metrics.append(image_metrics(rgb, reference))
    if renders is not None:
      renders.append(np.asarray(rgb))
  timings = seconds[1:]
  while len(timings) < MIN_TIMINGS and sum(timings) < MIN_TIMING_SECONDS:
    timings.append(timed_render(views[-1], len(views) - 1)[1])
  scores = {'psnr': float(np.mean([m['psnr'] for m in metrics])),
            'ssim': float(np.mean([m['ssim'] for m in metrics])),
            'psnr_per_view': [float(m['psnr']) for m in metrics],
            'seconds_per_image': float(np.median(timings)),
            'timed_renders': len(timings)}
  if yardstick is not None:
    # Timing i is of render i + 1; yardstick_seconds[k] was taken right after render k.
    around = 0.5 * (np.array(yardstick_seconds[:-1]) + np.array(yardstick_seconds[1:]))
    scores['yardstick_ratio'] = float(np.median(np.array(timings) / around))
    scores['yardstick_seconds'] = float(np.median(yardstick_seconds))
  return scores


def _timed_render(render_fn: Callable[[camera_utils.Rays], dict], rays: camera_utils.Rays,
                  chunk_size: int, finish: Callable[[dict, int], np.ndarray] | None = None,
                  index: int = 0) -> tuple[np.ndarray, float]:
  """A view's linear RGB (the rendering's 'rgb', or `finish(rendering, index)`) and the seconds
  that rendering and finishing took."""
  start = time.perf_counter()
  out = models.render_image(render_fn, rays, chunk_size)
  rgb = out['rgb'] if finish is None else finish(out, index)
  return rgb, time.perf_counter() - start


# Rounds of `interleaved_time_ratio`: enough for its median to sit still on a noisy machine.
RATIO_ROUNDS = 7


def interleaved_time_ratio(
    render_a: Callable[[camera_utils.Rays], dict], rays_a: camera_utils.Rays,
    render_b: Callable[[camera_utils.Rays], dict], rays_b: camera_utils.Rays,
    chunk_size: int, rounds: int = RATIO_ROUNDS) -> dict[str, float]:
  """How long render A takes against render B, the two alternating on the same machine.

  Each is rendered once to compile, then A and B take turns for `rounds` rounds, so a slow
  spell of the machine falls on both; 'ratio' is the median over rounds of t_A / t_B, and
  'seconds_a' / 'seconds_b' the medians of each. (Taken minutes apart, the ratio of one
  model's one-evaluation and sharp renders read 1.02 in one run and 1.16 in another here.)
  """
  render_seconds(render_a, rays_a, chunk_size)
  render_seconds(render_b, rays_b, chunk_size)
  return alternating_ratio(lambda: render_seconds(render_a, rays_a, chunk_size),
                           lambda: render_seconds(render_b, rays_b, chunk_size), rounds)


def render_seconds(render_fn: Callable[[camera_utils.Rays], dict], rays: camera_utils.Rays,
                   chunk_size: int) -> float:
  """The seconds one render of a view [H, W, ...] takes (the caller compiles it first)."""
  return _timed_render(render_fn, rays, chunk_size)[1]


def alternating_ratio(seconds_a: Callable[[], float], seconds_b: Callable[[], float],
                      rounds: int) -> dict:
  """Times A and B in turn for `rounds` rounds (each call returns the seconds it measured):
  'ratio', the median over rounds of t_A / t_B; 'ratio_per_round'; 'seconds_a' / 'seconds_b',
  the medians of each; 'rounds'."""
  times = np.array([(seconds_a(), seconds_b()) for _ in range(rounds)])
  ratios = times[:, 0] / times[:, 1]
  return {'ratio': float(np.median(ratios)), 'ratio_per_round': ratios.tolist(),
          'seconds_a': float(np.median(times[:, 0])), 'seconds_b': float(np.median(times[:, 1])),
          'rounds': rounds}


def depth_edge_mask(depth: np.ndarray, acc: np.ndarray, radius_px: int,
                    relative_jump: float, background_depth: float) -> np.ndarray:
  """Pixels whose blur footprint spans a depth edge: [H, W] bool.

  Args:
    depth: [H, W] rendered depth of the visible surface (any units).
    acc: [H, W] rendered opacity; pixels under 0.5 are background, at `background_depth`.
    radius_px: the footprint, a disk of this radius (pixels) around each pixel.
    relative_jump: a pixel is on an edge if the depth within its footprint varies by more than
      this fraction of its own depth (0.12: a jump from 4 to 4.5 units).
    background_depth: the depth given to background pixels (beyond the scene's far bound).
  """
  depth = np.where(np.asarray(acc) >= 0.5, np.asarray(depth), background_depth).astype(np.float32)
  disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
  spread = cv2.dilate(depth, disk) - cv2.erode(depth, disk)
  return spread > relative_jump * depth


def masked_psnr(rendered_linear: np.ndarray, reference_linear: np.ndarray,
                mask: np.ndarray) -> float:
  """PSNR (dB, 8-bit sRGB like `image_metrics`) over the pixels of a bool mask [..., H, W] of
  images [..., H, W, 3] (the error pooled over all of them); nan if the mask is empty."""
  if not np.any(mask):
    return float('nan')
  return image.psnr(image.quantize_srgb(rendered_linear)[mask],
                    image.quantize_srgb(reference_linear)[mask])
