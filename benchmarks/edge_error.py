"""Where the one-evaluation blur loses to Monte Carlo: pixels whose blur spans a depth edge.

  python benchmarks/edge_error.py --gin_configs=configs/motion_grid.gin --filter motion \
      --name motion_grid_edges
  python benchmarks/edge_error.py --gin_configs=configs/dof_grid.gin --name dof_grid_edges

One evaluation per pixel blurs each sample's Gaussian, density included: where a blurred
occluder (an object nearer than the focus, or one the camera moves across) covers part of a
pixel's footprint, the blurred density still adds up to an opaque surface, while averaging rays
sees past the occluder's edge. This script splits each ground-truth setting's test pixels into
those whose blur footprint (a disk of the setting's blur_px across) spans a depth edge of the
sharp render (depth varying by more than `--relative_jump` of itself, background counting as
far) and the rest, and scores the one-evaluation render and Monte Carlo with `--mc` kernel
samples per pixel (same model) against the ground truth in each region (PSNR of the pooled
8-bit sRGB error over `--views` test views), and does the same per view, pooled over the
settings (with each view's camera centre).
Writes results/<name>.json, .md and .png (first view of each setting: ground truth, both
renders, their errors, the edge mask).
"""

import json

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
from internal import image
from internal import models
from internal import train_utils

ERROR_GAIN = 4.0  # Error images show |render - ground truth| in sRGB times this.
REGIONS = ('all', 'edge', 'smooth')  # Scored regions, in table order.


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--mc', type=int, default=16, help='Monte Carlo samples per pixel')
  parser.add_argument('--views', type=int, default=4)
  parser.add_argument('--relative_jump', type=float, default=0.12,
                      help='depth variation within the footprint, as a fraction of the depth, '
                      'that makes a pixel an edge pixel')
  args = parser.parse_args()
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, step = cli.load_trained_model(config, split)
  kernels = blur_quality.filter_kernels(model, args.filter)
  settings = blur_quality.settings_of_kernels(kernels, args.settings, config.data_dir)
  chunk = config.render_chunk_size
  num_views = min(args.views, len(split.names))
  ours_fn = train_utils.make_render_fn(model, params)
  mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc, seed=args.mc)
  base_views = [split.rays(i) for i in range(num_views)]
  sharp = [models.render_image(ours_fn, v, chunk) for v in base_views]

  rows, panels, stacks = [], [], []
  for setting in settings:
    blur_px = blur_quality.blur_px(setting)
    radius = footprint_radius_px(blur_px)
    masks = edge_masks(sharp, radius, args.relative_jump, split.far)
    gt, ours, mc = render_setting(setting, base_views, split, config, ours_fn, mc_fn)
    row = {'setting': setting['name'], 'parameters': blur_quality.parameters(setting),
           'blur_px': blur_px, 'footprint_radius_px': radius,
           **region_scores(gt, ours, mc, masks, f'mc{args.mc}')}
    rows.append(row)
    panels.append((setting['name'], gt[0], ours[0], mc[0], masks[0]))
    stacks.append((gt, ours, mc, masks))
    print(json.dumps(row), flush=True)
  per_view = view_rows(stacks, [v.origins[0, 0] for v in base_views], f'mc{args.mc}')

  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'step': step, 'filter': args.filter, 'mc': args.mc, 'views': num_views,
             'relative_jump': args.relative_jump, 'machine': render_command.machine_name(),
             'settings': rows, 'per_view': per_view}
  benchmark_io.write_results(args.name, summary, write_table,
                             lambda path, summary: write_figure(path, summary, panels))


def render_setting(setting: dict, base_views: list, split, config: configs.Config,
                   ours_fn, mc_fn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Ground truth, one evaluation (`ours_fn`) and Monte Carlo (`mc_fn`) of a setting on the
  views `base_views` (their rays without kernel parameters): each [V, H, W, 3], linear RGB."""
  gt = np.stack(datasets.load_ground_truth(config.data_dir, setting, len(base_views),
                                           config.background))
  views = [blur_quality.with_setting(v, setting, split) for v in base_views]
  render = lambda fn: np.stack([models.render_image(fn, v, config.render_chunk_size)['rgb']
                                for v in views])
  return gt, render(ours_fn), render(mc_fn)


def footprint_radius_px(blur_px: float) -> int:
  """Radius (pixels) of the disk a blur of `blur_px` across covers, with a pixel to spare."""
  return int(np.ceil(blur_px / 2)) + 1


def edge_masks(sharp_renders: list[dict], radius_px: int, relative_jump: float,
               far: float) -> np.ndarray:
  """[V, H, W] pixels whose footprint spans a depth edge of each view's sharp render (its
  'depth' and 'acc'); background counts as twice the scene's `far` bound."""
  return np.stack([evaluation.depth_edge_mask(s['depth'], s['acc'], radius_px, relative_jump,
                                              2 * far) for s in sharp_renders])


def region_scores(gt: np.ndarray, ours: np.ndarray, mc: np.ndarray, masks: np.ndarray,
                  mc_key: str) -> dict:
  """Edge fraction and, per region (all pixels, edge pixels `masks`, the rest), the pooled PSNR
  of ours and of Monte Carlo (under `mc_key`); images [..., H, W, 3], masks [..., H, W]."""
  regions = dict(zip(REGIONS, (np.ones_like(masks), masks, ~masks)))
  scores = {'edge_fraction': float(masks.mean())}
  for region, mask in regions.items():
    scores[region] = {'ours': evaluation.masked_psnr(ours, gt, mask),
                      mc_key: evaluation.masked_psnr(mc, gt, mask)}
  return scores


def view_rows(stacks: list, camera_centres: list, mc_key: str) -> list[dict]:
  """`region_scores` per view, pooled over the settings. `stacks`: per setting (gt, ours, mc,
  masks), [V, H, W(, 3)]; camera centres [3] per view."""
  gt, ours, mc, masks = (np.stack(parts, 1) for parts in zip(*stacks))  # [V, S, H, W(, 3)]
  return [{'view': view, 'camera_centre': [float(c) for c in centre],
           **region_scores(gt[view], ours[view], mc[view], masks[view], mc_key)}
          for view, centre in enumerate(camera_centres)]


def _score_cells(row: dict, mc_key: str) -> str:
  return ' | '.join(f'{row[k]["ours"]:.2f} | {row[k][mc_key]:.2f}' for k in REGIONS)


def write_table(path: str, summary: dict) -> None:
  mc = f'mc{summary["mc"]}'
  lines = [f'# {summary["name"]}: one evaluation and Monte Carlo {summary["mc"]} near depth '
           'edges and away from them', '',
           f'{" ".join(summary["configs"] + summary["bindings"])}, step '
           f'{summary["step"]}, {summary["machine"]}. PSNR (dB, 8-bit sRGB) against the ground '
           f'truth over {summary["views"]} test views. Edge pixels: the sharp render\'s depth '
           f'varies by more than {summary["relative_jump"]:.0%} within the blur footprint.', '',
           '| setting | parameters | blur px | edge pixels | all: ours | MC | '
           'edge: ours | MC | smooth: ours | MC |',
           '|---|---|---:|---:|---:|---:|---:|---:|---:|---:|']
  for r in summary['settings']:
    lines.append(f'| {r["setting"]} | {r["parameters"]} | {r["blur_px"]:.2f} | '
                 f'{r["edge_fraction"]:.0%} | {_score_cells(r, mc)} |')
  lines += ['', 'Per test view, all settings pooled (camera centre in world units):', '',
            '| view | camera centre | edge pixels | all: ours | MC | edge: ours | MC | '
            'smooth: ours | MC |',
            '|---:|---|---:|---:|---:|---:|---:|---:|---:|']
  for r in summary['per_view']:
    centre = ', '.join(f'{c:.2f}' for c in r['camera_centre'])
    lines.append(f'| {r["view"]} | ({centre}) | {r["edge_fraction"]:.0%} | '
                 f'{_score_cells(r, mc)} |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')
  print('\n'.join(lines))


def write_figure(path: str, summary: dict, panels: list) -> None:
  """One row per setting (first test view): ground truth, ours, MC, both errors, edge mask."""
  titles = ['ground truth', 'one evaluation', f'MC {summary["mc"]}',
            f'|ours - gt| x{ERROR_GAIN:g}', f'|MC - gt| x{ERROR_GAIN:g}', 'edge pixels']
  fig, axes = plt.subplots(len(panels), len(titles), figsize=(1.6 * len(titles),
                                                               1.6 * len(panels)), dpi=120,
                           squeeze=False)
  srgb = lambda x: image.quantize_srgb(x).astype(np.float32) / 255.0
  for row, (name, gt, ours, mc, mask) in zip(axes, panels):
    err = lambda x: np.clip(ERROR_GAIN * np.abs(srgb(x) - srgb(gt)).mean(-1), 0, 1)
    for ax, picture in zip(row, [srgb(gt), srgb(ours), srgb(mc), err(ours), err(mc), mask]):
      ax.imshow(picture, cmap='gray' if picture.ndim == 2 else None, vmin=0, vmax=1,
                interpolation='nearest')
      ax.set_xticks([])
      ax.set_yticks([])
    row[0].set_ylabel(name, fontsize=6)
  for ax, title in zip(axes[0], titles):
    ax.set_title(title, fontsize=6)
  fig.suptitle(f'{summary["name"]} ({summary["machine"]})', fontsize=7)
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
