"""benchmarks/long_run.py: the speed it plans with, the schedule it picks, a plan reused only with
the flags it was made with, its table and its bundle; and (slow) the whole run through
benchmarks/gpu_long_run.sh, as a GPU machine would run it, on the bundled scene with a
debug-sized lens model."""

import argparse
import glob
import json
import os
import shutil
import subprocess
import sys
import tarfile

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(REPO, 'benchmarks'))
import long_run  # noqa: E402


def interval(step: int, steps_per_second: float) -> dict:
  return {'step': step, 'steps_per_second': steps_per_second}


def test_the_speed_leaves_out_the_first_interval_and_weighs_intervals_by_their_time():
  records = [interval(100, 1.0), {'step': 100, 'test_psnr': 20.0},  # Compiled, then evaluated.
             interval(200, 10.0), interval(300, 20.0)]
  # 200 steps in 100 / 10 + 100 / 20 = 15 s (the mean of the two speeds would say 15).
  assert long_run.speed_after_compilation(records) == pytest.approx(200 / 15)
  with pytest.raises(SystemExit, match='at least 2'):
    long_run.speed_after_compilation(records[:2])


def test_the_plan_takes_the_longest_doubling_that_fits_with_its_start():
  # 20,000 steps at 100 steps/s: 200 s, 220 s (3.67 minutes) with the overhead.
  one = 20000 / 100 * long_run.OVERHEAD / 60
  assert long_run.plan_schedule(20000, 100.0, 0.0, 2 * one + 0.01, 6) == 2
  assert long_run.plan_schedule(20000, 100.0, 0.0, 2 * one - 0.01, 6) == 1
  assert long_run.plan_schedule(20000, 100.0, 60.0, 2 * one + 0.01, 6) == 1  # A minute's start.
  assert long_run.plan_schedule(20000, 100.0, 0.0, 100 * one, 6) == 64
  assert long_run.plan_schedule(20000, 100.0, 0.0, 100 * one, 3) == 8
  with pytest.raises(SystemExit, match='would take 4.7 minutes'):
    long_run.plan_schedule(20000, 100.0, 60.0, 3.0, 6)


def test_intervals_hold_whole_metrics_intervals():
  assert long_run.multiple_of(1750, 100) == 1700
  assert long_run.multiple_of(2500, 100) == 2500
  assert long_run.multiple_of(5, 100) == 100


def flags(**changes) -> argparse.Namespace:
  values = dict(gin_configs=['configs/debug.gin'], gin_bindings=[], minutes=5.0,
                probe_steps=400, max_doublings=6, name='t')
  values.update(changes)
  return argparse.Namespace(**values)


def test_a_plan_is_reused_with_its_own_flags_only(tmp_path, monkeypatch):
  monkeypatch.setattr(long_run, 'run_dir', lambda name: str(tmp_path / name))
  monkeypatch.setattr(long_run, 'RESULTS', str(tmp_path))
  probes = []
  monkeypatch.setattr(long_run, 'make_plan', lambda args, config, env: probes.append(1) or {
      'flags': long_run.plan_flags(args), 'max_steps': 80})
  first = long_run.load_or_make_plan(flags(), None, {})
  assert probes == [1] and json.load(open(tmp_path / 't' / 'plan.json')) == first
  assert long_run.load_or_make_plan(flags(), None, {}) == first and probes == [1]  # No probe.
  with pytest.raises(SystemExit, match='--fresh'):
    long_run.load_or_make_plan(flags(minutes=9.0), None, {})


def test_a_new_plan_is_refused_over_results_of_its_name(tmp_path, monkeypatch):
  monkeypatch.setattr(long_run, 'run_dir', lambda name: str(tmp_path / 'runs' / name))
  monkeypatch.setattr(long_run, 'RESULTS', str(tmp_path))
  monkeypatch.setattr(long_run, 'make_plan', lambda args, config, env: pytest.fail('probed'))
  for f in ('t_quality.json', 'tx_quality.json', 't_other.json'):
    open(tmp_path / f, 'w').close()
  with pytest.raises(SystemExit, match=r'--name t \(t_quality.json\)'):
    long_run.load_or_make_plan(flags(), None, {})


def test_the_summary_and_table_give_one_evaluation_minus_monte_carlo_on_the_same_views(
    tmp_path, monkeypatch):
  monkeypatch.setattr(long_run, 'RESULTS', str(tmp_path))
  quality = {'machine': 'm', 'settings': [
      {'setting': 's2', 'blur_px': 4.5, 'ours': {'psnr': 37.0},
       'monte_carlo': {'16': {'psnr': 36.0, 'views': 8},
                       '256': {'psnr': 40.0, 'views': 1, 'ours_psnr_same_views': 37.5}}}]}
  # The first interval ends at time 1030 after 30 s (its compilation); the last record at 1150.
  records = [dict(interval(100, 4.0), time=1030.0, train_seconds=30.0),
             dict(interval(200, 10.0), time=1040.0, train_seconds=40.0),
             {'step': 200, 'test_psnr': 40.0, 'time': 1150.0}]
  plan = {'factor': 4, 'max_steps': 80000, 'probe_steps_per_second': 100.0,
          'predicted_train_minutes': 2.9, 'flags': {'gin_configs': ['c.gin'], 'gin_bindings': []}}
  summary = long_run.summarize('n', plan, records, quality)
  assert summary['train_wall_minutes'] == pytest.approx(150 / 60)
  assert summary['steps_per_second'] == pytest.approx(10.0)
  assert summary['results'] == ['n_long_run.json', 'n_long_run.md']
  assert summary['settings'][0]['monte_carlo']['16']['ours_same_views'] == 37.0
  long_run.write_table(str(tmp_path / 't.md'), summary)
  rows = [line for line in open(tmp_path / 't.md') if line.startswith('| s2')]
  assert rows == ['| s2 | 4.5 | 37.00 | 16 | 8 | 36.00 | +1.00 |\n',
                  '| s2 | 4.5 | 37.50 | 256 | 1 | 40.00 | -2.50 |\n']


def test_the_gpu_script_parses():
  subprocess.run(['bash', '-n', os.path.join(REPO, 'benchmarks', 'gpu_long_run.sh')], check=True)


def test_the_bundle_keeps_paths_relative_to_the_repository(tmp_path):
  files = [os.path.join(REPO, 'README.md'), os.path.join(REPO, 'configs', 'debug.gin')]
  path = str(tmp_path / 'b.tar.gz')
  long_run.bundle(path, files)
  with tarfile.open(path) as tar:
    assert tar.getnames() == ['README.md', 'configs/debug.gin']
    assert tar.extractfile('configs/debug.gin').read() == open(files[1], 'rb').read()
  assert os.listdir(tmp_path) == ['b.tar.gz']  # No partial file left.


@pytest.mark.slow
def test_a_long_run_of_a_debug_lens_model_plans_trains_scores_and_bundles(tmp_path):
  name = f'pytest_long_run_{os.getpid()}'
  out = tmp_path / 'out'
  command = ['bash', os.path.join(REPO, 'benchmarks', 'gpu_long_run.sh'), str(out),
             '--gin_configs=configs/debug.gin', '--gin_configs=configs/filters/lens.gin',
             '--minutes', '1', '--probe_steps', '20', '--max_doublings', '1', '--mc', '2',
             '--settings', 'dof_gauss_s2', '--spectrum_settings', 'dof_gauss_s2',
             '--spectrum_mc', '4', '--ratio_rounds', '1', '--name', name]
  try:
    # The script finds the repository; PYTHON: this interpreter, not the PATH's python3.
    subprocess.run(command, check=True, cwd=tmp_path, env=dict(os.environ, PYTHON=sys.executable))
    summary = json.load(open(os.path.join(long_run.RESULTS, f'{name}_long_run.json')))
    # debug.gin's 40 steps at hundreds of steps/s fit a minute twice over.
    assert summary['plan']['factor'] == 2 and summary['plan']['max_steps'] == 80
    assert [r['setting'] for r in summary['settings']] == ['dof_gauss_s2']
    log = open(out / 'log.txt').read()
    assert log.startswith('jax ')  # What JAX runs on, first.
    # Bundled after the training, after blur_quality and at the end.
    assert [line.split(': ')[1] for line in log.splitlines()
            if 'long_run.tar.gz: ' in line] == ['3 files', '10 files', '17 files']
    with tarfile.open(out / 'long_run.tar.gz') as tar:
      names = set(tar.getnames())
    assert {f'benchmarks/results/{name}_{part}' for part in (
        'long_run.json', 'long_run.md', 'quality.json', 'quality_views.png', 'spectrum.json',
        'spectrum_maps.png', 'train_curve.png')} <= names
    assert f'runs/long_{name}/train/metrics.jsonl' in names
  finally:
    for f in os.listdir(long_run.RESULTS):
      if f.startswith(name + '_'):
        os.remove(os.path.join(long_run.RESULTS, f))
    shutil.rmtree(os.path.join(REPO, 'runs', f'long_{name}'), ignore_errors=True)


LONG_RUNS = sorted(os.path.basename(p)[:-len('_long_run.json')]
                   for p in glob.glob(os.path.join(long_run.RESULTS, '*_long_run.json')))


@pytest.mark.parametrize('name', LONG_RUNS)
def test_committed_long_run_tables_are_what_their_json_says(name, tmp_path):
  """A committed long run's own table, and its blur_quality and error_spectrum tables, are what
  their writers make of the JSON beside them."""
  import blur_quality
  import error_spectrum
  stems = {long_run: f'{name}_long_run', blur_quality: f'{name}_quality',
           error_spectrum: f'{name}_spectrum'}
  for module, stem in stems.items():
    path = os.path.join(long_run.RESULTS, stem)
    if module is error_spectrum and not os.path.isfile(path + '.json'):
      continue  # Run with --no_spectrum.
    with open(path + '.json') as f:
      summary = json.load(f)
    assert summary['name'] == (name if module is long_run else stem)
    module.write_table(str(tmp_path / 'table.md'), summary)
    assert (tmp_path / 'table.md').read_text() == open(path + '.md').read(), stem
