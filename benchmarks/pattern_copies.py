"""What the grid's multisample pattern's own quadrature error costs one evaluation, and what a
finer one costs in time.

  python benchmarks/pattern_copies.py --gin_configs=configs/dof_grid.gin \
      --settings dof_gauss_s2,dof_gauss_s5 --copies 1,2,4,8 --name dof_grid_copies

Renders the first --views test views of each ground-truth setting once per pixel through one
trained grid model with its NeRF grid read at `NerfMLP.grid_pattern_copies` = each of --copies
(the trained K-point pattern and copies - 1 fixed rotations of it: K * copies lookups per
sample, the same parameters and level attenuation; internal/grid_encoding.copy_pattern), and
scores each against the ground truth (PSNR of the pooled 8-bit sRGB error). Shipped models are
trained with copies = 1 (a model trained with more reads the same way); a gain at more copies is
the part of one evaluation's error that the K points' quadrature of each Gaussian makes
(aliasing of the levels finer than the points' spacing). Times
the first view's one-evaluation render at every copies count and the sharp render (copies = 1)
side by side, in alternating rounds, and reports the median ratio. Writes results/<name>.json,
.md and .png.
"""

import argparse
import json
import time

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
from internal import models
from internal import train_utils


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--copies', default='1,2,4,8',
                      help='pattern copies, comma-separated (1: the trained pattern)')
  parser.add_argument('--views', type=int, default=1, help='test views scored (the first ones)')
  parser.add_argument('--rounds', type=int, default=5, help='alternating timing rounds')
  args = parser.parse_args()
  copies = copy_counts(parser, args.copies)
  if args.views < 1 or args.rounds < 1:
    parser.error('--views, --rounds: must be at least 1')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  args.views = min(args.views, len(split.names))
  base_views = [split.rays(i) for i in range(args.views)]
  sharp_images = np.stack(split.images[:args.views])
  renders, rows, settings, step = {}, [], None, None
  for count in copies:
    render_fn, model, _, step = load_render_fn(args, count, split)
    if settings is None:
      settings = blur_quality.settings_of_kernels(blur_quality.filter_kernels(model, args.filter),
                                                  args.settings, config.data_dir)
    sharp = render_views(render_fn, base_views, config)
    row = {'copies': count, 'sharp_psnr': psnr(sharp, sharp_images), 'settings': {}}
    for setting in settings:
      views = [blur_quality.with_setting(v, setting, split) for v in base_views]
      gt = np.stack(datasets.load_ground_truth(config.data_dir, setting, args.views,
                                               config.background))
      row['settings'][setting['name']] = {'psnr': psnr(render_views(render_fn, views, config),
                                                       gt)}
      renders[(count, setting['name'])] = (render_fn, views[0])
    if count == 1:
      renders[(1, 'sharp')] = (render_fn, base_views[0])
    rows.append(row)
    print(json.dumps(row), flush=True)
  seconds = alternating_seconds(renders, args.rounds, config.render_chunk_size)
  sharp_seconds = seconds[(1, 'sharp')]
  for row in rows:
    for name, entry in row['settings'].items():
      entry['seconds'] = seconds[(row['copies'], name)]
      entry['time_ratio'] = entry['seconds'] / sharp_seconds
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'filter': args.filter, 'views': args.views, 'step': step, 'rounds': args.rounds,
             'sharp_seconds': sharp_seconds, 'machine': render_command.machine_name(),
             'settings': {s['name']: {'blur_px': blur_quality.blur_px(s),
                                      'parameters': blur_quality.parameters(s)}
                          for s in settings},
             'rows': rows}
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


def copy_counts(parser: argparse.ArgumentParser, text: str) -> list[int]:
  """The --copies counts (comma-separated, each at least 1) with 1, the trained pattern, always
  among them, ascending; exits naming the flag otherwise."""
  try:
    counts = {int(c) for c in text.split(',')}
  except ValueError:
    parser.error(f'--copies: {text!r} is not comma-separated integers')
  if min(counts) < 1:
    parser.error(f'--copies: need counts of at least 1, got {text!r}')
  return sorted(counts | {1})


def load_render_fn(args: argparse.Namespace, count: int, split):
  """The one-evaluation render function of the checkpoint with the grid read at `count` pattern
  copies, its model, parameters and step. The binding is read when the model is traced; the
  shared render compilations are kept per model and gin configuration
  (`train_utils.compiled_render`), so each count gets a program of its own."""
  config = configs.load_config(args.gin_configs, args.gin_bindings
                               + [f'NerfMLP.grid_pattern_copies = {count}'])
  model, params, step = cli.load_trained_model(config, split)
  render_fn = train_utils.make_render_fn(model, params)
  models.render_image(render_fn, split.rays(0), config.render_chunk_size)  # Traced now.
  return render_fn, model, params, step


def render_views(render_fn, views: list, config: configs.Config) -> np.ndarray:
  """[V, H, W, 3] linear RGB."""
  return np.stack([models.render_image(render_fn, v, config.render_chunk_size)['rgb']
                   for v in views])


def psnr(images: np.ndarray, reference: np.ndarray) -> float:
  return evaluation.masked_psnr(images, reference, np.ones(images.shape[:-1], bool))


def alternating_seconds(renders: dict, rounds: int, chunk_size: int) -> dict:
  """Median seconds of each (render_fn, rays) in `renders` (already compiled), timed in
  `rounds` rounds that visit every entry once, so that a slow spell of the machine hits all.
  Each round starts one entry later, so that no entry is timed first in every round (in a
  first try without the shift, the entry timed first read about 2x its like)."""
  seconds = {key: [] for key in renders}
  keys = list(renders)
  for round_index in range(rounds):
    shift = round_index % len(keys)
    for key in keys[shift:] + keys[:shift]:
      render_fn, rays = renders[key]
      start = time.perf_counter()
      models.render_image(render_fn, rays, chunk_size)
      seconds[key].append(time.perf_counter() - start)
  return {key: float(np.median(values)) for key, values in seconds.items()}


def write_table(path: str, summary: dict) -> None:
  names = list(summary['settings'])
  lines = [f'# {summary["name"]}: one evaluation with the grid\'s multisample pattern copied',
           '',
           f'{" ".join(summary["configs"] + summary["bindings"])}, step {summary["step"]}, '
           f'{summary["machine"]}. PSNR (dB, 8-bit sRGB) against the ground truth over the '
           f'first {summary["views"]} test view(s); time: one evaluation of the first view '
           f'over the sharp render (1 copy, {summary["sharp_seconds"]:.2f} s), medians of '
           f'{summary["rounds"]} alternating rounds.', '',
           '| copies | sharp | ' + ' | '.join(
               f'{n} ({summary["settings"][n]["blur_px"]:.1f} px) | time' for n in names) + ' |',
           '|---:|---:|' + '---:|---:|' * len(names)]
  for row in summary['rows']:
    cells = [f'{row["copies"]}', f'{row["sharp_psnr"]:.2f}']
    for n in names:
      entry = row['settings'][n]
      cells += [f'{entry["psnr"]:.2f}', f'{entry["time_ratio"]:.2f}']
    lines.append('| ' + ' | '.join(cells) + ' |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """Left: PSNR against copies per setting; right: time over the sharp render."""
  fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
  copies = [r['copies'] for r in summary['rows']]
  for index, name in enumerate(summary['settings']):
    left.plot(copies, [r['settings'][name]['psnr'] for r in summary['rows']], 'o-',
              color=f'C{index}', label=name)
    right.plot(copies, [r['settings'][name]['time_ratio'] for r in summary['rows']], 'o-',
               color=f'C{index}', label=name)
  left.plot(copies, [r['sharp_psnr'] for r in summary['rows']], 'k*--', label='sharp render')
  for axis, label in ((left, 'PSNR vs ground truth (dB)'),
                      (right, 'one evaluation / sharp render (1 copy)')):
    copies_axis(axis, copies, label)
  fig.suptitle(f'{summary["name"]} (step {summary["step"]})')
  cli.save_figure_atomic(fig, path)


def copies_axis(axis, copies: list[int], ylabel: str) -> None:
  """An axis over pattern copies (log 2, a tick at each count), gridded, with its legend."""
  axis.set_xscale('log', base=2)
  axis.set_xticks(copies, [str(c) for c in copies])
  axis.set_xlabel('copies of the multisample pattern')
  axis.set_ylabel(ylabel)
  axis.grid(alpha=0.3)
  axis.legend(fontsize=8)


if __name__ == '__main__':
  main()
