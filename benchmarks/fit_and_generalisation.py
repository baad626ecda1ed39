"""Whether one evaluation's distance from its own model's blur is a matter of fit or of
generalisation: one evaluation against Monte Carlo through the same weights, on training views
(the rays the model was fitted on) and on test views (new rays).

  python benchmarks/fit_and_generalisation.py --gin_configs=configs/dof_grid.gin \
      --settings dof_gauss_s2 --train_views 0,37 --test_views 0 --copies 1,2 --name dof_grid_fit

For each chosen ground-truth setting (only its kernel parameters: no ground truth is read, so
training views can be scored) and each view, renders Monte Carlo with --mc kernel samples
through the checkpoint's sharp mode once, with the trained pattern, and one evaluation with the
NeRF grid read at each of --copies pattern copies (as pattern_copies.py does), and scores one
evaluation against that Monte Carlo render (PSNR of the pooled 8-bit sRGB error, Monte Carlo's
noise included: the same score as gap_to_monte_carlo.py's "ours vs MC"); with --mc_noise, a
second Monte Carlo render of other kernel samples against the first measures that noise (two
independent renders differ by twice the noise power of one, 3 dB below it). The sharp render
against the view's photo gives the scale. Training views as far from Monte Carlo as test views:
the model does not render its own blur even on the rays it was trained on (capacity,
optimisation or the training target); training views much closer: generalisation to new rays.
Writes results/<name>.json, .md and .png.
"""

import argparse
import json

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import blur_quality
import pattern_copies
import render as render_command
from internal import cli
from internal import configs
from internal import train_utils

SPLITS = ('train', 'test')


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--train_views', default='0', help='training views, comma-separated')
  parser.add_argument('--test_views', default='0', help='test views, comma-separated')
  parser.add_argument('--copies', default='1,2',
                      help='pattern copies of one evaluation, comma-separated (1: as trained)')
  parser.add_argument('--mc', type=int, default=256, help='Monte Carlo samples per pixel')
  parser.add_argument('--mc_noise', action='store_true',
                      help='also render each view by Monte Carlo with other samples, and score '
                      'the two Monte Carlo renders against each other')
  args = parser.parse_args()
  if args.mc < 1:
    parser.error(f'--mc: must be at least 1, got {args.mc}')
  copies = pattern_copies.copy_counts(parser, args.copies)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  splits = {name: cli.load_split(config, name) for name in SPLITS}
  views = {name: chosen_views(parser, f'--{name}_views', getattr(args, f'{name}_views'),
                              len(splits[name].names)) for name in SPLITS}
  monte_carlo, mc_noise, settings, rows, step = {}, {}, None, [], None
  for count in copies:
    render_fn, model, params, step = pattern_copies.load_render_fn(args, count, splits['test'])
    if settings is None:  # Monte Carlo through the trained pattern (copies = 1), once per view.
      kernels = blur_quality.filter_kernels(model, args.filter)
      settings = blur_quality.settings_of_kernels(kernels, args.settings, config.data_dir)
      mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc,
                                                     seed=args.mc)
      if args.mc_noise:  # Other kernel samples: another seed.
        other_mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc,
                                                             seed=2 * args.mc)
    for split_name in SPLITS:
      split = splits[split_name]
      for view in views[split_name]:
        rays = split.rays(view)
        sharp = pattern_copies.psnr(pattern_copies.render_views(render_fn, [rays], config),
                                    np.asarray(split.images[view])[None])
        for setting in settings:
          blurred = blur_quality.with_setting(rays, setting, split)
          key = (setting['name'], split_name, view)
          if key not in monte_carlo:
            monte_carlo[key] = pattern_copies.render_views(mc_fn, [blurred], config)
            if args.mc_noise:
              name = '/'.join(map(str, key))
              mc_noise[name] = pattern_copies.psnr(
                  pattern_copies.render_views(other_mc_fn, [blurred], config), monte_carlo[key])
              print(json.dumps({'mc_vs_mc': {name: mc_noise[name]}}), flush=True)
          rows.append({'copies': count, 'setting': setting['name'], 'split': split_name,
                       'view': view, 'sharp_vs_photo': sharp,
                       'ours_vs_mc': pattern_copies.psnr(
                           pattern_copies.render_views(render_fn, [blurred], config),
                           monte_carlo[key])})
          print(json.dumps(rows[-1]), flush=True)
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'filter': args.filter, 'mc': args.mc, 'step': step, 'copies': copies,
             'views': views, 'mc_vs_mc': mc_noise, 'machine': render_command.machine_name(),
             'settings': {s['name']: {'blur_px': blur_quality.blur_px(s),
                                      'parameters': blur_quality.parameters(s)}
                          for s in settings},
             'rows': rows}
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


def chosen_views(parser: argparse.ArgumentParser, flag: str, text: str, count: int) -> list[int]:
  """The view indices of `text` (comma-separated, each below the split's `count` views), in
  ascending order without repeats; exits naming the flag and the split's size otherwise."""
  try:
    values = sorted({int(v) for v in text.split(',')})
  except ValueError:
    parser.error(f'{flag}: {text!r} is not comma-separated view indices')
  if values[0] < 0 or values[-1] >= count:
    parser.error(f'{flag}: views are 0 to {count - 1}, got {text!r}')
  return values


def split_means(summary: dict) -> dict:
  """{(copies, setting, split): mean 'ours_vs_mc' over that split's views} (the mean of the
  views' PSNRs)."""
  groups = {}
  for row in summary['rows']:
    groups.setdefault((row['copies'], row['setting'], row['split']), []).append(
        row['ours_vs_mc'])
  return {key: float(np.mean(values)) for key, values in groups.items()}


def write_table(path: str, summary: dict) -> None:
  means = split_means(summary)
  copies = summary['copies']
  noise = summary.get('mc_vs_mc') or {}  # Results before --mc_noise have no such key.
  noise_header = ' MC vs MC, other samples |' if noise else ''
  lines = [f'# {summary["name"]}: one evaluation against Monte Carlo {summary["mc"]} through '
           'the same weights, on training and test views', '',
           f'{" ".join(summary["configs"] + summary["bindings"])}, step {summary["step"]}, '
           f'{summary["machine"]}. PSNR (dB, 8-bit sRGB) of one evaluation against the Monte '
           f'Carlo render of the same view and setting (its noise included), with the NeRF grid '
           f'read at each number of pattern copies; "sharp": the sharp render against the '
           'view\'s photo.', '',
           '| setting | blur px | split | view | sharp | ' +
           ' | '.join(f'ours vs MC, {c} cop{"y" if c == 1 else "ies"}' for c in copies) + ' |'
           + noise_header,
           '|---|---:|---|---:|---:|' + '---:|' * (len(copies) + bool(noise))]
  by_view = {}
  for row in summary['rows']:
    by_view.setdefault((row['setting'], row['split'], row['view']), {})[row['copies']] = row
  for (setting, split, view), entries in by_view.items():
    first = entries[copies[0]]
    lines.append(f'| {setting} | {summary["settings"][setting]["blur_px"]:.1f} | {split} | '
                 f'{view} | {first["sharp_vs_photo"]:.2f} | ' +
                 ' | '.join(f'{entries[c]["ours_vs_mc"]:.2f}' for c in copies) + ' |' +
                 (f' {noise[f"{setting}/{split}/{view}"]:.2f} |' if noise else ''))
  for setting in summary['settings']:
    for split in SPLITS:
      lines.append(f'| {setting} | | {split}, mean | | | ' +
                   ' | '.join(f'{means[(c, setting, split)]:.2f}' for c in copies) + ' |' +
                   (' |' if noise else ''))
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """One evaluation vs Monte Carlo against the pattern copies, a line per setting and split."""
  means = split_means(summary)
  copies = summary['copies']
  fig, axis = plt.subplots(figsize=(6, 4), dpi=120)
  for index, setting in enumerate(summary['settings']):
    for split, style in zip(SPLITS, ('o-', 's--')):
      axis.plot(copies, [means[(c, setting, split)] for c in copies], style, color=f'C{index}',
                label=f'{setting}, {split} views')
  pattern_copies.copies_axis(axis, copies, f'one evaluation vs Monte Carlo {summary["mc"]} (dB)')
  axis.set_title(f'{summary["name"]} (step {summary["step"]})')
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
