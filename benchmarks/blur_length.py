"""How the one-evaluation image's error grows with the length of the blur, without ground truth.

  python benchmarks/blur_length.py --gin_configs=configs/motion_grid.gin --name motion_grid_length
  python benchmarks/blur_length.py --gin_configs=configs/dof_grid.gin --name dof_grid_length

Scales each ground-truth setting of the model's filter (motion: the twist xi; lens: the aperture A
at its focus F) by 0.25 ... 1.5 and scores the one-evaluation render against Monte Carlo with
`--mc` kernel samples per pixel through the same model (PSNR on 8-bit sRGB, first `--views` test
views). Both images come from one trained field, so the score isolates the one-evaluation
approximation (one Gaussian per sample, its encoding, the conditioning) from the field's own
error, and scales beyond 1 show how it extrapolates past the training prior's typical range.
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
import render as render_command
from internal import cli
from internal import configs
from internal import evaluation
from internal import models
from internal import train_utils

SCALES = (0.25, 0.5, 0.75, 1.0, 1.5)


def scaled(setting: dict, scale: float) -> dict:
  """The setting with its blur scaled: the twist (motion) or the aperture (lens)."""
  out = dict(setting)
  if 'xi' in setting:
    out['xi'] = [scale * x for x in setting['xi']]
  if 'A' in setting:
    out['A'] = scale * setting['A']
  return out


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  parser.add_argument('--name', required=True)
  parser.add_argument('--filter', choices=['lens', 'motion'], default=None,
                      help='default: the model\'s only filter')
  parser.add_argument('--mc', type=int, default=64, help='Monte Carlo samples of the reference')
  parser.add_argument('--views', type=int, default=2)
  args = parser.parse_args()
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, step = cli.load_trained_model(config, split)
  which = args.filter or ('motion' if any(f.field == 'motion' for f in model.filters) else 'lens')
  kernels = blur_quality.filter_kernels(model, which)
  settings = blur_quality.settings_of_kernels(kernels, '', config.data_dir)
  ours_fn = train_utils.make_render_fn(model, params)
  mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc, seed=1)
  chunk = config.render_chunk_size

  rows = []
  for setting in settings:
    scores = []
    for scale in SCALES:
      views = [blur_quality.with_setting(split.rays(i), scaled(setting, scale), split)
               for i in range(args.views)]
      scores.append(float(np.mean([evaluation.image_metrics(
          np.asarray(models.render_image(ours_fn, v, chunk)['rgb']),
          np.asarray(models.render_image(mc_fn, v, chunk)['rgb']))['psnr'] for v in views])))
    rows.append({'setting': setting['name'], 'parameters': blur_quality.parameters(setting),
                 'blur_px': blur_quality.blur_px(setting),
                 'psnr_vs_mc': dict(zip(SCALES, scores))})
    print(json.dumps(rows[-1]), flush=True)

  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'step': step, 'filter': which, 'mc': args.mc, 'views': args.views,
             'machine': render_command.machine_name(), 'scales': SCALES, 'settings': rows}
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


def write_table(path: str, summary: dict) -> None:
  scales = summary['scales']
  lines = [f'# {summary["name"]}: one evaluation against Monte Carlo {summary["mc"]} of the same '
           'model, blur scaled', '',
           f'{" ".join(summary["configs"])} {" ".join(summary["bindings"])}, step '
           f'{summary["step"]}, {summary["machine"]}. PSNR (dB, 8-bit sRGB) of the '
           f'one-evaluation render against Monte Carlo with {summary["mc"]} samples, mean over '
           f'{summary["views"]} test views; each column scales the setting\'s blur (twist or '
           'aperture).', '',
           '| setting | parameters | blur px at 1 | ' + ' | '.join(f'x{s:g}' for s in scales)
           + ' |', '|---|---|---:|' + '---:|' * len(scales)]
  for row in summary['settings']:
    lines.append(f'| {row["setting"]} | {row["parameters"]} | {row["blur_px"]} | '
                 + ' | '.join(f'{row["psnr_vs_mc"][s]:.2f}' for s in scales) + ' |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  fig, ax = plt.subplots(figsize=(6, 4))
  for row in summary['settings']:
    ax.plot(summary['scales'], [row['psnr_vs_mc'][s] for s in summary['scales']], 'o-',
            label=row['setting'])
  ax.axvline(1.0, color='grey', lw=0.5)
  ax.set_xlabel('blur scale (1 = the ground-truth setting)')
  ax.set_ylabel(f'PSNR vs MC {summary["mc"]} (dB)')
  ax.set_title(summary['name'], fontsize=9)
  ax.legend(fontsize=7)
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
