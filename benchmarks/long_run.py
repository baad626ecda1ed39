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
   takes the mean steps/s of its metrics intervals after the first (which holds the compilation).
2. Plan: the config's own Config.max_steps times 2^k, the largest k <= --max_doublings whose
   predicted training time fits --minutes (`plan_schedule`); none fits: it stops and says how
   long the config's own schedule would take. The plan goes to runs/long_<name>/plan.json, and a
   rerun with the same flags reuses it without probing, so that train.py resumes an interrupted
   run from its newest checkpoint (other flags: it stops; --fresh starts over).
3. Trains the planned schedule (runs/long_<name>/train: the learning rate decays over all of
   it; `TEST_POINTS` test-set evaluations and as many checkpoints).
4. Scores the last checkpoint: train_curve.py (results/<name>_train_curve: test PSNR against
   time), blur_quality.py (<name>_quality: one evaluation and Monte Carlo --mc through the same
   model against the ground truth, --mc_large_views views for N >= 64) and, unless
   --spectrum_settings is '', error_spectrum.py (<name>_spectrum: where one evaluation's error
   against its own blur lies, first view, Monte Carlo --spectrum_mc).
5. Writes results/<name>_long_run.json and .md (the plan, the measured speeds, one evaluation
   against Monte Carlo per setting), and with --bundle PATH one .tar.gz of every results/ file of
   this name and the run's metrics.jsonl, config.gin and plan.json: one file to copy back from a
   GPU machine (checkpoints stay behind: 16-31 MB each for the grid configs).

Compiled programs persist between the processes (JAX's compilation cache in
runs/long_<name>/jax_cache): the scoring processes share their renders' compilations. The probe
and the training compile their steps apart (the schedule's length is a constant of the step).
"""

import argparse
import json
import os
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
from internal import evaluation

REPO, RESULTS = benchmark_io.REPO, benchmark_io.RESULTS
# Test-set evaluations and checkpoints over the planned schedule.
TEST_POINTS = 8
# Predicted training time: the probe's steps/s, times this for the evaluations and checkpoints.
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


def plan_schedule(base_steps: int, steps_per_second: float, minutes: float,
                  max_doublings: int) -> int:
  """The largest factor 2^k (k = 0 .. max_doublings) whose schedule, base_steps * 2^k steps at
  steps_per_second (times `OVERHEAD`), trains within `minutes`; exits if not even 2^0 does."""
  def predicted_minutes(factor: int) -> float:
    return base_steps * factor / steps_per_second * OVERHEAD / 60

  fitting = [2**k for k in range(max_doublings + 1) if predicted_minutes(2**k) <= minutes]
  if not fitting:
    raise SystemExit(
        f'--minutes {minutes:g}: the config\'s own schedule ({base_steps} steps at '
        f'{steps_per_second:.1f} steps/s) would take {predicted_minutes(1):.1f} minutes')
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


def make_plan(args: argparse.Namespace, env: dict) -> dict:
  """Probes the config's speed and plans the schedule (steps 1 and 2 of the module)."""
  base_steps = configs.load_config(args.gin_configs, args.gin_bindings).max_steps
  probe_dir = os.path.join(run_dir(args.name), 'probe')
  shutil.rmtree(probe_dir, ignore_errors=True)
  started = time.perf_counter()
  run(train_command(args, [f"Config.checkpoint_dir = '{probe_dir}'",
                           f'Config.max_steps = {args.probe_steps}',
                           f'Config.print_every = {max(1, args.probe_steps // 4)}',
                           'Config.eval_every = 0',
                           f'Config.checkpoint_every = {args.probe_steps}']), env)
  speed = speed_after_compilation(read_metrics(os.path.join(probe_dir, 'metrics.jsonl')))
  factor = plan_schedule(base_steps, speed, args.minutes, args.max_doublings)
  shutil.rmtree(probe_dir)
  return {'flags': plan_flags(args), 'base_steps': base_steps, 'factor': factor,
          'max_steps': base_steps * factor, 'probe_steps_per_second': speed,
          'probe_seconds': time.perf_counter() - started,
          'predicted_train_minutes': base_steps * factor / speed * OVERHEAD / 60}


def plan_flags(args: argparse.Namespace) -> dict:
  """The flags a plan depends on: a rerun with other ones must not resume it."""
  return {'gin_configs': args.gin_configs, 'gin_bindings': args.gin_bindings,
          'minutes': args.minutes, 'probe_steps': args.probe_steps,
          'max_doublings': args.max_doublings}


def load_or_make_plan(args: argparse.Namespace, env: dict) -> dict:
  path = os.path.join(run_dir(args.name), 'plan.json')
  if os.path.isfile(path):
    with open(path) as f:
      plan = json.load(f)
    if plan['flags'] != plan_flags(args):
      raise SystemExit(f'{path}: planned with other flags ({plan["flags"]}); rerun with those, '
                       'or with --fresh to start over')
    print(f'{path}: resuming the planned {plan["max_steps"]} steps', flush=True)
    return plan
  plan = make_plan(args, env)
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


def write_table(path: str, summary: dict) -> None:
  plan = summary['plan']
  lines = [f'# {summary["name"]}: a {plan["factor"]}x schedule ({plan["max_steps"]} steps), '
           'scored', '',
           f'{" ".join(plan["flags"]["gin_configs"] + plan["flags"]["gin_bindings"])}; '
           f'{summary["machine"]}. Probe {plan["probe_steps_per_second"]:.1f} steps/s; trained '
           f'{summary["train_minutes"]:.1f} minutes, its compilation included (predicted '
           f'{plan["predicted_train_minutes"]:.1f}; {summary["steps_per_second"]:.1f} steps/s '
           'after the first metrics interval); last test PSNR '
           f'{summary["final_test_psnr"]:.2f} dB. PSNR (dB, 8-bit sRGB) against the ground '
           'truth; "gap": one evaluation minus Monte Carlo N on the views both scored. Files: '
           + ', '.join(f'`{f}`' for f in summary['results']) + '.', '',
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


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--minutes', type=float, required=True,
                      help='training time budget (the probe and the scoring come on top)')
  parser.add_argument('--probe_steps', type=int, default=400)
  parser.add_argument('--max_doublings', type=int, default=6)
  parser.add_argument('--mc', default='16,256', help="blur_quality.py's --mc")
  parser.add_argument('--mc_large_views', type=int, default=8,
                      help="blur_quality.py's --mc_large_views (views scored for N >= 64)")
  parser.add_argument('--ratio_rounds', type=int, default=evaluation.RATIO_ROUNDS,
                      help="blur_quality.py's --ratio_rounds (of the time ratio to a sharp render)")
  parser.add_argument('--spectrum_settings', default='dof_gauss_s2,dof_gauss_s5',
                      help="error_spectrum.py's --settings ('': no spectrum)")
  parser.add_argument('--spectrum_mc', type=int, default=256,
                      help="error_spectrum.py's --mc (Monte Carlo samples per pixel)")
  parser.add_argument('--fresh', action='store_true', help='delete an earlier run of this name')
  parser.add_argument('--bundle', default='', help='also write this .tar.gz of the results')
  args = parser.parse_args()
  os.chdir(REPO)  # Paths below are relative to the repository, as its commands take them.
  if args.minutes <= 0 or args.probe_steps < 2 or args.max_doublings < 0:
    parser.error(f'--minutes > 0, --probe_steps >= 2, --max_doublings >= 0; got {args.minutes}, '
                 f'{args.probe_steps}, {args.max_doublings}')
  if args.fresh:
    shutil.rmtree(run_dir(args.name), ignore_errors=True)
  env = dict(os.environ, PYTHONPATH=os.pathsep.join(
      [REPO] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]),
      JAX_COMPILATION_CACHE_DIR=os.path.join(run_dir(args.name), 'jax_cache'))
  plan = load_or_make_plan(args, env)

  train_dir = os.path.join(run_dir(args.name), 'train')
  every = max(1, plan['max_steps'] // TEST_POINTS)
  trained = [f"Config.checkpoint_dir = '{train_dir}'", f'Config.max_steps = {plan["max_steps"]}',
             f'Config.eval_every = {every}', f'Config.checkpoint_every = {every}']
  run(train_command(args, trained), env)

  gin = ([f'--gin_configs={c}' for c in args.gin_configs]
         + [f'--gin_bindings={b}' for b in args.gin_bindings + trained])
  blur = ['--filter', args.filter] + (['--settings', args.settings] if args.settings else [])
  benchmark = lambda script: [sys.executable, os.path.join(REPO, 'benchmarks', script)]
  metrics_path = os.path.join(train_dir, 'metrics.jsonl')
  run(benchmark('train_curve.py') + ['--metrics', metrics_path, '--name', args.name], env)
  run(benchmark('blur_quality.py') + gin + blur + [
      '--mc', args.mc, '--mc_large_views', str(args.mc_large_views),
      '--ratio_rounds', str(args.ratio_rounds),
      '--name', f'{args.name}_quality'], env)
  if args.spectrum_settings:
    run(benchmark('error_spectrum.py') + gin + ['--filter', args.filter, '--settings',
                                                args.spectrum_settings, '--mc', str(args.spectrum_mc),
                                                '--name', f'{args.name}_spectrum'], env)

  records = read_metrics(metrics_path)
  intervals = [r for r in records if 'steps_per_second' in r]
  with open(os.path.join(RESULTS, f'{args.name}_quality.json')) as f:
    quality = json.load(f)
  summary = {
      'name': args.name,
      # The scoring process's: this one leaves the accelerator to its children (JAX would take
      # most of a GPU's memory on first use).
      'machine': quality['machine'],
      'plan': plan,
      'train_minutes': intervals[-1]['train_seconds'] / 60,  # Compilation included.
      'steps_per_second': speed_after_compilation(records),
      'final_test_psnr': [r for r in records if 'test_psnr' in r][-1]['test_psnr'],
      'settings': scored_settings(quality),
      'results': result_files(args.name),
  }
  stem = os.path.join(RESULTS, f'{args.name}_long_run')
  cli.write_text_atomic(stem + '.json', json.dumps(summary, indent=2))
  write_table(stem + '.md', summary)
  if args.bundle:
    files = [os.path.join(RESULTS, f) for f in result_files(args.name)] + [
        metrics_path, os.path.join(train_dir, configs.SAVED_CONFIG_NAME),
        os.path.join(run_dir(args.name), 'plan.json')]
    bundle(args.bundle, files)
    print(f'{args.bundle}: {len(files)} files', flush=True)


if __name__ == '__main__':
  main()
