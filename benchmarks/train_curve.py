"""Test PSNR against training wall time for a config, written to benchmarks/results/.

  python benchmarks/train_curve.py --gin_configs=configs/cpu.gin --name cpu

Trains from scratch into a fresh checkpoint dir (runs/bench_<name>) with test-set evaluation
every --eval_every steps (evaluation and checkpointing are not counted as training time), then
writes results/<name>_train_curve.json, .png and .md. --metrics reuses an existing run's
metrics.jsonl instead of training. The JSON keeps the run's config.gin (train.py writes it beside
metrics.jsonl: every binding the run parsed), so that equal_time.py can check by content that it
times the config this curve was trained with.
"""

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt

import benchmark_io
from internal import cli

REPO, RESULTS = benchmark_io.REPO, benchmark_io.RESULTS


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--gin_configs', action='append', default=[])
  parser.add_argument('--gin_bindings', action='append', default=[])
  parser.add_argument('--name', required=True)
  parser.add_argument('--eval_every', type=int, default=1000)
  parser.add_argument('--metrics', default=None, help='plot this metrics.jsonl, do not train')
  args = parser.parse_args()

  if args.metrics is None:
    run_dir = os.path.join(REPO, 'runs', f'bench_{args.name}')
    shutil.rmtree(run_dir, ignore_errors=True)
    command = [sys.executable, os.path.join(REPO, 'train.py')]
    command += [f'--gin_configs={c}' for c in args.gin_configs]
    command += [f'--gin_bindings={b}' for b in args.gin_bindings]
    command += [f"--gin_bindings=Config.checkpoint_dir = '{run_dir}'",
                f'--gin_bindings=Config.eval_every = {args.eval_every}']
    subprocess.run(command, check=True, cwd=REPO)
    args.metrics = os.path.join(run_dir, 'metrics.jsonl')

  records = [json.loads(line) for line in open(args.metrics) if line.strip()]
  config_path = os.path.join(os.path.dirname(args.metrics), 'config.gin')
  if not os.path.isfile(config_path):
    raise SystemExit(f'{config_path}: not found (train.py writes it beside {args.metrics}); '
                     'the curve would not record what it was trained with')
  with open(config_path) as f:
    config_gin = f.read()
  evals = [r for r in records if 'test_psnr' in r]
  train = [r for r in records if 'steps_per_second' in r]
  result = {
      'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
      'machine': f'{platform.processor() or platform.machine()}, {os.cpu_count()} cores',
      'curve': [{'step': r['step'], 'train_seconds': r['train_seconds'],
                 'test_psnr': r['test_psnr'], 'test_ssim': r['test_ssim']} for r in evals],
      'mean_steps_per_second': train[-1]['step'] / train[-1]['train_seconds'],
      'mean_rays_per_second': (sum(r['rays_per_second'] for r in train) / len(train)),
      'final_test_psnr': evals[-1]['test_psnr'], 'final_train_seconds': evals[-1]['train_seconds'],
      'skipped_steps': train[-1]['skipped_steps'],
      'config_gin': config_gin,
  }
  os.makedirs(RESULTS, exist_ok=True)
  stem = os.path.join(RESULTS, f'{args.name}_train_curve')
  cli.write_text_atomic(stem + '.json', json.dumps(result, indent=2))

  fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
  ax.plot([p['train_seconds'] / 60 for p in result['curve']],
          [p['test_psnr'] for p in result['curve']], 'o-')
  ax.set_xlabel('training time (minutes)')
  ax.set_ylabel('mean test PSNR (dB)')
  ax.set_title(f'{args.name}: {result["machine"]}', fontsize=8)
  ax.grid(alpha=0.3)
  cli.save_figure_atomic(fig, stem + '.png')

  lines = [f'# {args.name}: test PSNR against training time', '',
           f'Machine: {result["machine"]}; {result["mean_steps_per_second"]:.1f} steps/s, '
           f'{result["mean_rays_per_second"]:.0f} rays/s; '
           f'skipped steps: {result["skipped_steps"]}.',
           '', '| step | minutes | test PSNR (dB) | test SSIM |', '|---:|---:|---:|---:|']
  lines += [f'| {p["step"]} | {p["train_seconds"] / 60:.2f} | {p["test_psnr"]:.2f} | '
            f'{p["test_ssim"]:.4f} |' for p in result['curve']]
  cli.write_text_atomic(stem + '.md', '\n'.join(lines) + '\n')
  print('\n'.join(lines))


if __name__ == '__main__':
  main()
