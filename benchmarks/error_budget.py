"""How close one evaluation must come to its own model's exact blur to be within a margin of
Monte Carlo, from two committed results of the same checkpoint (no rendering).

  python benchmarks/error_budget.py --gap dof_grid_n24_teacher2_gap_20k \
      --fit dof_grid_n24_teacher_fit_20k --name dof_grid_n24_teacher_budget_20k

Three renders of a test view are compared with its ground truth G: Monte Carlo M (N kernel
samples through the sharp mode), one evaluation O, and, unseen, the model's exact blur B (what
M tends to as N grows). With the errors uncorrelated, mean squared errors add:

    mse(M, G) = e_b + e_n,   mse(M, M') = 2 e_n,   mse(O, M) = e_o + e_n,   mse(O, G) = e_b + e_o,

where e_b = mse(B, G) (the sharp field's error, blurred), e_n = mse(M, B) (Monte Carlo's noise;
M' is a second render with other samples) and e_o = mse(O, B) (what one evaluation has not
learnt of its own blur). The gap result (`gap_to_monte_carlo.py`, first test view) gives
mse(M, G) and mse(O, M); the fit result (`fit_and_generalisation.py --mc_noise`) gives mse(M, M')
on that view and mse(O, M) for each number of pattern copies. So e_n, e_b and e_o follow, and
one evaluation is within `margin` dB of Monte Carlo when e_b + e_o <= 10^(margin / 10) (e_b + e_n),
i.e. when e_o is at most

    needed = (10^(margin / 10) - 1) e_b + 10^(margin / 10) e_n.

The table gives each as a PSNR (dB, 8-bit sRGB, as the results score), and checks the
assumption: e_b + e_o, as a PSNR, beside the measured one evaluation against the ground truth.
Writes results/<name>.json, .md and .png.
"""

import argparse
import json
import os

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt

import benchmark_io
from internal import cli
from internal import image

# The fit result's view that the gap result's first test view is (gap_to_monte_carlo renders the
# first --views test views; this budget reads a gap result of one).
VIEW_KEY = 'test/0'
# The two results must hold the same Monte Carlo render: their one-copy "ours vs MC" scores of
# that view agree to within this (dB) when they do.
SAME_RENDER_DB = 0.01


def mse_of_psnr(psnr: float) -> float:
  """The inverse of `image.mse_to_psnr` (signals in [0, 1])."""
  return 10.0 ** (-psnr / 10.0)


def one_evaluation_budget(mc_vs_truth: float, mc_vs_mc: float, ours_vs_mc: float,
                          margin_db: float = 1.0) -> dict:
  """The error budget of the module docstring; every argument and value a PSNR in dB.

  Args:
    mc_vs_truth: Monte Carlo against the ground truth.
    mc_vs_mc: two Monte Carlo renders with other samples, against each other.
    ours_vs_mc: one evaluation against the first Monte Carlo render.
    margin_db: how far under Monte Carlo one evaluation may be.

  Returns:
    {'mc_noise': Monte Carlo against the model's exact blur, 'blur_vs_truth': that blur against
    the ground truth, 'ours_vs_blur': one evaluation against it, 'needed': the least
    'ours_vs_blur' within the margin, 'shortfall': needed - ours_vs_blur (dB, > 0: short),
    'ours_vs_truth_predicted': one evaluation against the ground truth if the errors add}.

  Raises:
    ValueError: the scores contradict uncorrelated errors (Monte Carlo's noise alone would be
      more than its whole error, or more than one evaluation's distance from it).
  """
  noise = mse_of_psnr(mc_vs_mc) / 2.0
  blur = mse_of_psnr(mc_vs_truth) - noise
  ours = mse_of_psnr(ours_vs_mc) - noise
  if blur <= 0.0 or ours <= 0.0:
    raise ValueError(
        f'Monte Carlo noise {image.mse_to_psnr(noise):.2f} dB (from MC vs MC {mc_vs_mc:.2f}) '
        f'is not below both Monte Carlo vs truth ({mc_vs_truth:.2f}) and ours vs MC '
        f'({ours_vs_mc:.2f}): the errors are not uncorrelated, and no budget follows')
  factor = 10.0 ** (margin_db / 10.0)
  needed = image.mse_to_psnr((factor - 1.0) * blur + factor * noise)
  return {'mc_noise': image.mse_to_psnr(noise), 'blur_vs_truth': image.mse_to_psnr(blur),
          'ours_vs_blur': image.mse_to_psnr(ours), 'needed': needed,
          'shortfall': needed - image.mse_to_psnr(ours),
          'ours_vs_truth_predicted': image.mse_to_psnr(blur + ours)}


def budget_rows(gap: dict, fit: dict, margin_db: float) -> list[dict]:
  """One row per setting and pattern-copies count of `fit`, at `fit`'s step.

  Raises:
    ValueError: naming the result and the field, where the two are not of one render.
  """
  if gap['views'] != 1:
    raise ValueError(f'{gap["name"]}.json: views is {gap["views"]}; the budget pairs one view '
                     '(gap_to_monte_carlo.py --views 1)')
  if not fit.get('mc_vs_mc'):
    raise ValueError(f'{fit["name"]}.json: no mc_vs_mc (run fit_and_generalisation.py with '
                     '--mc_noise)')
  if gap['mc'] != fit['mc']:
    raise ValueError(f'{gap["name"]}.json mc {gap["mc"]} and {fit["name"]}.json mc '
                     f'{fit["mc"]} differ')
  gap_rows = {row['setting']: row for row in gap['rows'] if row['step'] == fit['step']}
  rows = []
  for setting in fit['settings']:
    if setting not in gap_rows:
      raise ValueError(f'{gap["name"]}.json: no row of {setting} at step {fit["step"]}')
    gap_row = gap_rows[setting]
    ours_vs_mc = {row['copies']: row['ours_vs_mc'] for row in fit['rows']
                  if row['setting'] == setting and f'{row["split"]}/{row["view"]}' == VIEW_KEY}
    noise_key = f'{setting}/{VIEW_KEY}'
    if 1 not in ours_vs_mc or noise_key not in fit['mc_vs_mc']:
      raise ValueError(f'{fit["name"]}.json: no rows or mc_vs_mc of {noise_key} (the budget '
                       'reads test view 0: fit_and_generalisation.py --test_views 0,...)')
    if abs(ours_vs_mc[1] - gap_row['ours_vs_mc_psnr']) > SAME_RENDER_DB:
      raise ValueError(
          f'{fit["name"]}.json ours_vs_mc of {setting} {VIEW_KEY}, 1 copy, '
          f'{ours_vs_mc[1]:.3f} dB, is not {gap["name"]}.json ours_vs_mc_psnr '
          f'{gap_row["ours_vs_mc_psnr"]:.3f}: not the same Monte Carlo render')
    for copies in fit['copies']:
      budget = one_evaluation_budget(gap_row['all']['mc'], fit['mc_vs_mc'][noise_key],
                                     ours_vs_mc[copies], margin_db)
      rows.append({'setting': setting, 'blur_px': gap_row['blur_px'], 'copies': copies,
                   'mc_vs_truth': gap_row['all']['mc'],
                   # Measured for the trained pattern only (what gap_to_monte_carlo renders).
                   'ours_vs_truth': gap_row['all']['ours'] if copies == 1 else None,
                   **budget})
  return rows


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
                                   formatter_class=argparse.RawDescriptionHelpFormatter,
                                   epilog=__doc__.split('\n\n', 1)[1])
  parser.add_argument('--gap', required=True,
                      help='a gap_to_monte_carlo result name (benchmarks/results/<name>.json)')
  parser.add_argument('--fit', required=True,
                      help='a fit_and_generalisation result name of the same checkpoint')
  parser.add_argument('--margin', type=float, default=1.0, help='dB under Monte Carlo')
  parser.add_argument('--name', required=True, help='results/<name>.json, .md and .png')
  args = parser.parse_args()
  results = {}
  for flag in ('gap', 'fit'):
    path = os.path.join(benchmark_io.RESULTS, getattr(args, flag) + '.json')
    try:
      with open(path) as f:
        results[flag] = json.load(f)
    except (OSError, ValueError) as error:
      parser.error(f'--{flag}: cannot read {path}: {error}')
  try:
    rows = budget_rows(results['gap'], results['fit'], args.margin)
  except ValueError as error:
    parser.error(str(error))
  summary = {'name': args.name, 'gap': args.gap, 'fit': args.fit, 'margin_db': args.margin,
             'mc': results['fit']['mc'], 'step': results['fit']['step'],
             'configs': results['fit']['configs'], 'bindings': results['fit']['bindings'],
             'rows': rows}
  stem = benchmark_io.write_results(args.name, summary, write_table, write_plot)
  print(f'wrote {stem}.json, .md and .png')


def write_table(path: str, summary: dict) -> None:
  mc = summary['mc']
  lines = [f'# {summary["name"]}: how close one evaluation must come to its own model\'s blur',
           '', f'{" ".join(summary["configs"] + summary["bindings"])}, step {summary["step"]}, '
           f'first test view; from {summary["gap"]}.json and {summary["fit"]}.json '
           '(benchmarks/error_budget.py: mean squared errors taken to add). PSNR in dB (8-bit '
           f'sRGB). "Blur": the model\'s exact blur, which Monte Carlo {mc} tends to; "needed": '
           f'the least "ours vs blur" that puts one evaluation within {summary["margin_db"]:g} '
           f'dB of Monte Carlo {mc} against the ground truth; "check": one evaluation against '
           'the ground truth, measured / as the budget adds up.', '',
           f'| setting | blur px | copies | MC {mc} vs truth | MC {mc} vs blur (noise) | '
           'blur vs truth | ours vs blur | needed | short by | check |',
           '|---|---:|---:|---:|---:|---:|---:|---:|---:|---|']
  for row in summary['rows']:
    check = (f'{row["ours_vs_truth"]:.2f} / {row["ours_vs_truth_predicted"]:.2f}'
             if row['ours_vs_truth'] is not None else '')
    lines.append(f'| {row["setting"]} | {row["blur_px"]:.1f} | {row["copies"]} | '
                 f'{row["mc_vs_truth"]:.2f} | {row["mc_noise"]:.2f} | '
                 f'{row["blur_vs_truth"]:.2f} | {row["ours_vs_blur"]:.2f} | '
                 f'{row["needed"]:.2f} | {row["shortfall"]:.2f} | {check} |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """One evaluation's distance from its model's blur beside what the margin needs, per row."""
  rows = summary['rows']
  labels = [f'{row["setting"]}\n{row["copies"]} cop{"y" if row["copies"] == 1 else "ies"}'
            for row in rows]
  positions = range(len(rows))
  fig, axis = plt.subplots(figsize=(1.6 * len(rows) + 2, 4), dpi=120)
  axis.bar([p - 0.2 for p in positions], [row['ours_vs_blur'] for row in rows], 0.4,
           label='one evaluation vs its model\'s blur')
  axis.bar([p + 0.2 for p in positions], [row['needed'] for row in rows], 0.4,
           label=f'needed to be within {summary["margin_db"]:g} dB of MC {summary["mc"]}')
  low = min(min(row['ours_vs_blur'], row['needed']) for row in rows) - 3
  axis.set_ylim(low, max(row['needed'] for row in rows) + 4)  # Room for the legend.
  axis.set_xticks(list(positions), labels)
  axis.set_ylabel('PSNR (dB)')
  axis.set_title(f'{summary["name"]} (step {summary["step"]})')
  axis.legend(loc='upper left')
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
