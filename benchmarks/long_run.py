"""A config's training schedule made as long as a time budget allows, then scored: the GPU run.

  python benchmarks/long_run.py --gin_configs=configs/dof_grid.gin \
      --gin_bindings "NerfMLP.grid_features_per_level = 4" \
      --gin_bindings "Config.blur_target = 'sharp_monte_carlo'" \
      --minutes 5 --name dof_grid_n24_teacher_f4_long --bundle /tmp/long_run.tar.gz

Within one 20,000-step schedule on 2 CPU cores, one evaluation came about 1 dB closer to its own
Monte Carlo 256 per doubling of the steps, and a schedule of half the length ended 1.2-1.3 dB
further (docs/depth_of_field.md): what a whole longer schedule gives is measured where a machine
can train one. In order, each step a process of its own (train.py and the benchmarks):

1. Probe: trains --probe_steps steps from scratch (runs/long_<name>/probe, deleted first) and
   takes its speed over its metrics intervals after the first (which holds the compilation),
   and as its start whatever else the probe took (process, data, compilation, its checkpoint).
2. Plan: the config's own Config.max_steps times 2^k, the largest k <= --max_doublings whose
   predicted training time (the start, and the steps at the probe's speed times `OVERHEAD`)
   fits --minutes (`plan_schedule`); none fits: it stops and says how long the config's own
   schedule would take. The plan goes to runs/long_<name>/plan.json, and a rerun with the same
   flags on the same machine reuses it without probing, so that train.py resumes an interrupted
   run from its newest checkpoint (other flags: it stops; --fresh starts over). A new plan is
   refused while results/ holds files of its name.
3. Trains the planned schedule (runs/long_<name>/train: the learning rate decays over all of
   it; `TEST_POINTS` test-set evaluations and as many checkpoints).
4. Scores the last checkpoint: train_curve.py (results/<name>_train_curve: test PSNR against
   time), blur_quality.py (<name>_quality: one evaluation and Monte Carlo --mc through the same
   model against the ground truth, --mc_large_views views for N >= 64) and, unless
   --no_spectrum, error_spectrum.py (<name>_spectrum: where one evaluation's error against its
   own blur lies, first view, Monte Carlo --spectrum_mc, on --spectrum_settings, by default
   --settings). Named settings are checked against the scene before anything is trained.
5. Writes results/<name>_long_run.json and .md (the plan, the measured speeds, one evaluation
   against Monte Carlo per setting), and with --bundle PATH one .tar.gz of every results/ file of
   this name and the run's metrics.jsonl, config.gin and plan.json: one file to copy back from a
   GPU machine (checkpoints stay behind: 16-31 MB each for the grid configs). The bundle is
   also written after the training and after blur_quality.py, so that a run stopped by a time
   limit leaves what it had scored.

Compiled programs persist between the processes (JAX's compilation cache in
runs/long_<name>/jax_cache). Measured with the debug lens model (2026-12-25, JAX's debug log of
cache hits): error_spectrum.py after blur_quality.py took 3 of its compiled programs from the
cache, 8.9 s against 13.3-13.6 s without them; train.py after a probe of another length took 1
of its 2 (not the step: the schedule's length is a constant of it).
"""

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tarfile
import time

import benchmark_io
import blur_quality
from internal import cli
from internal import configs
from internal import datasets
from internal import evaluation

REPO, RESULTS = benchmark_io.REPO, benchmark_io.RESULTS
# Test-set evaluations and checkpoints over the planned schedule.
TEST_POINTS = 8
# Predicted training time: the probe's steps/s, times this for the evaluations and checkpoints:
# a margin, not a measurement. The one long run so far (motion_grid.gin, 40,000 steps here) was
# predicted 45.3 minutes from a probe slowed by tests beside it, and trained in 39.2.
OVERHEAD = 1.1


def speed_after_compilation(records: list[dict]) -> float:
  """Steps/s of a run over its metrics intervals after the first (which holds the compilation):
  their steps over their seconds.

  records: metrics.jsonl's objects in order; those with 'steps_per_second' are the training
  intervals, each ending at its 'step'.
  """
  intervals = [r for r in records if 'steps_per_second' in r]
  if len(intervals) < 2:
    raise SystemExit(f'{len(intervals)} metrics interval(s): at least 2 are needed for a speed '
                     'without compilation (raise --probe_steps)')
  steps = [b['step'] - a['step'] for a, b in zip(intervals, intervals[1:])]
  seconds = sum(n / r['steps_per_second'] for n, r in zip(steps, intervals[1:]))
  return sum(steps) / seconds


def predicted_minutes(steps: int, steps_per_second: float, startup_seconds: float) -> float:
  """Predicted training time of `steps`: the startup (process, compilation) and the steps at the
  probe's speed times `OVERHEAD`."""
  return (startup_seconds + steps / steps_per_second * OVERHEAD) / 60


def plan_schedule(base_steps: int, steps_per_second: float, startup_seconds: float,
                  minutes: float, max_doublings: int) -> int:
  """The largest factor 2^k (k = 0 .. max_doublings) whose schedule of base_steps * 2^k steps
  trains within `minutes` (`predicted_minutes`); exits if not even 2^0 does."""
  fitting = [2**k for k in range(max_doublings + 1)
             if predicted_minutes(base_steps * 2**k, steps_per_second, startup_seconds) <= minutes]
  if not fitting:
    raise SystemExit(
        f'--minutes {minutes:g}: the config\'s own schedule ({base_steps} steps at '
        f'{steps_per_second:.1f} steps/s, {startup_seconds:.0f} s to start) would take '
        f'{predicted_minutes(base_steps, steps_per_second, startup_seconds):.1f} minutes')
  return fitting[-1]


def run_dir(name: str) -> str:
  """runs/long_<name>, relative to the repository (the commands run there, and the results
  record their bindings)."""
  return os.path.join('runs', f'long_{name}')


def train_command(args: argparse.Namespace, bindings: list[str]) -> list[str]:
  return ([sys.executable, os.path.join(REPO, 'train.py')]
          + [f'--gin_configs={c}' for c in args.gin_configs]
          + [f'--gin_bindings={b}' for b in args.gin_bindings + bindings])


def run(command: list[str], env: dict) -> None:
  print('+', shlex.join(command[1:]), flush=True)
  subprocess.run(command, check=True, cwd=REPO, env=env)


def read_metrics(path: str) -> list[dict]:
  with open(path) as f:
    return [json.loads(line) for line in f if line.strip()]


def make_plan(args: argparse.Namespace, config: configs.Config, env: dict) -> dict:
  """Probes the config's speed and plans the schedule (steps 1 and 2 of the module)."""
  probe_dir = os.path.join(run_dir(args.name), 'probe')
  shutil.rmtree(probe_dir, ignore_errors=True)
  started = time.perf_counter()
  run(train_command(args, [f"Config.checkpoint_dir = '{probe_dir}'",
                           f'Config.max_steps = {args.probe_steps}',
                           f'Config.print_every = {max(1, args.probe_steps // 4)}',
                           'Config.eval_every = 0',
                           f'Config.checkpoint_every = {args.probe_steps}']), env)
  probe_seconds = time.perf_counter() - started
  speed = speed_after_compilation(read_metrics(os.path.join(probe_dir, 'metrics.jsonl')))
  # What the probe spent beyond its steps (process start, data, compilation, its checkpoint):
  # the training run spends it again.
  startup = max(0.0, probe_seconds - args.probe_steps / speed)
  factor = plan_schedule(config.max_steps, speed, startup, args.minutes, args.max_doublings)
  shutil.rmtree(probe_dir)
  max_steps = config.max_steps * factor
  return {'flags': plan_flags(args), 'base_steps': config.max_steps, 'factor': factor,
          'max_steps': max_steps, 'probe_steps_per_second': speed,
          'probe_seconds': probe_seconds, 'startup_seconds': startup,
          'predicted_train_minutes': predicted_minutes(max_steps, speed, startup)}


def plan_flags(args: argparse.Namespace) -> dict:
  """The flags a plan depends on: a rerun with other ones must not resume it."""
  return {'gin_configs': args.gin_configs, 'gin_bindings': args.gin_bindings,
          'minutes': args.minutes, 'probe_steps': args.probe_steps,
          'max_doublings': args.max_doublings}


def load_or_make_plan(args: argparse.Namespace, config: configs.Config, env: dict) -> dict:
  """runs/long_<name>/plan.json if it was made with these flags (a rerun resumes it), else a
  new plan (`make_plan`), refused where results/ already holds files of this name."""
  path = os.path.join(run_dir(args.name), 'plan.json')
  if os.path.isfile(path):
    with open(path) as f:
      plan = json.load(f)
    if plan['flags'] != plan_flags(args):
      raise SystemExit(f'{path}: planned with other flags ({plan["flags"]}); rerun with those, '
                       'or with --fresh to start over')
    print(f'{path}: resuming the planned {plan["max_steps"]} steps', flush=True)
    return plan
  earlier = result_files(args.name)
  if earlier:
    raise SystemExit(f'{RESULTS}: already holds results of --name {args.name} '
                     f'({", ".join(earlier)}); choose another name or delete them')
  plan = make_plan(args, config, env)
  cli.write_text_atomic(path, json.dumps(plan, indent=2))
  return plan


def scored_settings(quality: dict) -> list[dict]:
  """Per setting of a blur_quality summary: one evaluation's PSNR and Monte Carlo's by N (on
  the views each scored: N >= 64 on fewer, with one evaluation on those same views)."""
  rows = []
  for e in quality['settings']:
    mc = {n: {'psnr': m['psnr'], 'views': m['views'],
              'ours_same_views': m.get('ours_psnr_same_views', e['ours']['psnr'])}
          for n, m in e['monte_carlo'].items()}
    rows.append({'setting': e['setting'], 'blur_px': e.get('blur_px'),
                 'ours': e['ours']['psnr'], 'monte_carlo': mc})
  return rows


def summarize(name: str, plan: dict, records: list[dict], quality: dict) -> dict:
  """The run's summary from its plan, its training's metrics.jsonl records and its
  blur_quality summary."""
  intervals = [r for r in records if 'steps_per_second' in r]
  # From the start of the first step (its interval's end less its seconds) to the last record:
  # compilation, evaluations and checkpoints included, the process's start before it not.
  loop_start = intervals[0]['time'] - intervals[0]['train_seconds']
  return {
      'name': name,
      # The scoring process's: this one leaves the accelerator to its children (JAX would take
      # most of a GPU's memory on first use).
      'machine': quality['machine'],
      'plan': plan,
      'train_wall_minutes': (records[-1]['time'] - loop_start) / 60,
      'steps_per_second': speed_after_compilation(records),
      'final_test_psnr': [r for r in records if 'test_psnr' in r][-1]['test_psnr'],
      'settings': scored_settings(quality),
      'results': sorted(set(result_files(name)) | {f'{name}_long_run.json',
                                                   f'{name}_long_run.md'}),
  }


def write_table(path: str, summary: dict) -> None:
  plan = summary['plan']
  lines = [f'# {summary["name"]}: a {plan["factor"]}x schedule ({plan["max_steps"]} steps), '
           'scored', '',
           f'{" ".join(plan["flags"]["gin_configs"] + plan["flags"]["gin_bindings"])}; '
           f'{summary["machine"]}. Probe {plan["probe_steps_per_second"]:.1f} steps/s; trained '
           f'in {summary["train_wall_minutes"]:.1f} minutes from its first step (predicted '
           f'{plan["predicted_train_minutes"]:.1f}; '
           f'{summary["steps_per_second"]:.1f} steps/s after the first metrics interval); last '
           f'test PSNR {summary["final_test_psnr"]:.2f} dB. PSNR (dB, 8-bit sRGB) against the '
           'ground truth; "gap": one evaluation minus Monte Carlo N on the views both scored. '
           'Files: ' + ', '.join(f'`{f}`' for f in summary['results']) + '.', '',
           '| setting | blur px | ours | MC N | views | MC | gap |', '|---|---:|---:|---:|---:|'
           '---:|---:|']
  for row in summary['settings']:
    for n, m in row['monte_carlo'].items():
      blur = '' if row['blur_px'] is None else f'{row["blur_px"]:.1f}'
      lines.append(f'| {row["setting"]} | {blur} | {m["ours_same_views"]:.2f} | {n} | '
                   f'{m["views"]} | {m["psnr"]:.2f} | {m["ours_same_views"] - m["psnr"]:+.2f} |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def result_files(name: str) -> list[str]:
  """The results/ files of run `name`: its train curve, quality, spectrum and long_run files."""
  stems = [f'{name}_{part}' for part in ('train_curve.', 'quality', 'spectrum', 'long_run.')]
  return sorted(f for f in os.listdir(RESULTS) if f.startswith(tuple(stems)))


def bundle(path: str, files: list[str]) -> None:
  """One .tar.gz of `files` (paths under the repository, kept relative to it), atomically."""
  partial = path + '.partial'
  with tarfile.open(partial, 'w:gz') as tar:
    for f in files:
      tar.add(f, arcname=os.path.relpath(f, REPO))
  os.replace(partial, path)


def multiple_of(steps: int, unit: int) -> int:
  """`steps` rounded down to a multiple of `unit`, at least `unit`."""
  return max(unit, steps // unit * unit)


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--minutes', type=float, required=True,
                      help='training time budget, its start included (the probe before it and '
                      'the scoring after it come on top)')
  parser.add_argument('--probe_steps', type=int, default=400)
  parser.add_argument('--max_doublings', type=int, default=6)
  parser.add_argument('--mc', default='16,256', help="blur_quality.py's --mc")
  parser.add_argument('--mc_large_views', type=int, default=8,
                      help="blur_quality.py's --mc_large_views (views scored for N >= 64)")
  parser.add_argument('--ratio_rounds', type=int, default=evaluation.RATIO_ROUNDS,
                      help="blur_quality.py's --ratio_rounds (of the time ratio to a sharp render)")
  parser.add_argument('--spectrum_settings', default=None,
                      help="error_spectrum.py's --settings (default: --settings)")
  parser.add_argument('--spectrum_mc', type=int, default=256,
                      help="error_spectrum.py's --mc (Monte Carlo samples per pixel)")
  parser.add_argument('--no_spectrum', action='store_true', help='skip error_spectrum.py')
  parser.add_argument('--fresh', action='store_true',
                      help='delete runs/long_<name> first (results/ files are never deleted)')
  parser.add_argument('--bundle', default='', help='also write this .tar.gz of the results')
  args = parser.parse_args()
  os.chdir(REPO)  # Paths below are relative to the repository, as its commands take them.
  if args.minutes <= 0 or args.probe_steps < 2 or args.max_doublings < 0:
    parser.error(f'--minutes > 0, --probe_steps >= 2, --max_doublings >= 0; got {args.minutes}, '
                 f'{args.probe_steps}, {args.max_doublings}')
  if not re.fullmatch(r'[A-Za-z0-9_.-]+', args.name):
    parser.error(f'--name: letters, digits, "_", "." and "-" only (it names files and a gin '
                 f'string), got {args.name!r}')
  spectrum_settings = args.settings if args.spectrum_settings is None else args.spectrum_settings
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  # Named settings are checked now, not after the training.
  scene = datasets.ground_truth_settings(config.data_dir)
  for names in (args.settings, spectrum_settings):
    blur_quality.select_settings(scene, names, config.data_dir)
  if args.fresh:
    shutil.rmtree(run_dir(args.name), ignore_errors=True)
  # The children import the package as this process did (installed, or on PYTHONPATH).
  env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=os.path.abspath(
      os.path.join(run_dir(args.name), 'jax_cache')))
  plan = load_or_make_plan(args, config, env)

  train_dir = os.path.join(run_dir(args.name), 'train')
  # A multiple of the metrics interval, so that every interval holds print_every steps.
  every = multiple_of(plan['max_steps'] // TEST_POINTS, config.print_every)
  trained = [f"Config.checkpoint_dir = '{train_dir}'", f'Config.max_steps = {plan["max_steps"]}',
             f'Config.eval_every = {every}', f'Config.checkpoint_every = {every}']
  run(train_command(args, trained), env)

  gin = ([f'--gin_configs={c}' for c in args.gin_configs]
         + [f'--gin_bindings={b}' for b in args.gin_bindings + trained])
  benchmark = lambda script: [sys.executable, os.path.join(REPO, 'benchmarks', script)]
  metrics_path = os.path.join(train_dir, 'metrics.jsonl')
  run_files = [metrics_path, os.path.join(train_dir, configs.SAVED_CONFIG_NAME),
               os.path.join(run_dir(args.name), 'plan.json')]

  def bundle_so_far() -> None:
    # After each step, so that a run stopped by a time limit still leaves what it scored.
    if args.bundle:
      files = [os.path.join(RESULTS, f) for f in result_files(args.name)] + run_files
      bundle(args.bundle, files)
      print(f'{args.bundle}: {len(files)} files', flush=True)

  bundle_so_far()
  run(benchmark('train_curve.py') + ['--metrics', metrics_path, '--name', args.name], env)
  run(benchmark('blur_quality.py') + gin + [
      '--filter', args.filter, '--settings', args.settings, '--mc', args.mc,
      '--mc_large_views', str(args.mc_large_views), '--ratio_rounds', str(args.ratio_rounds),
      '--name', f'{args.name}_quality'], env)
  bundle_so_far()
  if not args.no_spectrum:
    run(benchmark('error_spectrum.py') + gin + [
        '--filter', args.filter, '--settings', spectrum_settings, '--mc', str(args.spectrum_mc),
        '--name', f'{args.name}_spectrum'], env)

  with open(os.path.join(RESULTS, f'{args.name}_quality.json')) as f:
    quality = json.load(f)
  summary = summarize(args.name, plan, read_metrics(metrics_path), quality)
  stem = os.path.join(RESULTS, f'{args.name}_long_run')
  cli.write_text_atomic(stem + '.json', json.dumps(summary, indent=2))
  write_table(stem + '.md', summary)
  bundle_so_far()


if __name__ == '__main__':
  main()
