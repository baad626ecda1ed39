"""Does a beam lose its blur in the compositing? Lens rays composited each, then averaged, against
their fields averaged over the beam and composited once, through one trained sharp field.

  python benchmarks/compositing_order.py --gin_configs=configs/dof_grid.gin \
      --gin_bindings "Config.checkpoint_dir = 'runs/dof_grid_n24'" --settings dof_gauss_s2 \
      --lens_rays 32 --name dof_grid_n24_compositing

Monte Carlo depth of field renders each lens ray to its own surface and averages the colours; a
one-evaluation render composites one ray whose samples stand for the whole beam, so each sample
mixes lens rays that have already ended at a surface with rays still in front of it. This script
measures that difference alone, with no second network and no training: for the first --views
test views of a lens setting, it draws --lens_rays lens points per pixel, evaluates the trained
model's sharp NeRF-level field (A = 0) at --samples depths spaced evenly in [near, far],
the same depths on every lens ray (t is depth: a lens ray's sample at depth t is a point of
the beam at that depth), and renders the same draws three ways:
  per ray: each lens ray composited, the colours averaged (Monte Carlo with dense samples);
  beam, mean colour: per depth, the mean occupancy (1 - o averaged) and mean colour of the lens
    rays' samples, composited once (the best an average of the field over the beam can do);
  beam, weighted colour: the same occupancy, each depth's colour weighted by the lens rays' own
    compositing weights there (which a single ray cannot know).
Scores each against the ground truth and the beam renders against the per-ray render (PSNR of
the pooled 8-bit sRGB error), beside the trained model's one evaluation. Writes
results/<name>.json, .md and .png (the first view: ground truth, the renders, their errors
against the per-ray render). Needs a model with the lens filter and an occupancy NeRF level
(Model.nerf_opacity = 'occupancy', configs/dof_grid.gin).
"""

import argparse
import functools
import json

import jax
import jax.numpy as jnp
import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import blur_quality
import render as render_command
from internal import cli
from internal import configs
from internal import datasets
from internal import evaluation
from internal import filters as filters_lib
from internal import image
from internal import models
from internal import render
from internal import train_utils

RENDERS = ('per_ray', 'beam_mean_colour', 'beam_weighted_colour')


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  parser.add_argument('--name', required=True)
  parser.add_argument('--settings', default='dof_gauss_s2',
                      help='lens ground-truth settings, comma-separated')
  parser.add_argument('--lens_rays', type=int, default=32, help='lens points per pixel')
  parser.add_argument('--samples', type=int, default=128, help='depths per ray')
  parser.add_argument('--views', type=int, default=1, help='test views scored (the first ones)')
  args = parser.parse_args()
  if min(args.lens_rays, args.samples, args.views) < 1:
    parser.error('--lens_rays, --samples, --views: must be at least 1')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, _ = cli.load_trained_model(config, split)
  lenses = [f for f in model.filters if isinstance(f, filters_lib.LensFilter)]
  if not lenses or model.nerf_opacity != 'occupancy':
    parser.error('the model needs a LensFilter and Model.nerf_opacity = "occupancy"')
  settings = blur_quality.settings_of_kernels((lenses[0],), args.settings, config.data_dir)
  views = min(args.views, len(split.names))
  base_views = [split.rays(i) for i in range(views)]
  one_eval_fn = train_utils.make_render_fn(model, params)
  three_fn = functools.partial(compositing_orders, model, params, lenses[0], args.lens_rays,
                               args.samples)
  rows, panels = [], []
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'lens_rays': args.lens_rays, 'samples': args.samples, 'views': views,
             'machine': render_command.machine_name(), 'rows': rows}
  for setting in settings:
    gt = np.stack(datasets.load_ground_truth(config.data_dir, setting, views, config.background))
    rays = [blur_quality.with_setting(v, setting, split) for v in base_views]
    renders = {name: [] for name in ('one_evaluation',) + RENDERS}
    for view in rays:
      renders['one_evaluation'].append(
          models.render_image(one_eval_fn, view, config.render_chunk_size)['rgb'])
      three = models.render_image(three_fn, view, config.render_chunk_size)
      for name in RENDERS:
        renders[name].append(three[name])
    renders = {k: np.stack(v) for k, v in renders.items()}
    everywhere = np.ones(gt.shape[:-1], bool)
    row = {'setting': setting['name'], 'parameters': blur_quality.parameters(setting),
           'blur_px': blur_quality.blur_px(setting),
           'psnr': {k: evaluation.masked_psnr(v, gt, everywhere) for k, v in renders.items()},
           'psnr_vs_per_ray': {k: evaluation.masked_psnr(v, renders['per_ray'], everywhere)
                               for k, v in renders.items() if k != 'per_ray'}}
    rows.append(row)
    panels.append((setting['name'], gt[0], {k: v[0] for k, v in renders.items()}))
    print(json.dumps(row), flush=True)
    stem = benchmark_io.write_results(args.name, summary, write_table, write_plot)
    write_figure(stem + '_views.png', summary, panels)


def compositing_orders(model: models.Model, params, lens: filters_lib.LensFilter,
                       num_lens_rays: int, num_samples: int, rays) -> dict:
  """The three renders of the module docstring, [R, 3] linear RGB each, of rays [R] that carry
  lens parameters (F, A): the same `num_lens_rays` lens draws per ray (seeded by the rays), the
  sharp field at the same `num_samples` depths in [near, far] on every one."""
  key = jax.random.PRNGKey(int(train_utils.rays_digest(rays.origins, rays.directions)))
  unit = jnp.linspace(0.0, 1.0, num_samples + 1)
  tdist = rays.near + (rays.far - rays.near) * unit  # [R, S + 1]
  sums = None
  for k in range(num_lens_rays):
    parts = _lens_ray_parts(model, params, lens, jax.random.fold_in(key, k), rays, tdist)
    sums = parts if sums is None else jax.tree_util.tree_map(jnp.add, sums, parts)
  mean = jax.tree_util.tree_map(lambda x: x / num_lens_rays, sums)
  background = image.srgb_to_linear(jnp.array(model.background))
  beam_weights = render.compute_occupancy_weights(jnp.log(mean['transparency']))
  composite = lambda rgb: render.volumetric_rendering(rgb, beam_weights, tdist,
                                                      background)['rgb']
  weighted = jnp.where(mean['weight'][..., None] > 1e-8,
                       mean['weighted_rgb'] / jnp.maximum(mean['weight'][..., None], 1e-8),
                       mean['rgb'])
  return {'per_ray': mean['composited'], 'beam_mean_colour': composite(mean['rgb']),
          'beam_weighted_colour': composite(weighted)}


@functools.partial(jax.jit, static_argnums=(0, 2))
def _lens_ray_parts(model: models.Model, params, lens: filters_lib.LensFilter, key: jax.Array,
                    rays, tdist: jax.Array) -> dict:
  """One lens ray per ray through the sharp NeRF-level field at depths `tdist` [R, S + 1]: its
  composited colour [R, 3], and per depth its transparency 1 - o [R, S], colour [R, S, 3],
  compositing weight [R, S] and weight times colour."""
  sharp = train_utils.sharp_kernel_sample(model, (lens,), key, rays)
  nerf = functools.partial(models.nerf_level_mlp(model).apply, {'params': params['NerfMLP']})
  log_transparency, rgb = models.evaluate_intervals(model, nerf, sharp, tdist)
  weights = render.compute_occupancy_weights(log_transparency)
  background = image.srgb_to_linear(jnp.array(model.background))
  composited = render.volumetric_rendering(rgb, weights, tdist, background)['rgb']
  return {'composited': composited, 'transparency': jnp.exp(log_transparency), 'rgb': rgb,
          'weight': weights, 'weighted_rgb': weights[..., None] * rgb}


def write_table(path: str, summary: dict) -> None:
  lines = [f'# {summary["name"]}: lens rays composited each, or their fields averaged over the '
           'beam and composited once', '',
           f'{", ".join(summary["configs"])} {" ".join(summary["bindings"])}, '
           f'{summary["machine"]}. The trained model\'s sharp field, {summary["lens_rays"]} lens '
           f'rays per pixel (the same draws in every render), {summary["samples"]} depths per ray '
           f'in [near, far]; PSNR (dB, 8-bit sRGB) over the first {summary["views"]} test '
           'view(s). "vs per ray": scored against the per-ray render. One evaluation: the '
           'trained model\'s own blurred render, for scale.', '',
           '| setting | blur px | one evaluation | per ray | beam, mean colour | '
           'beam, weighted colour | one evaluation vs per ray | beam mean vs per ray | '
           'beam weighted vs per ray |',
           '|---|---:|---:|---:|---:|---:|---:|---:|---:|']
  for r in summary['rows']:
    scores = ([r['psnr'][k] for k in ('one_evaluation',) + RENDERS]
              + [r['psnr_vs_per_ray'][k] for k in ('one_evaluation',) + RENDERS[1:]])
    lines.append(blur_quality.table_row([r['setting'], f'{r["blur_px"]:.1f}']
                                        + [f'{x:.2f}' for x in scores]))
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """PSNR against the ground truth and against the per-ray render, per setting."""
  fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
  names = [r['setting'] for r in summary['rows']]
  x = np.arange(len(names))
  for i, key in enumerate(('one_evaluation',) + RENDERS):
    left.bar(x + 0.2 * i, [r['psnr'][key] for r in summary['rows']], 0.2, label=key)
    if key != 'per_ray':
      right.bar(x + 0.2 * i, [r['psnr_vs_per_ray'][key] for r in summary['rows']], 0.2,
                label=key)
  for axis, title in ((left, 'against the ground truth'), (right, 'against the per-ray render')):
    axis.set_xticks(x + 0.3, names, fontsize=7)
    axis.set(ylabel='PSNR (dB)', title=title)
    axis.legend(fontsize=6)
  fig.suptitle(f'{summary["name"]} ({summary["machine"]})', fontsize=8)
  cli.save_figure_atomic(fig, path)


def write_figure(path: str, summary: dict, panels: list) -> None:
  """Per setting (a row): ground truth, the four renders, and |render - per ray| x4 of the
  three others (8-bit sRGB)."""
  columns = ('one_evaluation',) + RENDERS
  fig, axes = plt.subplots(len(panels), 8, figsize=(16, 2.2 * len(panels)), dpi=100,
                           squeeze=False)
  srgb = lambda x: np.clip(image.linear_to_srgb(np.clip(x, 0, 1)), 0, 1)
  for row, (name, gt, renders) in zip(axes, panels):
    shown = [('ground truth', srgb(gt))] + [(c, srgb(renders[c])) for c in columns]
    shown += [(f'|{c} - per ray| x4',
               np.clip(4 * np.abs(srgb(renders[c]) - srgb(renders['per_ray'])), 0, 1))
              for c in columns if c != 'per_ray']
    for axis, (title, picture) in zip(row, shown):
      axis.imshow(picture)
      axis.set_title(title, fontsize=7)
      axis.set_xticks([])
      axis.set_yticks([])
    row[0].set_ylabel(name, fontsize=7)
  fig.suptitle(f'{summary["name"]} ({summary["machine"]})', fontsize=8)
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
