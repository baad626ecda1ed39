"""Does the proposal sampling skip empty space? Where a trained model's samples land, and what
sampling without it would cost.

  python benchmarks/empty_space.py --gin_configs=configs/dof_grid.gin --name dof_grid_empty_space

On the first `--views` test views (sharp renders), per ray that hits something (NeRF-level
opacity >= 0.5):
  - the occupied segment: the part of the ray (in the model's normalised ray distance s in
    [0, 1], the space its samples are drawn in) that holds the central `--mass` of the NeRF
    level's weights;
  - per level (proposal levels, then the NeRF level): the share of its intervals whose midpoint
    lies in that segment, and the concentration (that share over the segment's share of the ray:
    how many times denser than uniform sampling in s the level samples where the surface is).
Then the NeRF MLP alone on N samples uniform in s (no proposal level; N = `--uniform`), against
the shipped sampling: PSNR and SSIM against the test images, seconds per image (median after
compilation) and the compiled render's FLOPs (XLA's count, per chunk of rays), all in one run.
Writes results/<name>.{json,md,png}.
"""

import argparse
import json

import jax
import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import cost_of_features
import render as render_command
from internal import cli
from internal import configs
from internal import evaluation
from internal import models
from internal import train_utils

HIT_OPACITY = 0.5


def occupied_segment(sdist: np.ndarray, weights: np.ndarray, mass: float
                     ) -> tuple[np.ndarray, np.ndarray]:
  """The s-range [lo, hi] (each [R]) holding the central `mass` of each ray's weights.

  Args:
    sdist: interval endpoints [R, S+1], increasing along each ray.
    weights: [R, S], the weight of each interval, spread uniformly over it.
    mass: in (0, 1]: the range from the (1 - mass)/2 to the (1 + mass)/2 quantile.
  """
  cdf = np.cumsum(weights, axis=-1)
  cdf = np.concatenate([np.zeros_like(cdf[:, :1]), cdf], axis=-1) / np.maximum(cdf[:, -1:], 1e-12)

  def quantile(q: float, side: str) -> np.ndarray:
    # The interval where the CDF reaches q: the last one starting at or below it (lower end) or
    # the first one ending at or above it (upper end), so runs of empty intervals are skipped.
    last = weights.shape[-1] - 1
    index = np.array([np.searchsorted(c, q, side=side) - 1 for c in cdf]).clip(0, last)
    rows = np.arange(len(cdf))
    start, stop = cdf[rows, index], cdf[rows, index + 1]
    frac = np.clip((q - start) / np.maximum(stop - start, 1e-12), 0.0, 1.0)
    return sdist[rows, index] + frac * (sdist[rows, index + 1] - sdist[rows, index])

  return quantile((1 - mass) / 2, 'right'), quantile((1 + mass) / 2, 'left')


def share_inside(sdist: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
  """The share [R] of each ray's intervals [R, S+1] whose midpoint lies in [lo, hi]."""
  mids = 0.5 * (sdist[:, 1:] + sdist[:, :-1])
  return np.mean((mids >= lo[:, None]) & (mids <= hi[:, None]), axis=-1)


def sample_statistics(levels: list[dict[str, np.ndarray]], mass: float) -> dict:
  """Where each level's samples land relative to the NeRF level's occupied segment.

  Args:
    levels: per level, proposal levels first, 'sdist' [R, S+1] and 'weights' [R, S]; the last
      also 'acc' [R].
    mass: see occupied_segment.
  """
  nerf = levels[-1]
  hit = nerf['acc'] >= HIT_OPACITY
  lo, hi = occupied_segment(nerf['sdist'][hit], nerf['weights'][hit], mass)
  segment = np.maximum(hi - lo, 1e-6)
  per_level = []
  for level in levels:
    share = share_inside(level['sdist'][hit], lo, hi)
    samples = level['weights'].shape[-1]
    per_level.append({'samples': int(samples), 'share_inside': float(np.mean(share)),
                      'concentration_median': float(np.median(share / segment)),
                      'uniform_equivalent_median': float(np.median(share / segment * samples))})
  return {'rays': int(hit.size), 'hit_rays': int(hit.sum()), 'mass': mass,
          'segment_length_median': float(np.median(hi - lo)),
          'segment_length_mean': float(np.mean(hi - lo)), 'levels': per_level}


def render_levels(model: models.Model, params, views, chunk: int) -> list[dict]:
  """Every level's 'sdist' and 'weights' (and the NeRF level's 'acc') of the views' rays,
  flattened to [R, ...] over all views."""
  @jax.jit
  def levels_fn(rays):
    out = model.apply({'params': params}, None, rays, 1.0)
    return [{k: o[k] for k in ('sdist', 'weights', 'acc') if k in o} for o in out]
  per_view = [models.render_image(levels_fn, rays, chunk) for rays in views]
  return [{k: np.concatenate([v[i][k].reshape((-1,) + v[i][k].shape[2:]) for v in per_view])
           for k in per_view[0][i]} for i in range(len(per_view[0]))]


def uniform_model(model: models.Model, num_samples: int) -> models.Model:
  """The NeRF level alone, on `num_samples` intervals uniform in s (no proposal level)."""
  return model.clone(num_levels=1, num_nerf_samples=num_samples)


def flops_per_chunk(model: models.Model, params, views, chunk: int) -> float | None:
  """XLA's FLOP count of one compiled render by `model` of `chunk` rays (the first view's,
  repeated if it has fewer)."""
  def first_chunk(x):
    flat = np.asarray(x).reshape((-1,) + x.shape[2:])
    return np.resize(flat, (chunk,) + flat.shape[1:])
  chunk_rays = jax.tree_util.tree_map(first_chunk, views[0])
  return cost_of_features.costs_of(train_utils.compiled_render(model), params,
                                  chunk_rays)['flops']


def write_table(path: str, summary: dict) -> None:
  stats = summary['samples']
  lines = [f'# {summary["name"]}: does the proposal sampling skip empty space?', '',
           f'`{" ".join(summary["configs"] + summary["bindings"])}`, step {summary["step"]}, '
           f'{summary["views"]} test views (sharp), {summary["machine"]}. '
           f'{stats["hit_rays"]} of {stats["rays"]} rays hit something (opacity >= '
           f'{HIT_OPACITY}); on them, the central {stats["mass"]:.0%} of '
           f'the NeRF level\'s weight lies in a segment of median length '
           f'{stats["segment_length_median"]:.4f} (mean {stats["segment_length_mean"]:.4f}) of the '
           'ray (normalised distance s in [0, 1]).', '',
           '| level | samples | share of samples in the segment (mean) | x denser than uniform '
           '(median) | uniform samples for that density (median) |', '|---|---:|---:|---:|---:|']
  for i, level in enumerate(stats['levels']):
    name = 'NeRF' if i == len(stats['levels']) - 1 else f'proposal {i}'
    lines.append(f'| {name} | {level["samples"]} | {level["share_inside"]:.1%} | '
                 f'{level["concentration_median"]:.1f} | '
                 f'{level["uniform_equivalent_median"]:.0f} |')
  lines += ['', 'Rendering the same trained field with and without the proposal sampling '
            '(PSNR / SSIM against the test images; seconds per image, median after compilation; '
            f'FLOPs of one compiled chunk of {summary["chunk"]} rays):', '',
            '| sampling | PSNR | SSIM | seconds / image | GFLOPs / chunk |',
            '|---|---:|---:|---:|---:|']
  for row in summary['renders']:
    flops = '' if row['flops'] is None else f'{row["flops"] / 1e9:.2f}'
    lines.append(f'| {row["sampling"]} | {row["psnr"]:.2f} | {row["ssim"]:.4f} | '
                 f'{row["seconds_per_image"]:.3f} | {flops} |')
  lines.append('')
  cli.write_text_atomic(path, '\n'.join(lines))
  print('\n'.join(lines))


def write_plot(path: str, summary: dict) -> None:
  rows = summary['renders']
  fig, ax = plt.subplots(figsize=(5.5, 4.0), dpi=120)
  uniform = [r for r in rows if r['uniform_samples'] is not None]
  ax.plot([r['seconds_per_image'] for r in uniform], [r['psnr'] for r in uniform], 'o-',
          label='NeRF MLP alone, N uniform samples')
  for r in uniform:
    ax.annotate(f'N = {r["uniform_samples"]}', (r['seconds_per_image'], r['psnr']),
                textcoords='offset points', xytext=(5, -10), fontsize=7)
  shipped = next(r for r in rows if r['uniform_samples'] is None)
  ax.plot([shipped['seconds_per_image']], [shipped['psnr']], '*', color='C3', markersize=14,
          label=shipped['sampling'])
  ax.set_xscale('log')
  ax.set_xlabel('seconds per image (log)')
  ax.set_ylabel('sharp test PSNR (dB)')
  ax.grid(alpha=0.3)
  ax.legend(fontsize=7, loc='lower right')
  ax.set_title(f'{summary["name"]}: proposal sampling vs uniform', fontsize=9)
  fig.suptitle(summary['machine'], fontsize=7)
  cli.save_figure_atomic(fig, path)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  parser.add_argument('--name', required=True)
  parser.add_argument('--views', type=int, default=4)
  parser.add_argument('--mass', type=float, default=0.99)
  parser.add_argument('--uniform', default='16,64,256',
                      help='sample counts of the NeRF MLP alone, uniform in s')
  args = parser.parse_args()
  if not 0 < args.mass <= 1:
    parser.error('--mass: must be in (0, 1]')
  if args.views < 2:
    parser.error('--views: needs at least 2 (the first view\'s time includes compilation)')
  try:
    uniform_counts = [int(n) for n in args.uniform.split(',') if n.strip()]
  except ValueError:
    parser.error(f'--uniform: {args.uniform!r} is not a comma-separated list of sample counts')
  if any(n < 1 for n in uniform_counts):
    parser.error(f'--uniform: sample counts must be positive, got {args.uniform!r}')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, step = cli.load_trained_model(config, split)
  chunk = config.render_chunk_size
  views = [split.rays(i) for i in range(args.views)]
  references = [split.images[i] for i in range(args.views)]

  samples = sample_statistics(render_levels(model, params, views, chunk), args.mass)
  props = f'{model.num_levels - 1} proposal level(s) of {model.num_prop_samples}'
  candidates = [(f'shipped: {props} + {model.num_nerf_samples} NeRF samples', None, model)]
  candidates += [(f'NeRF MLP alone, {n} uniform samples', n, uniform_model(model, n))
                 for n in uniform_counts]
  renders = []
  for label, n, candidate in candidates:
    fn = train_utils.make_render_fn(candidate, params)
    scored = evaluation.time_and_score(fn, views, references, chunk)
    renders.append({'sampling': label, 'uniform_samples': n,
                    'flops': flops_per_chunk(candidate, params, views, chunk),
                    **{k: scored[k] for k in ('psnr', 'ssim', 'seconds_per_image',
                                              'psnr_per_view')}})
    print(json.dumps(renders[-1]), flush=True)
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'step': step,
             'views': args.views, 'chunk': chunk, 'machine': render_command.machine_name(),
             'samples': samples, 'renders': renders}
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


if __name__ == '__main__':
  main()
