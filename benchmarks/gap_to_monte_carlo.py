"""Where and when one evaluation falls short of Monte Carlo with many samples: over training, and
near depth edges or away from them.

  python benchmarks/gap_to_monte_carlo.py --gin_configs=configs/dof_grid.gin \
      --settings dof_gauss_s0,dof_gauss_s2,dof_gauss_s5 --mc 256 --views 1 --name dof_grid_gap

For each checkpoint of a run (`--steps`, default every one Config.checkpoint_dir holds; keep more
with Config.max_checkpoints_to_keep when training) and each chosen ground-truth setting, renders
the first --views test views once per pixel and by Monte Carlo with --mc kernel samples through
the same checkpoint's sharp mode, and scores both against the ground truth (PSNR of the pooled
8-bit sRGB error): over all pixels, over those whose blur footprint spans a depth edge of the
last step's sharp render (the same pixels at every step) and over the rest
(benchmarks/edge_error.py's split), and one
evaluation against the Monte Carlo render itself (how far one evaluation is from its own model's
blur, Monte Carlo noise included). The sharp render's PSNR on the same views gives the scale.
A gap that narrows as training goes on is still being learnt; one that stays while the sharp
render improves is not closed by more of the same training. Writes results/<name>.json, .md
and .png (gap against step) after each checkpoint (an interrupted run keeps the steps it
finished), and <name>_views.png: the first view of each setting at the last step (edge_error.py's
figure: ground truth, both renders, their errors, the edge pixels).
"""

import argparse
import json

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import blur_quality
import edge_error
import render as render_command
from internal import checkpoints
from internal import cli
from internal import configs
from internal import evaluation
from internal import models
from internal import train_utils

REGIONS = edge_error.REGIONS


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--steps', default='',
                      help='checkpoint steps, comma-separated (default: every saved one)')
  parser.add_argument('--mc', type=int, default=256, help='Monte Carlo samples per pixel')
  parser.add_argument('--views', type=int, default=1, help='test views scored (the first ones)')
  parser.add_argument('--relative_jump', type=float, default=0.12,
                      help="edge pixels' depth variation within the footprint (edge_error.py)")
  args = parser.parse_args()
  if args.views < 1 or args.mc < 1:
    parser.error(f'--views, --mc: must be at least 1, got {args.views}, {args.mc}')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  if config.checkpoint_step is not None:
    parser.error('Config.checkpoint_step: this script picks the checkpoints (--steps)')
  split = cli.load_split(config, 'test')
  args.views = min(args.views, len(split.names))
  steps = chosen_steps(parser, config.checkpoint_dir, args.steps)
  rows = []
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'filter': args.filter, 'mc': args.mc, 'views': args.views,
             'relative_jump': args.relative_jump, 'mask_step': steps[-1],
             'machine': render_command.machine_name(), 'rows': rows}
  masks = settings = None
  # The last step first: its sharp render's depth edges are the regions of every step (an
  # early checkpoint's depth is rough), and its figure is the one written.
  for step in [steps[-1]] + steps[:-1]:
    config = configs.load_config(args.gin_configs,
                                 args.gin_bindings + [f'Config.checkpoint_step = {step}'])
    model, params, _ = cli.load_trained_model(config, split)
    kernels = blur_quality.filter_kernels(model, args.filter)
    if settings is None:
      settings = blur_quality.settings_of_kernels(kernels, args.settings, config.data_dir)
    step_rows, panels, masks = checkpoint_rows(step, model, params, kernels, settings, split,
                                               config, args, masks)
    rows.extend(step_rows)
    rows.sort(key=lambda r: r['step'])
    stem = benchmark_io.write_results(args.name, summary, write_table, write_plot)
    if step == steps[-1]:
      edge_error.write_figure(stem + '_views.png',
                              dict(summary, name=f'{args.name}, step {step}'), panels)


def chosen_steps(parser: argparse.ArgumentParser, checkpoint_dir: str | None,
                 text: str) -> list[int]:
  """The checkpoint steps to score, ascending: those named in `text` (each must be saved), else
  every saved one; anything else ends the program through `parser.error`."""
  saved = checkpoints.saved_steps(checkpoint_dir) if checkpoint_dir else []
  if not saved:
    parser.error(f'Config.checkpoint_dir: {checkpoint_dir!r} holds no checkpoint (train first)')
  if not text:
    return saved
  try:
    steps = sorted({int(s) for s in text.split(',')})
  except ValueError:
    parser.error(f'--steps: {text!r} is not comma-separated steps')
  missing = [s for s in steps if s not in saved]
  if missing:
    parser.error(f'--steps: {checkpoint_dir} holds no checkpoint {missing}; it holds {saved}')
  return steps


def checkpoint_rows(step: int, model, params, kernels: tuple, settings: list[dict], split,
                    config: configs.Config, args: argparse.Namespace,
                    masks: dict | None) -> tuple[list[dict], list[tuple], dict]:
  """One row per setting for the checkpoint at `step` (see the module docstring); the first
  view's (setting, ground truth, one evaluation, Monte Carlo, edge mask) per setting; and the
  edge masks [V, H, W] by setting: `masks` where given, else this step's."""
  render_fn = train_utils.make_render_fn(model, params)
  mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc, seed=args.mc)
  base_views = [split.rays(i) for i in range(args.views)]  # args.views <= the split's views.
  sharp = [models.render_image(render_fn, v, config.render_chunk_size) for v in base_views]
  sharp_rgb = np.stack([s['rgb'] for s in sharp])
  sharp_psnr = evaluation.masked_psnr(sharp_rgb, np.stack(split.images[:args.views]),
                                      np.ones(sharp_rgb.shape[:-1], bool))
  if masks is None:
    masks = {s['name']: edge_error.edge_masks(
        sharp, edge_error.footprint_radius_px(blur_quality.blur_px(s)), args.relative_jump,
        split.far) for s in settings}
  rows, panels = [], []
  for setting in settings:
    name = setting['name']
    gt, ours, mc = edge_error.render_setting(setting, base_views, split, config, render_fn,
                                             mc_fn)
    row = {'step': step, 'setting': name, 'parameters': blur_quality.parameters(setting),
           'blur_px': blur_quality.blur_px(setting), 'sharp_psnr': sharp_psnr,
           **gap_scores(gt, ours, mc, masks[name])}
    rows.append(row)
    panels.append((name, gt[0], ours[0], mc[0], masks[name][0]))
    print(json.dumps(row), flush=True)
  return rows, panels, masks


def gap_scores(gt: np.ndarray, ours: np.ndarray, mc: np.ndarray, masks: np.ndarray) -> dict:
  """edge_error.region_scores of one evaluation and Monte Carlo (key 'mc'), their 'gap' (ours -
  MC, dB) per region, and 'ours_vs_mc_psnr': one evaluation scored against the Monte Carlo
  render. Images [V, H, W, 3] linear RGB, masks [V, H, W] bool."""
  scores = edge_error.region_scores(gt, ours, mc, masks, 'mc')
  return {**scores, 'gap': {r: scores[r]['ours'] - scores[r]['mc'] for r in REGIONS},
          'ours_vs_mc_psnr': evaluation.masked_psnr(ours, mc, np.ones_like(masks))}


def write_table(path: str, summary: dict) -> None:
  lines = [f'# {summary["name"]}: one evaluation against Monte Carlo {summary["mc"]}, over '
           'training, by region', '',
           f'{" ".join(summary["configs"] + summary["bindings"])}, {summary["machine"]}. PSNR '
           f'(dB, 8-bit sRGB) against the ground truth over the first {summary["views"]} test '
           f'view(s); "sharp": the sharp render against the sharp test images. Gap: one '
           f'evaluation minus Monte Carlo {summary["mc"]} (same model, same checkpoint); edge '
           'pixels: the depth of step '
           f'{summary["mask_step"]}\'s sharp render varies by more than '
           f'{summary["relative_jump"]:.0%} within the blur footprint (the same pixels at every '
           'step). "Ours vs MC": one evaluation scored against the Monte Carlo render (its '
           'noise included).', '',
           '| step | setting | blur px | sharp | ours | MC | gap | edge pixels | gap at edges | '
           'gap elsewhere | ours vs MC |',
           '|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
  for r in summary['rows']:
    lines.append(f'| {r["step"]} | {r["setting"]} | {r["blur_px"]:.1f} | '
                 f'{r["sharp_psnr"]:.2f} | {r["all"]["ours"]:.2f} | {r["all"]["mc"]:.2f} | '
                 f'{r["gap"]["all"]:+.2f} | {r["edge_fraction"]:.0%} | '
                 f'{r["gap"]["edge"]:+.2f} | {r["gap"]["smooth"]:+.2f} | '
                 f'{r["ours_vs_mc_psnr"]:.2f} |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """Left: one evaluation and Monte Carlo PSNR against step; right: their gap by region."""
  fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4), dpi=120)
  names = list(dict.fromkeys(r['setting'] for r in summary['rows']))
  for index, name in enumerate(names):
    rows = [r for r in summary['rows'] if r['setting'] == name]
    steps = [r['step'] for r in rows]
    colour = f'C{index}'
    left.plot(steps, [r['all']['ours'] for r in rows], 'o-', color=colour,
              label=f'{name}: one evaluation')
    left.plot(steps, [r['all']['mc'] for r in rows], 's--', color=colour,
              label=f'{name}: MC {summary["mc"]}')
    for region, style in zip(REGIONS, ('o-', '^:', 'v-.')):
      right.plot(steps, [r['gap'][region] for r in rows], style, color=colour,
                 label=f'{name}: {region}')
  rows = [r for r in summary['rows'] if r['setting'] == names[0]]
  left.plot([r['step'] for r in rows], [r['sharp_psnr'] for r in rows], 'k*-', lw=2,
            label='sharp render vs sharp ground truth')
  right.axhline(-1.0, color='grey', lw=0.8, label='-1 dB (within 1 dB of Monte Carlo)')
  left.set(xlabel='training step', ylabel='PSNR (dB)', title='against the ground truth')
  right.set(xlabel='training step', ylabel='one evaluation - Monte Carlo (dB)',
            title='gap: all pixels, at depth edges, elsewhere')
  left.legend(fontsize=6)
  right.legend(fontsize=6, ncol=2)
  fig.suptitle(f'{summary["name"]} ({summary["machine"]})', fontsize=8)
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
