"""Run time against error for depth of field and motion blur, every method in one run.

  python benchmarks/time_vs_error.py --quick        # CPU, 2 settings per filter, N up to 32
  python benchmarks/time_vs_error.py                # every ground-truth setting, N up to 256

Needs, per filter, a model trained with the filtered MLE loss and the same model trained with
the L2 loss. The defaults are the grid-encoded models (the README's main job, and its CPU
choice); --dof_configs / --motion_configs and the checkpoint flags take any other (the IPE
models: configs/dof.gin, configs/motion.gin):

  python train.py --gin_configs=configs/dof_grid.gin
  python train.py --gin_configs=configs/dof_grid.gin --gin_bindings="Config.data_loss='mse'" \
      --gin_bindings="Config.checkpoint_dir='runs/dof_grid_l2'"
  (and the same with configs/motion_grid.gin, runs/motion_grid, runs/motion_grid_l2)

On the bundled scene's ground truth (Gaussian-aperture depth of field; camera motion), for each
setting, renders the test views with
  (a) ours: one evaluation per pixel of the filtered model, the filter's parameters as input;
  (b) Monte Carlo with N = 1, 2, 4, ... kernel samples per pixel through the same model's sharp
      mode (lens rays, or poses along the exposure), averaged in linear RGB;
  (c) a post-process: the sharp render blurred by splatting each pixel along its rendered depth's
      kernel (internal/depth_blur.py), timed with the sharp render it needs;
  (d) the same filtered training with the L2 loss instead of the filtered MLE loss;
  (e) ours with the kernel split into K parts, each part rendered in one evaluation with its
      own smaller blur: K evaluations per pixel (motion: the exposure in K equal parts,
      --motion_parts; depth of field: the Gaussian aperture as K = 4 or 9 narrower ones,
      --dof_parts);
and scores each against the ground truth (PSNR, SSIM on 8-bit sRGB), timing it (median seconds
per image, compilation excluded). Every timed render is followed by a sharp render of the same
model (the yardstick), and each method's time is also read as the median of its seconds over the
mean of the yardstick's on either side, so that methods timed minutes apart on a machine whose
speed drifts compare as if timed at the same moment (one evaluation and the sharp render, of
equal cost, once read 1.19x apart in one run). `speedup_vs_mc_at_equal_psnr` is the Monte Carlo
time needed to reach our PSNR (interpolated linearly in PSNR against log time on its curve of
means over the settings) over our time, both in yardstick units. Writes
benchmarks/results/<name>.{json,md,png}; the JSON and the table
hold the run's wall time (model loading and compilation included).
"""

import argparse
import dataclasses
import json
import math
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
from internal import depth_blur
from internal import evaluation
from internal import filters
from internal import train_utils


# Per filter: the kernel type, the ground-truth kind, defaults, and the settings of --quick.
# parts: what the kernel is split into (`parts_key` in the JSON, `word` in the table).
FILTERS = {
    'dof': dict(kernel=filters.LensFilter, kind='gaussian_aperture', configs='configs/dof_grid.gin',
                checkpoint='runs/dof_grid', l2_checkpoint='runs/dof_grid_l2',
                quick_settings=('dof_gauss_s1', 'dof_gauss_s4'),
                parts_key='aperture_parts', parts_word='aperture',
                make_parts_fn=train_utils.make_aperture_parts_render_fn),
    'motion': dict(kernel=filters.MotionFilter, kind='motion', configs='configs/motion_grid.gin',
                   checkpoint='runs/motion_grid', l2_checkpoint='runs/motion_grid_l2',
                   quick_settings=('motion_s1', 'motion_s2'),
                   parts_key='exposure_parts', parts_word='exposure',
                   make_parts_fn=train_utils.make_exposure_parts_render_fn),
}
POSTPROCESS_SAMPLES = 256  # Lens points or exposure times splatted per pixel.


def parse_args() -> argparse.Namespace:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--quick', action='store_true',
                      help='two settings per filter, 2 views, N up to 32 (2-core CPU: 13-15 '
                      'minutes on its slow days; Monte Carlo 64 would add 40%%: '
                      '--mc 1,2,4,8,16,32,64)')
  parser.add_argument('--filters', default='dof,motion')
  parser.add_argument('--mc', default=None, help='Monte Carlo samples per pixel, e.g. 1,2,4')
  parser.add_argument('--views', type=int, default=None, help='test views scored (>= 2)')
  parser.add_argument('--name', default='time_vs_error')
  parser.add_argument('--motion_parts', default='2,4',
                      help='motion: also render with the exposure split into K parts, each in '
                      'one evaluation (K evaluations per pixel); "" for none')
  parser.add_argument('--dof_parts', default='4,9',
                      help='depth of field: also render with the Gaussian aperture split into K '
                      '= 4 or 9 parts, each in one evaluation; "" for none')
  parser.add_argument('--gin_bindings', action='append', default=[],
                      help='extra gin bindings for every model (e.g. a full-size data_dir)')
  for name, spec in FILTERS.items():
    parser.add_argument(f'--{name}_configs', default=spec['configs'])
    parser.add_argument(f'--{name}_checkpoint', default=spec['checkpoint'])
    parser.add_argument(f'--{name}_l2_checkpoint', default=spec['l2_checkpoint'],
                        help='"none": leave the L2-loss model out')
  args = parser.parse_args()
  args.mc = [int(n) for n in (args.mc or ('1,2,4,8,16,32' if args.quick
                                          else '1,2,4,8,16,32,64,128,256')).split(',')]
  args.motion_parts = cli.parse_part_counts(parser, '--motion_parts', args.motion_parts,
                                            'exposure')
  args.dof_parts = cli.parse_part_counts(parser, '--dof_parts', args.dof_parts, 'aperture')
  args.views = args.views or (2 if args.quick else 4)
  if args.views < 2:
    parser.error('--views: needs at least 2 (the first view\'s time includes compilation)')
  return args


def load(config: configs.Config, split: datasets.SceneSplit, checkpoint_dir: str):
  """The model and parameters of the newest checkpoint in `checkpoint_dir` (or of the step of
  `Config.checkpoint_step`, in each of the folders: they must all hold it)."""
  model, params, step = cli.load_trained_model(
      dataclasses.replace(config, checkpoint_dir=checkpoint_dir), split)
  return model, params, step


def postprocess(setting: dict, split: datasets.SceneSplit, kernel):
  """The depth-driven blur of a sharp rendering, as a `finish` hook of time_and_score."""
  def finish(out: dict, index: int) -> np.ndarray:
    depth = np.asarray(out['depth'], np.float64)
    fx, fy = split.intrinsics[index][:2]
    if setting['kind'] == 'motion':
      twist = np.asarray(setting['xi'], np.float64) * np.array([1, 1, 1] + [split.world_scale] * 3)
      targets = depth_blur.motion_targets(depth, twist, split.intrinsics[index],
                                          POSTPROCESS_SAMPLES)
    else:
      points = (setting['A'] * split.world_scale
                * depth_blur.unit_lens_points(POSTPROCESS_SAMPLES, kernel.aperture_shape))
      targets = depth_blur.lens_targets(depth, setting['F'] * split.world_scale, points, fx, fy)
    return depth_blur.splat(np.asarray(out['rgb'], np.float64), targets)
  return finish


def time_to_reach(target: float, seconds: list[float], psnrs: list[float]) -> float | None:
  """Time at which a curve (in increasing time) first reaches `target` dB, interpolating PSNR
  linearly in log time; the first point's time if it is already there; None if never."""
  for i, (t, p) in enumerate(zip(seconds, psnrs)):
    if p >= target:
      if i == 0:
        return t
      frac = (target - psnrs[i - 1]) / (p - psnrs[i - 1])
      return math.exp(math.log(seconds[i - 1]) + frac * (math.log(t) - math.log(seconds[i - 1])))
  return None


# The time that speedups compare: per image, in sharp renders of the same model timed alongside.
TIME_KEY = 'yardstick_ratio'


def speedup(ours: dict, mc: dict[int, dict]) -> dict:
  """speedup_vs_mc_at_equal_psnr (or None and a reason) of our point against an MC curve, each
  point's time being its TIME_KEY."""
  ns = sorted(mc)
  needed = time_to_reach(ours['psnr'], [mc[n][TIME_KEY] for n in ns],
                         [mc[n]['psnr'] for n in ns])
  if needed is None:
    best = max(ns, key=lambda n: mc[n]['psnr'])
    return {'speedup_vs_mc_at_equal_psnr': None,
            'reason': f'Monte Carlo never reaches our {ours["psnr"]:.2f} dB (best: '
                      f'{mc[best]["psnr"]:.2f} dB with N = {best}); speedup > '
                      f'{mc[ns[-1]][TIME_KEY] / ours[TIME_KEY]:.0f}x'}
  reached_at_first = mc[ns[0]]['psnr'] >= ours['psnr']
  return {'speedup_vs_mc_at_equal_psnr': needed / ours[TIME_KEY],
          f'mc_{TIME_KEY}_at_our_psnr': needed,
          'reason': (f'Monte Carlo with N = {ns[0]} already reaches our PSNR (the ratio is an '
                     'upper bound)') if reached_at_first else None}


def benchmark_filter(name: str, args: argparse.Namespace) -> dict:
  spec = FILTERS[name]
  config = configs.load_config([getattr(args, f'{name}_configs')], args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, step = load(config, split, getattr(args, f'{name}_checkpoint'))
  l2_checkpoint = getattr(args, f'{name}_l2_checkpoint')
  l2_fn, l2_step = None, None
  if l2_checkpoint != 'none':
    l2_model, l2_params, l2_step = load(config, split, l2_checkpoint)
    l2_fn = train_utils.make_render_fn(l2_model, l2_params)
  kernel = next(f for f in model.filters if isinstance(f, spec['kernel']))
  settings = [s for s in datasets.ground_truth_settings(config.data_dir)
              if s['kind'] == spec['kind']
              and (not args.quick or s['name'] in spec['quick_settings'])]
  if not settings:
    raise SystemExit(f'{config.data_dir}: no ground truth of kind {spec["kind"]!r}')
  chunk = config.render_chunk_size
  sharp_views = [split.rays(i) for i in range(args.views)]
  ours_fn = train_utils.make_render_fn(model, params)
  yardstick = lambda: evaluation.render_seconds(ours_fn, sharp_views[0], chunk)
  yardstick()  # Compiles it.
  score = lambda fn, views_, gt_, finish=None: evaluation.time_and_score(
      fn, views_, gt_, chunk, finish, yardstick=yardstick)
  parts_key = spec['parts_key']
  parts_fns = {k: spec['make_parts_fn'](model, params, k) for k in getattr(args, f'{name}_parts')}
  # Built once for every setting: each make_*_fn jit-compiles its own function.
  mc_fns = {n: train_utils.make_monte_carlo_render_fn(model, params, (kernel,), n, seed=n)
            for n in args.mc}

  per_setting = []
  for setting in settings:
    gt = datasets.load_ground_truth(config.data_dir, setting, args.views, config.background)
    views = [blur_quality.with_setting(v, setting, split) for v in sharp_views]
    entry = {'setting': setting['name'], 'parameters': blur_quality.parameters(setting),
             'ours': score(ours_fn, views, gt),
             'sharp_render': score(ours_fn, sharp_views, gt),
             'postprocess': score(ours_fn, sharp_views, gt, postprocess(setting, split, kernel)),
             'monte_carlo': {}}
    if l2_fn is not None:
      entry['l2_loss'] = score(l2_fn, views, gt)
    if parts_fns:
      entry[parts_key] = {k: score(fn, views, gt) for k, fn in parts_fns.items()}
    for n, mc_fn in mc_fns.items():
      entry['monte_carlo'][n] = score(mc_fn, views, gt)
    entry.update(speedup(entry['ours'], entry['monte_carlo']))
    per_setting.append(entry)
    print(json.dumps(entry), flush=True)

  means = {key: mean_over(per_setting, key) for key in METHOD_LABELS if key in per_setting[0]}
  means['monte_carlo'] = {n: mean_over([e['monte_carlo'] for e in per_setting], n)
                          for n in args.mc}
  if parts_fns:
    means[parts_key] = {k: mean_over([e[parts_key] for e in per_setting], k) for k in parts_fns}
  result = {'configs': getattr(args, f'{name}_configs'), 'step': step, 'l2_step': l2_step,
            'parts_key': parts_key, 'parts_word': spec['parts_word'],
            'kernel': type(kernel).__name__, 'views': args.views,
            'settings': per_setting, 'mean': means,
            **speedup(means['ours'], means['monte_carlo'])}
  if parts_fns:
    result[f'{parts_key}_speedup_vs_mc_at_equal_psnr'] = {
        k: speedup(m, means['monte_carlo']) for k, m in means[parts_key].items()}
  return result


def mean_over(entries: list[dict], key) -> dict:
  """Means of psnr, ssim, seconds_per_image and the TIME_KEY of entries[i][key]."""
  return {m: float(np.mean([e[key][m] for e in entries]))
          for m in ('psnr', 'ssim', 'seconds_per_image', TIME_KEY)}


METHOD_LABELS = {'ours': 'ours (one evaluation)', 'postprocess': 'post-process (depth splat)',
                 'l2_loss': 'same, L2 loss', 'sharp_render': 'sharp render (no blur)'}


def write_table(path: str, summary: dict) -> None:
  lines = [f'# Run time against error ({summary["machine"]})', '',
           'Mean over the settings listed, test views scored against the ground truth '
           '(8-bit sRGB). Seconds per image: median, compilation excluded. '
           + ('"x sharp": the median of each render\'s time over that of the sharp renders '
              'timed just before and after it (the speedups compare these). '
              if summary.get('time_key') == TIME_KEY else
              'The speedups compare seconds (a run from before the sharp-render yardstick). ')
           + f'{"`--quick`" if summary["quick"] else "Full run"}.'
           + (f' The whole run took {summary["wall_seconds"] / 60:.1f} minutes (loading and '
              'compilation included).' if 'wall_seconds' in summary else ''), '']
  for name, result in summary['filters'].items():
    means = result['mean']
    ratio = result['speedup_vs_mc_at_equal_psnr']
    lines += [f'## {name} ({result["configs"]}, step {result["step"]}, {result["views"]} views, '
              f'settings: {", ".join(e["setting"] for e in result["settings"])})', '',
              '| method | seconds / image | x sharp | PSNR | SSIM |',
              '|---|---:|---:|---:|---:|']
    row = lambda label, m: (f'| {label} | {m["seconds_per_image"]:.3f} | '
                            + (f'{m[TIME_KEY]:.2f}' if TIME_KEY in m else '-')
                            + f' | {m["psnr"]:.2f} | {m["ssim"]:.4f} |')
    for key, label in METHOD_LABELS.items():
      lines.append(row(label, means[key]) if key in means else f'| {label} | not run | | | |')
    parts_key, word = result['parts_key'], result['parts_word']
    for k, m in means.get(parts_key, {}).items():
      lines.append(row(f'ours, {word} in {k} parts ({k} evaluations)', m))
    for n, m in means['monte_carlo'].items():
      lines.append(row(f'Monte Carlo N = {n}', m))
    lines += ['', f'**speedup_vs_mc_at_equal_psnr: '
                  f'{"null" if ratio is None else f"{ratio:.1f}x"}**'
                  + (f' ({result["reason"]})' if result.get('reason') else ''), '']
    for k, r in result.get(f'{parts_key}_speedup_vs_mc_at_equal_psnr', {}).items():
      ratio_k = r['speedup_vs_mc_at_equal_psnr']
      lines += [f'speedup at equal PSNR, {word} in {k} parts: '
                + ('null' if ratio_k is None else f'{ratio_k:.1f}x')
                + (f' ({r["reason"]})' if r.get('reason') else ''), '']
    lines += ['| setting | ours PSNR | speedup vs MC at equal PSNR |', '|---|---:|---:|']
    for e in result['settings']:
      r = e['speedup_vs_mc_at_equal_psnr']
      lines.append(f'| {e["setting"]} ({e["parameters"]}) | {e["ours"]["psnr"]:.2f} | '
                   + (f'{r:.1f}x' if r is not None else 'null: ' + e['reason']) + ' |')
    lines.append('')
  cli.write_text_atomic(path, '\n'.join(lines))
  print('\n'.join(lines))


def write_plot(path: str, summary: dict) -> None:
  panels = summary['filters']
  fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), dpi=120,
                           squeeze=False)
  markers = {'ours': ('*', 'C3', 15), 'postprocess': ('s', 'C2', 8), 'l2_loss': ('^', 'C1', 8),
             'sharp_render': ('x', 'k', 8)}
  for ax, (name, result) in zip(axes[0], panels.items()):
    means = result['mean']
    mc = means['monte_carlo']
    ax.plot([m[TIME_KEY] for m in mc.values()], [m['psnr'] for m in mc.values()],
            'o-', color='C0', label='Monte Carlo, N = ' + ', '.join(str(n) for n in mc))
    for key, (marker, colour, size) in markers.items():
      if key not in means:
        continue
      ax.plot([means[key][TIME_KEY]], [means[key]['psnr']], marker, color=colour,
              markersize=size, label=METHOD_LABELS[key], linestyle='none')
    parts = means.get(result['parts_key'], {})
    if parts:
      points = [means['ours']] + list(parts.values())
      ax.plot([p[TIME_KEY] for p in points], [p['psnr'] for p in points], '*--',
              color='C4', markersize=10,
              label=f'ours, {result["parts_word"]} in 1, '
              + ', '.join(map(str, parts)) + ' parts')
    ratio = result['speedup_vs_mc_at_equal_psnr']
    if ratio is not None:
      ax.axhline(means['ours']['psnr'], color='C3', lw=0.5, ls=':')
      ax.annotate(f'{ratio:.0f}x faster than MC\nat equal PSNR',
                  (means['ours'][TIME_KEY], means['ours']['psnr']),
                  textcoords='offset points', xytext=(10, -30), fontsize=8)
    ax.set_xscale('log')
    ax.set_xlabel('time per image, in sharp renders timed alongside (log; a sharp render: '
                  f'{means["sharp_render"]["seconds_per_image"]:.2f} s)', fontsize=8)
    ax.set_ylabel('PSNR vs ground truth (dB)')
    ax.set_title(f'{name}: mean of {len(result["settings"])} settings', fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc='lower right')
  fig.suptitle(summary['machine'], fontsize=7)
  cli.save_figure_atomic(fig, path)


def main() -> None:
  args = parse_args()
  start = time.monotonic()
  summary = {'name': args.name, 'quick': args.quick, 'machine': render_command.machine_name(),
             'time_key': TIME_KEY,
             'filters': {name: benchmark_filter(name, args) for name in args.filters.split(',')}}
  summary['wall_seconds'] = time.monotonic() - start
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


if __name__ == '__main__':
  main()
