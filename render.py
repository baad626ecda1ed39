"""Renders a trained model: a split's views or a camera path, to PNG frames (and an mp4).

  python render.py --gin_configs=configs/cpu.gin --split test --out renders/test
  python render.py --gin_configs=configs/cpu.gin --path orbit --n_frames 60 --out renders/orbit

Frames are DIR/{index:03d}.png in view (or path) order; a path also gives DIR/video.mp4.
DIR/timing.json holds seconds_per_image (after compilation), compile_seconds and rays_per_second.
"""

import argparse
import json
import os
import platform
import sys
import time

import cv2
import jax
import numpy as np

from internal import camera_utils
from internal import cli
from internal import configs
from internal import datasets
from internal import image
from internal import models
from internal import train_utils


def main(argv: list[str]) -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  source = parser.add_mutually_exclusive_group()
  source.add_argument('--split', default=None, help='render this split\'s views (default: test)')
  source.add_argument('--path', choices=['orbit'], default=None,
                      help='render a camera path around the training cameras')
  parser.add_argument('--n_frames', type=int, default=60, help='frames of a --path')
  parser.add_argument('--fps', type=int, default=24, help='frame rate of the mp4')
  parser.add_argument('--out', required=True, help='output folder')
  args = parser.parse_args(argv)
  if args.n_frames <= 0:
    raise cli.flag_error('--n_frames', f'must be positive, got {args.n_frames}')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  model, params, _ = cli.load_trained_model(config)

  if args.path:
    train = cli.load_split(config, 'train')
    views = path_rays(train, args.n_frames)
  else:
    split = cli.load_split(config, args.split or 'test')
    views = [split.rays(i) for i in range(len(split.names))]

  render_fn = train_utils.make_render_fn(model, params)
  frames, timing = render_all(render_fn, views, config.render_chunk_size)
  os.makedirs(args.out, exist_ok=True)
  for index, frame in enumerate(frames):
    write_png(os.path.join(args.out, f'{index:03d}.png'), frame)
  if args.path:
    write_mp4(os.path.join(args.out, 'video.mp4'), frames, args.fps)
  cli.write_text_atomic(os.path.join(args.out, 'timing.json'), json.dumps(timing, indent=2) + '\n')
  print(f'{len(frames)} frames -> {args.out} ({timing["seconds_per_image"]:.3f} s/image)')


def path_rays(train: datasets.SceneSplit, n_frames: int) -> list[camera_utils.Rays]:
  """Rays of an orbit around the training cameras, with the first training camera's intrinsics."""
  poses = camera_utils.orbit_path(train.camtoworlds, n_frames)
  fx, fy, cx, cy = train.intrinsics[0]
  return [camera_utils.pixel_rays(pose, fx, fy, cx, cy, train.width, train.height, train.near,
                                  train.far) for pose in poses]


def render_all(render_fn, views: list[camera_utils.Rays], chunk_size: int
               ) -> tuple[list[np.ndarray], dict]:
  """Renders every view to uint8 sRGB; times the first (compiling) call apart from the rest."""
  frames, seconds = [], []
  for rays in views:
    start = time.perf_counter()
    out = models.render_image(render_fn, rays, chunk_size)
    seconds.append(time.perf_counter() - start)
    frames.append(image.quantize_srgb(out['rgb']))
  # The first image also compiled the renderer: its excess over the others is compile time.
  steady = seconds[1:] or seconds
  per_image = float(np.median(steady))
  num_rays = views[0].origins.shape[0] * views[0].origins.shape[1]
  timing = {'seconds_per_image': per_image, 'compile_seconds': max(0.0, seconds[0] - per_image),
            'rays_per_second': num_rays / per_image, 'images': len(views),
            'image_size': list(views[0].origins.shape[:2]),
            'machine': f'{platform.processor() or platform.machine()}, '
                       f'{os.cpu_count()} cores, jax {jax.__version__} on '
                       f'{jax.devices()[0].platform}'}
  return frames, timing


def write_png(path: str, frame: np.ndarray) -> None:
  ok, data = cv2.imencode('.png', cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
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
