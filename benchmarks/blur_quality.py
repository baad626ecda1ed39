"""Depth of field or motion blur of a trained filtered model against the scene's ground truth.

  python benchmarks/blur_quality.py --gin_configs=configs/dof.gin --name dof_gauss_quality
  python benchmarks/blur_quality.py --gin_configs=configs/motion.gin --filter motion \
      --name motion_quality

For every ground-truth setting of the filter (lens: the model's aperture shape, Gaussian-aperture
averages for a Gaussian model, Mitsuba's thin lens for a disk model; motion: the camera-motion
averages), renders the test views (a) once per pixel with the filter's parameters as model input
and (b) by Monte Carlo with N kernel samples (lens rays or poses along the exposure) per pixel
through the same model's sharp mode, and scores both against the ground truth (PSNR, SSIM on
8-bit sRGB). The one-evaluation / sharp time ratio is timed on the first test view, the two
renders alternating for --ratio_rounds rounds (evaluation.interleaved_time_ratio; `--mc ''`
times it without Monte Carlo). With --parts K,.. also (c) the kernel split into K parts, each
rendered in one evaluation: motion (and both): the exposure in K equal parts
(train_utils.make_exposure_parts_render_fn); lens: the Gaussian aperture as a mixture of K = 4 or
9 narrower ones (train_utils.make_aperture_parts_render_fn). Writes
results/<name>.json, .md and .png (PSNR against seconds per image), and <name>_views.png: each
setting's first test view, ground truth beside every method (Monte Carlo up to N = 16).
"""

import argparse
import json

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

import benchmark_io
import render as render_command
from internal import cli
from internal import configs
from internal import datasets
from internal import evaluation
from internal import filters
from internal import image
from internal import train_utils

KIND_OF_SHAPE = {'gaussian': 'gaussian_aperture', 'disk': 'thinlens_disk'}
# Where a setting's entry keeps its parts' scores, by --filter (the lens splits the aperture).
PARTS_KEY = {'lens': 'aperture_parts', 'motion': 'exposure_parts', 'both': 'exposure_parts'}


def parts_of(entry: dict) -> dict:
  """A setting entry's parts' scores by K (aperture or exposure parts; {} if none)."""
  return entry.get('aperture_parts') or entry.get('exposure_parts') or {}


def blur_parser(description: str) -> argparse.ArgumentParser:
  """A blur benchmark's parser with the flags they all take: the gin flags, --name (the stem of
  its results/ files), --filter (which of the model's filters blur: `filter_kernels`) and
  --settings (`settings_of_kernels`)."""
  parser = argparse.ArgumentParser(description=description,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  cli.add_gin_flags(parser)
  parser.add_argument('--name', required=True)
  parser.add_argument('--filter', choices=['lens', 'motion', 'both'], default='lens',
                      help='both: lens and motion together (a model with both filters)')
  parser.add_argument('--settings', default='',
                      help='only these ground-truth settings (comma-separated names; '
                      'default: all of the filter\'s)')
  return parser


def main() -> None:
  parser = blur_parser(__doc__)
  parser.add_argument('--mc', default='1,4,16,64,256',
                      help="Monte Carlo rays per pixel ('': skips Monte Carlo)")
  parser.add_argument('--parts', default='',
                      help='also render with the kernel split into K parts, each in one '
                      'evaluation (K evaluations per pixel): motion, the exposure (e.g. 2,4); '
                      'lens, the Gaussian aperture (4,9)')
  parser.add_argument('--mc_large_views', type=int, default=2,
                      help='views scored for N >= 64 (all views for smaller N)')
  parser.add_argument('--ratio_rounds', type=int, default=evaluation.RATIO_ROUNDS,
                      help='alternating rounds of the one-evaluation / sharp time ratio')
  args = parser.parse_args()
  if args.ratio_rounds < 1:
    parser.error(f'--ratio_rounds: must be at least 1, got {args.ratio_rounds}')
  parts = cli.parse_part_counts(parser, '--parts', args.parts,
                                'aperture' if args.filter == 'lens' else 'exposure')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  model, params, step = cli.load_trained_model(config, split)
  kernels = filter_kernels(model, args.filter)
  settings = settings_of_kernels(kernels, args.settings, config.data_dir)
  chunk = config.render_chunk_size
  base_views = [split.rays(i) for i in range(len(split.names))]
  sharp_fn = train_utils.make_render_fn(model, params)
  sharp_views = base_views  # Rays without lens parameters render with the identity (A = 0).
  sharp = evaluation.time_and_score(sharp_fn, sharp_views, split.images, chunk)

  parts_key = PARTS_KEY[args.filter]
  make_parts_fn = (train_utils.make_aperture_parts_render_fn if args.filter == 'lens'
                   else train_utils.make_exposure_parts_render_fn)
  # Built once: each make_*_fn jit-compiles its own function.
  parts_fns = {k: make_parts_fn(model, params, k) for k in parts}
  mc_fns = {n: train_utils.make_monte_carlo_render_fn(model, params, kernels, n, seed=n)
            for n in (int(x) for x in args.mc.split(',') if x)}
  results, figure_rows = [], []
  for setting in settings:
    gt = datasets.load_ground_truth(config.data_dir, setting, len(base_views), config.background)
    views = [with_setting(v, setting, split) for v in base_views]
    rendered = {}  # Method label -> the linear RGB of each view scored, for the figure.
    score = lambda label, fn, k=len(views): evaluation.time_and_score(
        fn, views[:k], gt[:k], chunk, renders=rendered.setdefault(label, []))
    one = score('ours', sharp_fn)
    # Against the sharp render of the same view, the two alternating.
    ratio = evaluation.interleaved_time_ratio(sharp_fn, views[0], sharp_fn, sharp_views[0],
                                              chunk, args.ratio_rounds)
    entry = {'setting': setting['name'], 'parameters': parameters(setting),
             'blur_px': blur_px(setting), 'ours': one,
             'time_ratio_vs_sharp': ratio['ratio'], 'time_ratio_rounds': ratio['rounds'],
             'monte_carlo': {}}
    if parts_fns:
      entry[parts_key] = {k: score(f'{k} parts', fn) for k, fn in parts_fns.items()}
    for n, mc_fn in mc_fns.items():
      k = len(views) if n < 64 else args.mc_large_views
      entry['monte_carlo'][n] = dict(score(f'MC {n}', mc_fn, k), views=k)
      # Ours (and the parts) on the same views, like for like where fewer views were scored.
      entry['monte_carlo'][n]['ours_psnr_same_views'] = mean_of_first(one, k)
      if parts_fns:
        entry['monte_carlo'][n]['parts_psnr_same_views'] = {
            p: mean_of_first(scores, k) for p, scores in entry[parts_key].items()}
    results.append(entry)
    figure_rows.append(first_view_row(setting['name'], gt[0], {
        label: images[0] for label, images in rendered.items()
        if not label.startswith('MC ') or int(label[3:]) <= 16}))
    print(json.dumps(entry))

  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'step': step,
             'filter': args.filter, 'kernel': '+'.join(type(k).__name__ for k in kernels),
             'aperture_shape': next((k.aperture_shape for k in kernels
                                     if isinstance(k, filters.LensFilter)), None),
             'machine': render_command.machine_name(),
             'sharp_test': sharp, 'settings': results}
  stem = benchmark_io.write_results(args.name, summary, write_table, write_plot)
  frames, labels = zip(*[tile for row in figure_rows for tile in row])
  render_command.write_png(stem + '_views.png', render_command.contact_sheet(
      list(frames), list(labels), columns=len(figure_rows[0])))


def settings_of_kernels(kernels: tuple, names: str, data_dir: str) -> list[dict]:
  """The scene's ground-truth settings that render the kernels' blur (`ground_truth_kind`),
  those named in `names` only (comma-separated; '' keeps all), in the scene's order; exits
  naming the scene's directory and the kind when it has none."""
  kind = ground_truth_kind(kernels)
  settings = select_settings(
      [s for s in datasets.ground_truth_settings(data_dir) if s['kind'] == kind], names, data_dir)
  if not settings:
    raise SystemExit(f'{data_dir}: no ground-truth settings of kind {kind!r}')
  return settings


def select_settings(settings: list[dict], names: str, data_dir: str) -> list[dict]:
  """The settings named in `names` (comma-separated; '' keeps all), in the scene's order."""
  if not names:
    return settings
  wanted = [name.strip() for name in names.split(',')]
  unknown = sorted(set(wanted) - {s['name'] for s in settings})
  if unknown:
    raise SystemExit(f'--settings: {", ".join(unknown)} not among the ground-truth settings of '
                     f'this filter in {data_dir}: {", ".join(s["name"] for s in settings)}')
  return [s for s in settings if s['name'] in wanted]


def mean_of_first(scores: dict, k: int) -> float:
  """The mean PSNR of a time_and_score result's first k views."""
  return float(np.mean(scores['psnr_per_view'][:k]))


def first_view_row(setting: str, reference: np.ndarray,
                   renders: dict[str, np.ndarray]) -> list[tuple[np.ndarray, str]]:
  """A setting's first test view: the ground truth, then each method's scored render (label ->
  linear RGB [H, W, 3]), as 8-bit sRGB tiles labelled with their PSNR on this view."""
  truth = image.quantize_srgb(reference)
  row = [(truth, f'{setting}: ground truth')]
  for label, rgb in renders.items():
    tile = image.quantize_srgb(rgb)
    row.append((tile, f'{label} {image.psnr(tile, truth):.2f} dB'))
  return row


def filter_kernels(model, which: str) -> tuple:
  """The model's filters that `--filter` names ('lens', 'motion' or 'both')."""
  types = {'lens': (filters.LensFilter,), 'motion': (filters.MotionFilter,),
           'both': (filters.LensFilter, filters.MotionFilter)}[which]
  kernels = tuple(f for f in model.filters if isinstance(f, types))
  if len(kernels) != len(types):
    raise SystemExit(f'--filter {which}: the model has filters '
                     f'{[type(f).__name__ for f in model.filters]}')
  return kernels


def ground_truth_kind(kernels: tuple) -> str:
  """The settings.json kind that renders the kernels' blur."""
  lens = next((k for k in kernels if isinstance(k, filters.LensFilter)), None)
  if lens is None:
    return 'motion'
  if len(kernels) == 1:
    return KIND_OF_SHAPE[lens.aperture_shape]
  if lens.aperture_shape != 'gaussian':
    raise SystemExit('--filter both: ground truth exists for the Gaussian aperture only')
  return 'gaussian_aperture_motion'


def with_setting(rays, setting: dict, split):
  """Rays carrying a ground-truth setting's filter parameters (dataset units)."""
  if 'xi' in setting:
    rays = render_command.with_motion(rays, np.asarray(setting['xi'], np.float32), split)
  if 'A' in setting:
    rays = render_command.with_lens(rays, setting['F'], setting['A'], split)
  return rays


def blur_px(setting: dict) -> float:
  """The setting's blur in pixels (settings.json: `blur_px`, or `streak_px_median` for motion)."""
  return setting.get('blur_px', setting.get('streak_px_median'))


def parameters(setting: dict) -> str:
  text = []
  if 'A' in setting:
    text.append(f'F={setting["F"]} A={setting["A"]}')
  if 'xi' in setting:
    text.append('xi=' + ','.join(f'{x:g}' for x in setting['xi']))
  return ' '.join(text)


def write_table(path: str, summary: dict) -> None:
  first = summary['settings'][0]
  mcs = list(first['monte_carlo'])
  parts = list(parts_of(first))
  what = {'lens': f'{summary["aperture_shape"]} aperture', 'motion': 'camera motion',
          'both': f'{summary["aperture_shape"]} aperture and camera motion'}[summary['filter']]
  run = ' '.join(summary['configs'] + summary.get('bindings', []))
  lines = [f'# {summary["name"]}: one evaluation vs Monte Carlo vs ground truth', '',
           f'{what}, `{run}`, step {summary["step"]}, {summary["machine"]}. '
           f'Sharp test PSNR {summary["sharp_test"]["psnr"]:.2f} dB. PSNR in dB against the '
           f'ground truth, mean over test views.'
           + (f' Ours time / sharp: {rounds_text(first["time_ratio_rounds"])} of the two '
              'rendering the first view in turn.' if 'time_ratio_rounds' in first else ''),
           '',
           table_row(['setting', 'parameters', 'blur px', 'ours']
                     + [f'ours, {k} parts' for k in parts] + [f'MC {n}' for n in mcs]
                     + ['ours time / sharp']),
           '|---|---|---:|---:|' + '---:|' * (len(parts) + len(mcs)) + '---:|']
  for e in summary['settings']:
    lines.append(table_row([e['setting'], e['parameters'], e['blur_px'],
                            f'{e["ours"]["psnr"]:.2f}']
                           + [f'{parts_of(e)[k]["psnr"]:.2f}' for k in parts]
                           + [f'{e["monte_carlo"][n]["psnr"]:.2f}' for n in mcs]
                           + [f'{e["time_ratio_vs_sharp"]:.3f}']))
  lines += same_views_table(summary['settings'], parts)
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')
  print('\n'.join(lines))


def rounds_text(rounds: int) -> str:
  """How the time ratio was taken: 'the median over N rounds', or one round (a rough figure)."""
  if rounds == 1:
    return 'a single round (rough)'
  return f'the median over {rounds} rounds'


def table_row(cells: list[object]) -> str:
  """A markdown table row of the cells' str()."""
  return '| ' + ' | '.join(str(c) for c in cells) + ' |'


def same_views_table(settings: list[dict], parts: list) -> list[str]:
  """Markdown lines comparing, on only the views that the large Monte Carlo runs scored, each of
  them with ours and the parts (exposure or aperture) on those views (nothing if every run
  scored every view)."""
  lines = []
  for n, mc in settings[0]['monte_carlo'].items():
    if 'psnr_per_view' in settings[0]['ours'] and mc['views'] < len(
        settings[0]['ours']['psnr_per_view']):
      if not lines:
        lines = ['', 'Monte Carlo with many samples scored fewer views; like for like on those '
                 'views:', '',
                 '| setting | views | MC N | MC | ours |'
                 + ''.join(f' {k} parts |' for k in parts), '|---|---:|---:|---:|---:|'
                 + '---:|' * len(parts)]
      for e in settings:
        m = e['monte_carlo'][n]
        lines.append(f'| {e["setting"]} | {m["views"]} | {n} | {m["psnr"]:.2f} | '
                     f'{m["ours_psnr_same_views"]:.2f} |' + ''.join(
                         f' {m["parts_psnr_same_views"][k]:.2f} |' for k in parts))
  return lines


def write_plot(path: str, summary: dict) -> None:
  fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
  for i, e in enumerate(summary['settings']):
    colour = f'C{i}'
    mc = e['monte_carlo']
    ax.plot([mc[n]['seconds_per_image'] for n in mc], [mc[n]['psnr'] for n in mc], 'o-',
            color=colour, alpha=0.6, label=f'{e["setting"]} MC')
    ours = [e['ours']] + list(parts_of(e).values())
    ax.plot([o['seconds_per_image'] for o in ours], [o['psnr'] for o in ours], '*-',
            color=colour, markersize=12,
            label=f'{e["setting"]} ours' + (' (1, ' + ', '.join(map(str, parts_of(e)))
                                             + ' parts)' if parts_of(e) else ''))
  ax.set_xscale('log')
  ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())  # Unlabelled minor ticks.
  ax.set_xlabel('seconds per image (log)')
  ax.set_ylabel('PSNR vs ground truth (dB)')
  ax.set_title(f'{summary["name"]} ({summary["machine"]})', fontsize=7)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=5, ncol=2)
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
