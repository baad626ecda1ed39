"""Renders a trained model: a split's views or a camera path, sharp, with depth of field and/or
camera motion blur.

  python render.py --gin_configs=configs/dof.gin --split test --out renders/test
  python render.py --gin_configs=configs/dof.gin --focus 3.2 --aperture 0.1 --out renders/dof
  python render.py --gin_configs=configs/dof.gin --focus 3.2 --aperture 0.1 --mc_samples 16 \\
      --out renders/dof_mc16
  python render.py --gin_configs=configs/dof.gin --sweep focus --aperture 0.15 --out renders/sweep
  python render.py --gin_configs=configs/dof.gin --path orbit --n_frames 60 --out renders/orbit
  python render.py --gin_configs=configs/motion.gin --motion 0,0,0,0.16,0.1,0.2 --out renders/mb
  python render.py --gin_configs=configs/motion.gin --sweep motion --motion 0,0,0,0.16,0.1,0.2 \\
      --out renders/sweep_motion

Focus depth F (depth of the in-focus plane along the optical axis) and aperture A (Gaussian: the
per-axis standard deviation of the lens point; disk: the lens radius) are in the dataset's own
world units (for a Blender scene, those of its transforms.json). With a model trained with a lens
filter (configs/dof.gin) a depth-of-field image costs one evaluation per pixel; --mc_samples N
instead averages N lens rays per pixel through the same model's sharp mode (any model). Camera
motion (--motion, a twist per exposure in the camera frame) works the same way with a model
trained with a motion filter (configs/motion.gin), and combines with the lens flags;
--exposure_parts K splits the exposure into K equal parts, each rendered in one evaluation with
its part of the motion, and averages them: K evaluations per pixel, for long streaks;
--aperture_parts K (4 or 9) does the same for a Gaussian aperture: K narrower apertures around K
lens points, each one evaluation, averaged with Gauss-Hermite weights.

Frames are DIR/{index:03d}.png in view (or path, or sweep) order; a path or sweep also gives
DIR/video.mp4, a sweep DIR/contact_sheet.png with the settings labelled. DIR/timing.json holds
seconds_per_image (after compilation, reported apart as compile_seconds), rays_per_second and the
machine.
"""

import argparse
import json
import os
import platform
import sys
import time
from typing import Callable, NamedTuple

import cv2
import jax
import numpy as np
import tqdm

from internal import camera_utils
from internal import cli
from internal import configs
from internal import datasets
from internal import filters
from internal import image
from internal import ipe_filters
from internal import models
from internal import train_utils


def parse_args(argv: list[str]) -> argparse.Namespace:
  parser = cli.ArgumentParser(description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  source = parser.add_mutually_exclusive_group()
  source.add_argument('--split', default=None, help="render this split's views (default: test)")
  source.add_argument('--path', choices=['orbit'], default=None,
                      help='render a camera path around the training cameras')
  parser.add_argument('--n_frames', type=int, default=60, help='frames of a --path or --sweep')
  parser.add_argument('--fps', type=int, default=24, help='frame rate of the mp4')
  parser.add_argument('--focus', type=float, default=None,
                      help='focus depth F, dataset units (default: the middle of the depth range)')
  parser.add_argument('--focus_at', default=None, metavar='X,Y',
                      help='focus on what the sharp model sees at pixel (X, Y) of the first view')
  parser.add_argument('--aperture', type=float, default=0.0,
                      help='aperture A, dataset units (for --sweep aperture: the largest)')
  parser.add_argument('--aperture_shape', choices=ipe_filters.APERTURE_SHAPES, default=None,
                      help="lens shape (default: the model's, else gaussian)")
  parser.add_argument('--motion', default=None, metavar='WX,WY,WZ,VX,VY,VZ',
                      help='camera twist per exposure, camera frame (OpenGL axes), rotation first: '
                      'radians and dataset units; T(s) = T0 exp(s xi^), s in [-1/2, 1/2]')
  parser.add_argument('--mc_samples', type=int, default=0,
                      help='Monte Carlo baseline: average N lens rays / poses per pixel '
                      '(0: one evaluation)')
  parser.add_argument('--exposure_parts', type=int, default=1, metavar='K',
                      help='with --motion: split the exposure into K equal parts, each rendered '
                      'in one evaluation with its part of the motion, and average them (K '
                      'evaluations per pixel; sharper occluder edges on long streaks)')
  parser.add_argument('--aperture_parts', type=int, default=1, metavar='K',
                      help='with --aperture (Gaussian): render the aperture as K = 4 or 9 '
                      'narrower ones around K lens points, each in one evaluation, and average '
                      'them (K evaluations per pixel; sharper occluder edges at large blur)')
  parser.add_argument('--sweep', choices=['focus', 'aperture', 'motion'], default=None,
                      help='render the first view over a range of focus depths, apertures, or '
                      'exposure lengths (motion: the twist scaled from 0 to --motion)')
  parser.add_argument('--seed', type=int, default=0, help='seed of the Monte Carlo lens samples')
  parser.add_argument('--out', required=True, help='output folder')
  args = parser.parse_args(argv)
  if args.n_frames <= 0:
    raise cli.flag_error('--n_frames', f'must be positive, got {args.n_frames}')
  if args.fps <= 0:
    raise cli.flag_error('--fps', f'must be positive, got {args.fps}')
  if args.mc_samples < 0:
    raise cli.flag_error('--mc_samples', f'must be >= 0, got {args.mc_samples}')
  if args.exposure_parts < 1:
    raise cli.flag_error('--exposure_parts', f'must be >= 1, got {args.exposure_parts}')
  if args.exposure_parts > 1 and (args.mc_samples or args.motion is None):
    raise cli.flag_error('--exposure_parts', 'splits the exposure of a --motion rendered in one '
                         'evaluation per part: needs --motion and no --mc_samples')
  if args.aperture_parts not in filters.APERTURE_PART_COUNTS:
    raise cli.flag_error('--aperture_parts', f'must be one of {filters.APERTURE_PART_COUNTS}, '
                         f'got {args.aperture_parts}')
  if args.aperture_parts > 1 and (args.mc_samples or args.aperture <= 0
                                  or args.exposure_parts > 1):
    raise cli.flag_error('--aperture_parts', 'splits the aperture of an --aperture rendered in '
                         'one evaluation per part: needs --aperture > 0, no --mc_samples and no '
                         '--exposure_parts')
  if not np.isfinite(args.aperture) or args.aperture < 0:
    raise cli.flag_error('--aperture', f'must be finite and >= 0, got {args.aperture}')
  if args.focus is not None and not (np.isfinite(args.focus) and args.focus > 0):
    raise cli.flag_error('--focus', f'must be a positive depth, got {args.focus}')
  if args.focus is not None and args.focus_at is not None:
    raise cli.flag_error('--focus_at', 'give --focus or --focus_at, not both')
  if args.sweep and args.path:
    raise cli.flag_error('--sweep', 'sweeps render the first view of a split, not a --path')
  if args.sweep == 'aperture' and args.aperture <= 0:
    raise cli.flag_error('--aperture', 'an aperture sweep needs the largest aperture (> 0)')
  args.twist = parse_twist(args.motion)
  if args.sweep == 'motion' and not np.any(args.twist):
    raise cli.flag_error('--motion',
                         "a motion sweep needs the longest exposure's twist (not zero)")
  return args


def parse_twist(text: str | None) -> np.ndarray:
  """--motion as a [6] twist (zeros when absent)."""
  if text is None:
    return np.zeros(6, np.float32)
  try:
    twist = np.array([float(v) for v in text.split(',')], np.float32)
  except ValueError:
    twist = np.zeros(0)
  if twist.shape != (6,) or not np.all(np.isfinite(twist)):
    raise cli.flag_error('--motion', f'expected six finite numbers WX,WY,WZ,VX,VY,VZ, got {text!r}')
  return twist


def main(argv: list[str]) -> None:
  args = parse_args(argv)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'train' if args.path else (args.split or 'test'))
  model, params, _ = cli.load_trained_model(config, split)
  lens = lens_filter(model, split, args)
  motion = model_filter(model, filters.MotionFilter) or filters.MotionFilter().with_scene(
      split.near, split.far, split.world_scale)
  views = path_rays(split, args.n_frames) if args.path else [
      split.rays(i) for i in range(len(split.names))]
  if args.sweep:
    views = views[:1]

  sharp_fn = train_utils.make_render_fn(model, params)
  focus = resolve_focus(args, split, views[0], sharp_fn, config.render_chunk_size)
  settings = frame_settings(args, split, focus)
  kernels = (((motion, '--motion'),) if np.any(args.twist) else ()) + (
      ((lens, '--aperture'),) if any(s.aperture > 0 for s in settings) else ())
  render_fn = sharp_fn
  if kernels and args.mc_samples:
    render_fn = train_utils.make_monte_carlo_render_fn(
        model, params, tuple(k for k, _ in kernels), args.mc_samples, args.seed)
  for kernel, flag in kernels:
    if not args.mc_samples and kernel not in model.filters:
      raise cli.flag_error(flag, f'this model was trained without a {type(kernel).__name__} '
                           '(see configs/dof.gin, configs/motion.gin), so it cannot render that '
                           'blur in one evaluation; --mc_samples N renders the Monte Carlo '
                           'baseline')
  if args.exposure_parts > 1:
    if model_filter(model, filters.MotionFilter) is None:
      raise cli.flag_error('--exposure_parts', 'this model was trained without a MotionFilter '
                           '(see configs/motion.gin)')
    render_fn = train_utils.make_exposure_parts_render_fn(model, params, args.exposure_parts)
  if args.aperture_parts > 1:
    if lens not in model.filters or lens.aperture_shape != 'gaussian':
      raise cli.flag_error('--aperture_parts', 'needs a model trained with a Gaussian-aperture '
                           'LensFilter (see configs/dof.gin)')
    render_fn = train_utils.make_aperture_parts_render_fn(model, params, args.aperture_parts)

  jobs = [with_motion(with_lens(rays, s.focus, s.aperture, split), s.twist, split)
          for s in settings for rays in views]
  frames, timing = render_all(render_fn, jobs, config.render_chunk_size)
  timing.update(focus=settings[0].focus if len(settings) == 1 else None,
                aperture=settings[0].aperture if len(settings) == 1 else None,
                aperture_shape=lens.aperture_shape, motion=args.twist.tolist(),
                mc_samples=args.mc_samples, exposure_parts=args.exposure_parts,
                aperture_parts=args.aperture_parts,
                evaluations_per_pixel=(max(1, args.mc_samples) * args.exposure_parts
                                       * args.aperture_parts if kernels else 1))
  if args.sweep:  # Each frame's own setting (dataset units).
    timing['frames'] = [{'focus': s.focus, 'aperture': s.aperture, 'motion': s.twist.tolist(),
                         'label': s.label} for s in settings]
  os.makedirs(args.out, exist_ok=True)
  for index, frame in enumerate(frames):
    write_png(os.path.join(args.out, f'{index:03d}.png'), frame)
  if args.path or args.sweep:
    write_mp4(os.path.join(args.out, 'video.mp4'), frames, args.fps)
  if args.sweep:
    labels = [s.label for s in settings]
    write_png(os.path.join(args.out, 'contact_sheet.png'), contact_sheet(frames, labels))
  cli.write_text_atomic(os.path.join(args.out, 'timing.json'), json.dumps(timing, indent=2) + '\n')
  print(f'{len(frames)} frames -> {args.out} ({timing["seconds_per_image"]:.3f} s/image)')


def model_filter(model: models.Model, kind: type):
  """The model's filter of this type, or None."""
  return next((f for f in model.filters if isinstance(f, kind)), None)


def lens_filter(model: models.Model, split: datasets.SceneSplit,
                args: argparse.Namespace) -> filters.LensFilter:
  """The model's lens filter if it has one (its shape must match the flag), else a new one."""
  own = model_filter(model, filters.LensFilter)
  if own:
    if args.aperture_shape and args.aperture_shape != own.aperture_shape and not args.mc_samples:
      raise cli.flag_error('--aperture_shape', f'the model was trained with a '
                           f'{own.aperture_shape} aperture, not {args.aperture_shape}; '
                           'use --mc_samples N for other shapes')
    if not args.aperture_shape or args.aperture_shape == own.aperture_shape:
      return own
  shape = args.aperture_shape or 'gaussian'
  return filters.LensFilter(aperture_shape=shape).with_scene(split.near, split.far,
                                                             split.world_scale)


def resolve_focus(args, split: datasets.SceneSplit, first_view: camera_utils.Rays,
                  sharp_fn, chunk_size: int) -> float:
  """The focus depth F in dataset units: --focus, the depth under --focus_at, or mid-range."""
  if args.focus is not None:
    return args.focus
  if args.focus_at is None:
    return 0.5 * (split.near + split.far) / split.world_scale
  try:
    x, y = (int(v) for v in args.focus_at.split(','))
  except ValueError:
    raise cli.flag_error('--focus_at', f'expected X,Y pixel coordinates, got {args.focus_at!r}')
  height, width = first_view.origins.shape[:2]
  if not (0 <= x < width and 0 <= y < height):
    raise cli.flag_error('--focus_at', f'pixel ({x}, {y}) is outside the {width}x{height} image')
  pixel = jax.tree_util.tree_map(lambda v: v[y:y + 1, x:x + 1], first_view)
  mid_range = 0.5 * (split.near + split.far) / split.world_scale
  sharp = with_lens(pixel, mid_range, 0.0, split)
  depth = float(models.render_image(sharp_fn, sharp, chunk_size)['depth'][0, 0])
  return depth / split.world_scale


class FrameSetting(NamedTuple):
  """One frame's filter settings, dataset units: focus F, aperture A, twist per exposure [6]."""
  focus: float
  aperture: float
  twist: np.ndarray
  label: str


def frame_settings(args, split: datasets.SceneSplit, focus: float) -> list[FrameSetting]:
  """The settings of each frame: one, or a sweep's (--sweep focus / aperture / motion)."""
  if args.sweep == 'focus':
    near, far = split.near / split.world_scale, split.far / split.world_scale
    # Even steps in disparity, where the blur changes evenly.
    lens = [(1 / d, args.aperture) for d in np.linspace(1 / near, 1 / far, args.n_frames)]
  elif args.sweep == 'aperture':
    lens = [(focus, a) for a in np.linspace(0, args.aperture, args.n_frames)]
  elif args.sweep == 'motion':
    # Longer exposures of the same camera motion: the twist per exposure grows linearly.
    return [FrameSetting(focus, args.aperture, np.float32(t) * args.twist, f'exposure x{t:.2f}')
            for t in np.linspace(0, 1, args.n_frames)]
  else:
    lens = [(focus, args.aperture)]
  return [FrameSetting(float(f), float(a), args.twist, f'F={f:.2f} A={a:.3f}') for f, a in lens]


def with_lens(rays: camera_utils.Rays, focus: float, aperture: float,
              split: datasets.SceneSplit) -> camera_utils.Rays:
  """Rays carrying the lens setting (F, A), converted from dataset to scene units."""
  value = np.array([focus, aperture], np.float32) * split.world_scale
  return rays.replace(lens=np.broadcast_to(value, rays.near.shape[:-1] + (2,)))


def with_motion(rays: camera_utils.Rays, twist: np.ndarray,
                split: datasets.SceneSplit) -> camera_utils.Rays:
  """Rays carrying the exposure's twist, its translation converted to scene units."""
  value = twist * np.array([1, 1, 1] + [split.world_scale] * 3, np.float32)
  return rays.replace(motion=np.broadcast_to(value, rays.near.shape[:-1] + (6,)))


def path_rays(train: datasets.SceneSplit, n_frames: int) -> list[camera_utils.Rays]:
  """Rays of an orbit around the training cameras, with the first training camera's intrinsics."""
  poses = camera_utils.orbit_path(train.camtoworlds, n_frames)
  fx, fy, cx, cy = train.intrinsics[0]
  return [camera_utils.pixel_rays(pose, fx, fy, cx, cy, train.width, train.height, train.near,
                                  train.far) for pose in poses]


def render_all(render_fn: Callable, views: list[camera_utils.Rays],
               chunk_size: int) -> tuple[list[np.ndarray], dict]:
  """Renders every view to uint8 sRGB, timing each; the first call's excess is compilation."""
  frames, seconds = [], []
  for rays in tqdm.tqdm(views, desc='render', unit='image', dynamic_ncols=True, disable=None):
    start = time.perf_counter()
    out = models.render_image(render_fn, rays, chunk_size)
    seconds.append(time.perf_counter() - start)
    frames.append(image.quantize_srgb(out['rgb']))
  steady = seconds[1:] or seconds
  per_image = float(np.median(steady))
  num_rays = views[0].origins.shape[0] * views[0].origins.shape[1]
  timing = {'seconds_per_image': per_image, 'compile_seconds': max(0.0, seconds[0] - per_image),
            'rays_per_second': num_rays / per_image, 'images': len(views),
            'image_size': list(views[0].origins.shape[:2]), 'machine': machine_name()}
  return frames, timing


def machine_name() -> str:
  return (f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores, '
          f'jax {jax.__version__} on {jax.devices()[0].platform}')


def contact_sheet(frames: list[np.ndarray], labels: list[str], columns: int = 6,
                  scale: int = 3) -> np.ndarray:
  """The frames in a grid, upscaled (nearest) and labelled underneath, as one uint8 image."""
  tiles = []
  for frame, label in zip(frames, labels):
    big = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    strip = np.full((18, big.shape[1], 3), 255, np.uint8)
    cv2.putText(strip, label, (3, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    tiles.append(np.concatenate([big, strip], axis=0))
  blank = np.full_like(tiles[0], 255)
  tiles += [blank] * (-len(tiles) % columns)
  rows = [np.concatenate(tiles[i:i + columns], axis=1) for i in range(0, len(tiles), columns)]
  return np.concatenate(rows, axis=0)


# zlib level 6 (zlib's own default), not OpenCV's: contact sheets of magnified tiles come out
# about 3x smaller (benchmarks/results keeps them in git, and a GPU check copies the tree, at most
# 64 MiB), for 0.24 s per 800 x 800 photograph (0.03 at OpenCV's default).
PNG_COMPRESSION = 6


def write_png(path: str, frame: np.ndarray) -> None:
  """Writes an RGB uint8 frame [H, W, 3] as a PNG, atomically."""
  ok, data = cv2.imencode('.png', cv2.cvtColor(frame, cv2.COLOR_RGB2BGR),
                          [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
  if not ok:
    raise RuntimeError(f'PNG encoding failed for {path}')
  cli.write_bytes_atomic(path, data.tobytes())


def write_mp4(path: str, frames: list[np.ndarray], fps: int) -> None:
  height, width = frames[0].shape[:2]
  writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*'mp4v'), fps, (width, height))
  for frame in frames:
    writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
  writer.release()


if __name__ == '__main__':
  cli.run(main, sys.argv[1:])
