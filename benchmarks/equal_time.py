"""Sharp test PSNR of a model against a baseline config trained for the same wall time.

  python benchmarks/equal_time.py --model configs/dof_grid.gin \
      --model_curve benchmarks/results/dof_grid_occupancy_20k_train_curve.json \
      --baseline configs/cpu.gin --baseline_curve benchmarks/results/cpu_train_curve.json \
      --name dof_grid_occupancy_20k_vs_cpu_equal_time

A train curve (test PSNR at each evaluated step, `train_curve.py`) does not depend on the
machine's speed; its minutes do: this 2-core machine ran `cpu.gin` at 22 steps/s on one day and
at 14-16 on another, so curves timed at different times cannot be compared in minutes. This
script times a training step of both configs side by side (the real step, filters' kernels
drawn, batches prepared outside the timing; the two alternating for --rounds rounds of
--steps_per_round steps, freshly initialised parameters: cost does not depend on what was
learnt) and puts the model's curve on the baseline's step axis: the model's step s takes as
long as the baseline's step s * ratio (the median over rounds of the per-round ratios). The
baseline's PSNR there is interpolated on its curve (linear in step). A baseline step inside its
schedule has not finished its learning-rate decay, so a baseline trained with max_steps = that
many steps should score a little higher (not measured here); past the curve's last step there
is no baseline number (null). Each curve's recorded config (train_curve.py keeps the run's
config.gin) is compared by content with the config about to be timed, bookkeeping bindings
(where a run writes, how often it reports) aside; differences are reported on stderr, as is a
curve that records no config. Writes results/<name>.{json,md,png}.
"""

import argparse
import json
import sys

import gin

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import render as render_command
from cost_of_features import Variant, build, step_n
from internal import cli
from internal import configs
from internal import evaluation

def timed_config(gin_configs: list[str], bindings: list[str]) -> str:
  """Every binding that `gin_configs` then `bindings` parse to (gin.config_str())."""
  configs.load_config(gin_configs, bindings)
  return gin.config_str()


def load_curve(path: str, timed: str) -> list[dict]:
  """A train_curve.py JSON's points: [{'step', 'test_psnr', ...}] in step order. Warns on
  stderr where the curve's recorded config differs from `timed` (a gin config string, the one
  about to be timed), or where the curve records none."""
  with open(path) as f:
    result = json.load(f)
  if not result.get('curve'):
    raise SystemExit(f'{path}: field "curve" is empty')
  if 'config_gin' not in result:
    print(f'warning: {path} records no config (field "config_gin"; made before train_curve.py '
          'kept one): not checked against the timed config', file=sys.stderr)
  else:
    differences = configs.config_differences(result['config_gin'], timed)
    if differences:
      print(f'warning: {path} was trained with another config than the one timed '
            '(- trained, + timed):\n  ' + '\n  '.join(differences), file=sys.stderr)
  return sorted(result['curve'], key=lambda p: p['step'])


def psnr_at_step(curve: list[dict], step: float) -> float | None:
  """The curve's test PSNR at `step`, linear between evaluated steps; None past its last step
  or before its first (no extrapolation)."""
  steps = [p['step'] for p in curve]
  if not steps[0] <= step <= steps[-1]:
    return None
  return float(np.interp(step, steps, [p['test_psnr'] for p in curve]))


def compare(model_curve: list[dict], baseline_curve: list[dict], step_ratio: float) -> list[dict]:
  """Per evaluated model step: the baseline step of equal wall time and both PSNRs.

  step_ratio: seconds of a model step / seconds of a baseline step.
  """
  rows = []
  for point in model_curve:
    equivalent = point['step'] * step_ratio
    baseline = psnr_at_step(baseline_curve, equivalent)
    rows.append({'model_step': point['step'], 'model_psnr': point['test_psnr'],
                 'baseline_step': equivalent, 'baseline_psnr': baseline,
                 'model_minus_baseline': None if baseline is None
                 else point['test_psnr'] - baseline})
  return rows


def time_step_ratio(model_variant: Variant, baseline_variant: Variant, rounds: int,
                    steps_per_round: int) -> dict:
  """Median over alternating rounds of (model seconds per step) / (baseline seconds per step)
  (evaluation.alternating_ratio)."""
  timing = evaluation.alternating_ratio(lambda: step_n(model_variant, steps_per_round),
                                        lambda: step_n(baseline_variant, steps_per_round), rounds)
  return {'ratio': timing['ratio'], 'ratio_per_round': timing['ratio_per_round'],
          'model_seconds_per_step': timing['seconds_a'],
          'baseline_seconds_per_step': timing['seconds_b'],
          'rounds': rounds, 'steps_per_round': steps_per_round}


def write_table(path: str, summary: dict) -> None:
  """The markdown table of a summary (what `main` writes as JSON), to `path`."""
  timing = summary['timing']
  run = lambda which: ' '.join(summary[which] + summary[f'{which}_bindings'])
  lines = [f'# {summary["name"]}: sharp test PSNR at equal training time', '',
           f'Model `{run("model")}` against baseline `{run("baseline")}`, '
           f'{summary["machine"]}. A model step takes '
           f'{timing["ratio"]:.3f}x a baseline step (median of {timing["rounds"]} alternating '
           f'rounds of {timing["steps_per_round"]} steps, '
           f'{min(timing["ratio_per_round"]):.3f}-{max(timing["ratio_per_round"]):.3f}; '
           f'{timing["model_seconds_per_step"] * 1e3:.1f} / '
           f'{timing["baseline_seconds_per_step"] * 1e3:.1f} ms). Baseline PSNR interpolated on '
           'its train curve at the step of equal time (inside its schedule: its learning rate '
           'not fully decayed there).', '',
           '| model step | model PSNR | baseline step, same time | baseline PSNR '
           '| model - baseline |',
           '|---:|---:|---:|---:|---:|']
  for r in summary['rows']:
    base = '-' if r['baseline_psnr'] is None else f'{r["baseline_psnr"]:.2f}'
    diff = '-' if r['model_minus_baseline'] is None else f'{r["model_minus_baseline"]:+.2f}'
    lines.append(f'| {r["model_step"]} | {r["model_psnr"]:.2f} | {r["baseline_step"]:.0f} | '
                 f'{base} | {diff} |')
  last = summary['baseline_final']
  lines += ['', f'Baseline at its curve\'s last step ({last["step"]}, the time of model step '
            f'{last["step"] / timing["ratio"]:.0f}): {last["test_psnr"]:.2f} dB.']
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')
  print('\n'.join(lines))


def write_plot(path: str, summary: dict, model_curve: list[dict],
               baseline_curve: list[dict]) -> None:
  """Both curves against minutes at the baseline's step time measured in this run, the
  model's steps scaled by the ratio (as in the table)."""
  timing = summary['timing']
  baseline_seconds = timing['baseline_seconds_per_step']
  fig, ax = plt.subplots(figsize=(5, 3.5), dpi=120)
  for curve, seconds, label in (
      (model_curve, baseline_seconds * timing['ratio'], ' '.join(summary['model'])),
      (baseline_curve, baseline_seconds, ' '.join(summary['baseline']))):
    ax.plot([p['step'] * seconds / 60 for p in curve], [p['test_psnr'] for p in curve], 'o-',
            label=label)
  ax.set_xlabel('training minutes at the step times of this run')
  ax.set_ylabel('sharp test PSNR (dB)')
  ax.set_title(f'{summary["name"]} ({summary["machine"]})', fontsize=7)
  ax.grid(alpha=0.3)
  ax.legend(fontsize=6)
  cli.save_figure_atomic(fig, path)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--model', action='append', required=True, help='gin config(s)')
  parser.add_argument('--model_bindings', action='append', default=[])
  parser.add_argument('--model_curve', required=True, help="the model's train_curve JSON")
  parser.add_argument('--baseline', action='append', required=True, help='gin config(s)')
  parser.add_argument('--baseline_bindings', action='append', default=[])
  parser.add_argument('--baseline_curve', required=True)
  parser.add_argument('--rounds', type=int, default=15)
  parser.add_argument('--steps_per_round', type=int, default=50)
  parser.add_argument('--name', required=True)
  args = parser.parse_args()
  if args.rounds < 1 or args.steps_per_round < 1:
    parser.error('--rounds and --steps_per_round must be at least 1')
  model_curve = load_curve(args.model_curve, timed_config(args.model, args.model_bindings))
  baseline_curve = load_curve(args.baseline_curve,
                              timed_config(args.baseline, args.baseline_bindings))
  model_variant = build('model', args.model, args.model_bindings, with_costs=False)
  baseline_variant = build('baseline', args.baseline, args.baseline_bindings, with_costs=False)
  timing = time_step_ratio(model_variant, baseline_variant, args.rounds, args.steps_per_round)
  summary = {'name': args.name, 'machine': render_command.machine_name(),
             'model': args.model, 'model_bindings': args.model_bindings,
             'baseline': args.baseline, 'baseline_bindings': args.baseline_bindings,
             'model_curve': args.model_curve, 'baseline_curve': args.baseline_curve,
             'timing': timing,
             'rows': compare(model_curve, baseline_curve, timing['ratio']),
             'baseline_final': baseline_curve[-1]}
  benchmark_io.write_results(
      args.name, summary, write_table,
      lambda path, summary: write_plot(path, summary, model_curve, baseline_curve))


if __name__ == '__main__':
  main()
