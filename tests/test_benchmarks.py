"""The benchmarks' arithmetic (no rendering): speed-up at equal PSNR, feature overheads and their
2% verdicts, blur_quality's like-for-like table, PSNR at equal training time, and that
the committed tables are what their JSON says."""

import argparse
import glob
import json
import os
import sys
import types

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                'benchmarks'))
import benchmark_io  # noqa: E402
import blur_quality  # noqa: E402
import compositing_order  # noqa: E402
import cost_of_features  # noqa: E402
import edge_error  # noqa: E402
import fit_and_generalisation  # noqa: E402
import empty_space  # noqa: E402
import error_budget  # noqa: E402
import error_spectrum  # noqa: E402
import equal_time  # noqa: E402
import gap_to_monte_carlo  # noqa: E402
import latest_tables  # noqa: E402
import pattern_copies  # noqa: E402
import time_vs_error  # noqa: E402
from internal import checkpoints  # noqa: E402
from internal import configs  # noqa: E402
from internal import errors  # noqa: E402
from internal import filters  # noqa: E402
from internal import image  # noqa: E402


def test_speedup_interpolates_monte_carlo_in_log_time():
  # MC: 30 dB at 1 s, 34 dB at 4 s. Ours 32 dB at 0.1 s: MC needs exp(mean of logs) = 2 s.
  # Times in sharp renders (the key the benchmark compares); seconds are not what it reads.
  point = lambda psnr, time: {'psnr': psnr, time_vs_error.TIME_KEY: time, 'seconds_per_image': 7.0}
  mc = {1: point(30.0, 1.0), 4: point(34.0, 4.0)}
  result = time_vs_error.speedup(point(32.0, 0.1), mc)
  assert result['speedup_vs_mc_at_equal_psnr'] == pytest.approx(20.0)
  never = time_vs_error.speedup(point(35.0, 0.1), mc)
  assert never['speedup_vs_mc_at_equal_psnr'] is None and '> 40x' in never['reason']


def test_within_2_percent_is_unknown_when_a_cost_is_missing():
  assert cost_of_features.within_2_percent([0.01, -0.02, 0.0]) is True
  assert cost_of_features.within_2_percent([0.01, 0.025]) is False
  assert cost_of_features.within_2_percent([-0.05, 0.02]) is True  # Faster costs nothing.
  assert cost_of_features.within_2_percent([0.01, None]) is None


def _variant(seconds: float, flops: float, bytes_: float,
             graph: str = 'plain') -> types.SimpleNamespace:
  costs = {'flops': flops, 'bytes': bytes_, 'graph': graph}
  return types.SimpleNamespace(render_seconds=[seconds, 2 * seconds],
                               step_seconds=[seconds, 2 * seconds],
                               costs={'render': costs, 'step': dict(costs)})


def test_overheads_are_ratios_to_the_plain_builds_per_round():
  variants = {'plain': [_variant(1.0, 100.0, 1000.0), _variant(1.0, 100.0, 1000.0)],
              'lens': [_variant(1.1, 101.0, 1030.0, 'lens'), _variant(1.3, 101.0, 1030.0, 'lens')],
              'not_enabled': [_variant(1.05, 100.0, 1000.0)]}
  lens = cost_of_features.overheads(variants)['lens']
  assert not lens['render_same_graph_as_plain'] and not lens['step_same_graph_as_plain']
  assert cost_of_features.overheads(variants)['not_enabled']['render_same_graph_as_plain']
  assert lens['render_build_ratios'] == pytest.approx([0.1, 0.3])
  assert lens['render_overhead'] == pytest.approx(0.2)
  assert lens['step_flops_overhead'] == pytest.approx(0.01)
  assert lens['render_bytes_overhead'] == pytest.approx(0.03)


def _setting(name: str, mc_views: int) -> dict:
  return {'setting': name, 'ours': {'psnr': 30.5, 'psnr_per_view': [30.0, 31.0]},
          'monte_carlo': {16: {'psnr': 33.0, 'views': mc_views, 'ours_psnr_same_views': 30.0,
                               'parts_psnr_same_views': {2: 32.0}}}}


def test_same_views_table_only_when_monte_carlo_scored_fewer_views():
  assert blur_quality.same_views_table([_setting('s0', 2)], [2]) == []
  lines = blur_quality.same_views_table([_setting('s0', 1), _setting('s1', 1)], [2])
  assert lines[-2:] == ['| s0 | 1 | 16 | 33.00 | 30.00 | 32.00 |',
                        '| s1 | 1 | 16 | 33.00 | 30.00 | 32.00 |']
  assert blur_quality.mean_of_first(_setting('s0', 1)['ours'], 1) == 30.0


def test_edge_error_scores_each_view_over_all_settings_and_its_own_pixels():
  import numpy as np
  from internal import evaluation
  rng = np.random.default_rng(3)
  num_settings, num_views = 3, 2
  gt = [rng.uniform(0.2, 0.8, (num_views, 6, 5, 3)) for _ in range(num_settings)]
  # Errors grow with the setting and the view, so pooling the wrong axis changes every score.
  noise = lambda scale: [g + scale * (1 + s) * np.arange(1, num_views + 1)[:, None, None, None]
                         * rng.normal(size=g.shape) for s, g in enumerate(gt)]
  ours, mc = noise(0.01), noise(0.02)
  masks = [rng.uniform(size=(num_views, 6, 5)) < 0.3 for _ in range(num_settings)]
  rows = edge_error.view_rows(list(zip(gt, ours, mc, masks)), [np.arange(3.0)] * num_views, 'mc16')
  assert [r['view'] for r in rows] == [0, 1]
  for view, row in enumerate(rows):
    pick = lambda images: np.stack([x[view] for x in images])
    edges = pick(masks)
    assert row['edge_fraction'] == pytest.approx(edges.mean())
    for region, mask in (('all', np.ones_like(edges)), ('edge', edges), ('smooth', ~edges)):
      assert row[region]['ours'] == pytest.approx(
          evaluation.masked_psnr(pick(ours), pick(gt), mask))
      assert row[region]['mc16'] == pytest.approx(
          evaluation.masked_psnr(pick(mc), pick(gt), mask))
  assert rows[1]['all']['ours'] < rows[0]['all']['ours']


RESULTS = benchmark_io.RESULTS
# Every committed gap_to_monte_carlo result (its names end in _gap or _gap_<suffix>), found
# rather than listed, so a new run's table is checked without editing this file.
GAP_RESULTS = sorted(os.path.basename(path)[:-len('.json')]
                     for path in glob.glob(os.path.join(RESULTS, '*_gap*.json')))
# Likewise every pattern_copies result (names ending in _copies_<step>).
COPIES_RESULTS = sorted(os.path.basename(path)[:-len('.json')]
                        for path in glob.glob(os.path.join(RESULTS, '*_copies_*.json')))
# And every fit_and_generalisation result (names ending in _fit_<step>).
FIT_RESULTS = sorted(os.path.basename(path)[:-len('.json')]
                     for path in glob.glob(os.path.join(RESULTS, '*_fit_*.json')))
# And every error_budget result (names ending in _budget_<step>).
BUDGET_RESULTS = sorted(os.path.basename(path)[:-len('.json')]
                        for path in glob.glob(os.path.join(RESULTS, '*_budget_*.json')))
# And every error_spectrum result (names ending in _spectrum_<step>).
SPECTRUM_RESULTS = sorted(os.path.basename(path)[:-len('.json')]
                          for path in glob.glob(os.path.join(RESULTS, '*_spectrum_*.json')))


@pytest.mark.parametrize('module, name', [(blur_quality, 'dof_grid_parts_quality'),
                                          (blur_quality, 'motion_grid_parts_quality'),
                                          (time_vs_error, 'time_vs_error_grid'),
                                          (time_vs_error, 'time_vs_error'),
                                          (time_vs_error, 'time_vs_error_mc64'),
                                          (edge_error, 'motion_grid_views_edges'),
                                          (blur_quality, 'dof_grid_n24_parts_12k'),
                                          (equal_time, 'dof_grid_vs_cpu_equal_time'),
                                          (empty_space, 'dof_grid_empty_space'),
                                          (compositing_order,
                                           'dof_grid_n24_teacher_compositing_4k'),
                                          (blur_quality, 'dof_grid_n24_bigA_quality')]
                         + [(gap_to_monte_carlo, name) for name in GAP_RESULTS]
                         + [(pattern_copies, name) for name in COPIES_RESULTS]
                         + [(fit_and_generalisation, name) for name in FIT_RESULTS]
                         + [(error_budget, name) for name in BUDGET_RESULTS]
                         + [(error_spectrum, name) for name in SPECTRUM_RESULTS])
def test_tables_are_what_their_json_says(module, name, tmp_path):
  """Each committed table (parts columns included: the aperture's for depth of field, the
  exposure's for motion) is what the table writer makes of the committed JSON beside it."""
  with open(os.path.join(RESULTS, name + '.json')) as f:
    summary = json.load(f)
  assert summary['name'] == name  # The file is the run it says it is.
  module.write_table(str(tmp_path / 'table.md'), summary)
  with open(os.path.join(RESULTS, name + '.md')) as f:
    committed = f.read()
  written = (tmp_path / 'table.md').read_text()
  assert written == committed
  if module is blur_quality and name.startswith('dof') and '_parts' in name:
    assert '| ours, 4 parts | ours, 9 parts |' in written
  if name.startswith('time'):
    assert 'ours, aperture in 4 parts (4 evaluations)' in written
    assert 'ours, exposure in 2 parts (2 evaluations)' in written


@pytest.mark.usefixtures('small_mlps')
def test_compositing_orders_agree_without_an_aperture_and_part_with_one():
  """compositing_order.py: with A = 0 every lens ray is the chief ray, so averaging the field
  over the beam before compositing is compositing each ray; with an aperture the beam's mean
  colour is not the per-ray average."""
  import jax
  from conftest import synthetic_rays
  from internal import filters
  from internal import models
  lens = filters.LensFilter().with_scene(2.0, 6.0, 1.0)
  model = models.Model(num_prop_samples=8, num_nerf_samples=4, filters=(lens,),
                       nerf_opacity='occupancy')
  rays = synthetic_rays(12)
  with_aperture = lambda a: rays.replace(lens=np.broadcast_to(np.float32([4.0, a]), (12, 2)))
  params = model.init(jax.random.PRNGKey(0), None, with_aperture(0.0), 1.0)['params']
  renders = lambda a: {k: np.asarray(v) for k, v in compositing_order.compositing_orders(
      model, params, lens, 6, 32, with_aperture(a)).items()}
  sharp = renders(0.0)
  for name in ('beam_mean_colour', 'beam_weighted_colour'):
    np.testing.assert_allclose(sharp[name], sharp['per_ray'], atol=1e-5)
  blurred = renders(0.5)
  assert np.abs(blurred['beam_mean_colour'] - blurred['per_ray']).max() > 1e-3
  assert np.abs(blurred['per_ray'] - sharp['per_ray']).max() > 1e-3
  # One lens ray is its own beam: the beam's transparency and colours, composited, are that
  # ray's render, off the chief ray too.
  one = {k: np.asarray(v) for k, v in compositing_order.compositing_orders(
      model, params, lens, 1, 32, with_aperture(0.5)).items()}
  assert np.abs(one['per_ray'] - sharp['per_ray']).max() > 1e-3
  for name in ('beam_mean_colour', 'beam_weighted_colour'):
    np.testing.assert_allclose(one[name], one['per_ray'], atol=1e-5)


def test_program_digest_tells_the_same_computation_from_another():
  import jax
  import jax.numpy as jnp
  x = jnp.ones((8, 8))
  twice = cost_of_features.costs_of(jax.jit(lambda a: a @ a * 2.0), x)
  again = cost_of_features.costs_of(jax.jit(lambda b: b @ b * 2.0), x)
  other = cost_of_features.costs_of(jax.jit(lambda a: a @ a * 3.0), x)
  assert twice['graph'] == again['graph'] != other['graph']
  assert twice['flops'] is None or twice['flops'] > 0


def test_blur_quality_table_without_monte_carlo(tmp_path):
  """`--mc ''` (the time ratio alone): the table has ours and the ratio, no empty columns."""
  entry = {'setting': 's0', 'parameters': 'F=3 A=0.1', 'blur_px': 1.5, 'ours': {'psnr': 30.5},
           'time_ratio_vs_sharp': 1.049, 'time_ratio_rounds': 15, 'monte_carlo': {}}
  summary = {'name': 'n', 'filter': 'lens', 'aperture_shape': 'gaussian', 'configs': ['c.gin'],
             'step': 10, 'machine': 'm', 'sharp_test': {'psnr': 35.0}, 'settings': [entry]}
  blur_quality.write_table(str(tmp_path / 't.md'), summary)
  lines = (tmp_path / 't.md').read_text().splitlines()
  assert 'median over 15 rounds' in lines[2]
  assert lines[4:] == ['| setting | parameters | blur px | ours | ours time / sharp |',
                       '|---|---|---:|---:|---:|', '| s0 | F=3 A=0.1 | 1.5 | 30.50 | 1.049 |']


def test_equal_time_reads_the_baseline_at_the_step_of_equal_time():
  baseline = [{'step': 1000, 'test_psnr': 30.0}, {'step': 3000, 'test_psnr': 34.0}]
  model = [{'step': 500, 'test_psnr': 29.0}, {'step': 1000, 'test_psnr': 33.5},
           {'step': 2000, 'test_psnr': 35.0}]
  # A model step costs 2 baseline steps: model step 1000 is baseline step 2000 (32 dB).
  rows = equal_time.compare(model, baseline, step_ratio=2.0)
  assert [r['baseline_step'] for r in rows] == [1000.0, 2000.0, 4000.0]
  assert rows[0]['baseline_psnr'] == pytest.approx(30.0)
  assert rows[1]['model_minus_baseline'] == pytest.approx(1.5)
  assert rows[2]['baseline_psnr'] is None and rows[2]['model_minus_baseline'] is None
  assert equal_time.psnr_at_step(baseline, 999) is None


def test_equal_time_compares_configs_by_content_not_by_name():
  """A config reached another way (a binding restating the file's value or a parameter's
  default) is the same config; where a run writes is not part of it; a changed value is, and
  both lines are named."""
  plain = equal_time.timed_config(['configs/dof_grid.gin'], [])
  restated = equal_time.timed_config(['configs/dof_grid.gin'],
                                     ['Model.num_nerf_samples = 24',
                                      'Model.filter_conditioning = True', 'Config.seed = 0',
                                      f"Config.checkpoint_dir = '{'/long' * 20}'"])
  other = equal_time.timed_config(['configs/dof_grid.gin'], ['Model.num_nerf_samples = 16'])
  assert configs.config_differences(plain, restated) == []
  assert configs.config_differences(plain, other) == ['- Model.num_nerf_samples = 24',
                                                         '+ Model.num_nerf_samples = 16']
  assert configs.config_differences(
      plain, equal_time.timed_config(['configs/dof_grid.gin'], ['Config.seed = 1'])
  ) == ['+ Config.seed = 1']
  assert configs.config_differences(plain, equal_time.timed_config(
      ['configs/dof_grid.gin'], ['Model.filter_conditioning = False'])
  ) == ['+ Model.filter_conditioning = False']
  # A restatement must have the default's type (gin would pass the int 1, not True).
  assert configs.restates_default('Model.filter_conditioning = True')
  assert not configs.restates_default('Model.filter_conditioning = 1')
  assert not configs.restates_default('Model.filters = (@LensFilter(),)')
  assert configs.config_differences(plain, equal_time.timed_config(['configs/cpu.gin'], []))
  # gin wraps a long value onto a continuation line; it still belongs to its binding.
  long_path = equal_time.timed_config(['configs/dof_grid.gin'],
                                      [f"Config.data_dir = '{'/d' * 40}'"])
  assert configs.config_differences(plain, long_path) == [
      "- Config.data_dir = 'data/stilllife'", f"+ Config.data_dir = '{'/d' * 40}'"]


def test_train_curves_record_the_config_they_were_trained_with():
  """The curve that equal time is measured on records its run's config, and it is the shipped
  dof_grid.gin's (if the config changes, the curve must be retrained or the README says so)."""
  import json
  with open(os.path.join(RESULTS, 'dof_grid_n24_train_curve.json')) as f:
    curve = json.load(f)
  assert configs.config_differences(
      curve['config_gin'], equal_time.timed_config(['configs/dof_grid.gin'], [])) == []


def test_blur_quality_selects_named_settings_and_names_the_unknown():
  settings = [{'name': 's0'}, {'name': 's1'}, {'name': 's2'}]
  assert blur_quality.select_settings(settings, '', 'scene') == settings
  assert blur_quality.select_settings(settings, 's2, s0', 'scene') == [{'name': 's0'},
                                                                      {'name': 's2'}]
  with pytest.raises(SystemExit, match='s7 not among .* in scene: s0, s1, s2'):
    blur_quality.select_settings(settings, 's0,s7', 'scene')


def test_settings_of_kernels_keep_the_kernels_kind_and_exit_naming_a_scene_without_it(tmp_path):
  os.makedirs(tmp_path / 'gt')
  scene = [{'name': f'{kind}_{i}', 'kind': kind, 'image_dir': f'gt/{kind}_{i}'}
           for kind in ('gaussian_aperture', 'motion', 'thinlens_disk') for i in range(2)]
  with open(tmp_path / 'gt' / 'settings.json', 'w') as f:
    json.dump({'settings': scene}, f)
  gaussian, disk = filters.LensFilter(), filters.LensFilter(aperture_shape='disk')
  names = lambda settings: [s['name'] for s in settings]
  assert names(blur_quality.settings_of_kernels((gaussian,), '', str(tmp_path))) == [
      'gaussian_aperture_0', 'gaussian_aperture_1']
  assert names(blur_quality.settings_of_kernels((filters.MotionFilter(),), 'motion_1',
                                                str(tmp_path))) == ['motion_1']
  with pytest.raises(SystemExit, match='motion_0 not among'):
    blur_quality.settings_of_kernels((disk,), 'motion_0', str(tmp_path))
  with open(tmp_path / 'gt' / 'settings.json', 'w') as f:
    json.dump({'settings': scene[:2]}, f)
  with pytest.raises(SystemExit, match=f"{tmp_path}: no ground-truth settings of kind 'motion'"):
    blur_quality.settings_of_kernels((filters.MotionFilter(),), '', str(tmp_path))


def test_fit_and_generalisation_takes_views_of_the_split_and_names_the_flag(capsys):
  parser = argparse.ArgumentParser()
  assert fit_and_generalisation.chosen_views(parser, '--train_views', '37,0,37', 100) == [0, 37]
  for text in ('100', '-1', 'a'):
    with pytest.raises(SystemExit):
      fit_and_generalisation.chosen_views(parser, '--train_views', text, 100)
    assert '--train_views' in capsys.readouterr().err
  assert pattern_copies.copy_counts(parser, '4,2,4') == [1, 2, 4]  # The trained pattern too.
  for text in ('0', '1,x'):
    with pytest.raises(SystemExit):
      pattern_copies.copy_counts(parser, text)
    assert '--copies' in capsys.readouterr().err


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
  return float(image.mse_to_psnr(np.mean((a - b) ** 2)))  # Floats, so no [0, 1] clipping.


def test_error_budget_recovers_the_unseen_blur_and_its_margin():
  """Brute force: images with independent errors of known size. The budget recovers one
  evaluation's distance from the exact blur (which it never sees), and an evaluation made
  exactly 'needed' from the blur lands the margin under Monte Carlo against the truth."""
  rng = np.random.default_rng(0)
  shape = (400, 400, 3)
  truth = rng.uniform(0.2, 0.8, shape)
  blur = truth + rng.normal(0.0, 0.006, shape)  # The sharp field's error, blurred.
  mc, mc_other = (blur + rng.normal(0.0, 0.005, shape) for _ in range(2))  # Sample noise.
  ours = blur + rng.normal(0.0, 0.012, shape)
  budget = error_budget.one_evaluation_budget(_psnr(mc, truth), _psnr(mc, mc_other),
                                              _psnr(ours, mc), margin_db=1.0)
  assert budget['ours_vs_blur'] == pytest.approx(_psnr(ours, blur), abs=0.05)
  assert budget['mc_noise'] == pytest.approx(_psnr(mc, blur), abs=0.05)
  assert budget['blur_vs_truth'] == pytest.approx(_psnr(blur, truth), abs=0.1)
  assert budget['ours_vs_truth_predicted'] == pytest.approx(_psnr(ours, truth), abs=0.05)
  assert budget['shortfall'] > 0  # 0.012 is far more than a 1 dB margin allows.
  sigma = np.sqrt(error_budget.mse_of_psnr(budget['needed']))
  just_enough = blur + rng.normal(0.0, sigma, shape)
  assert _psnr(just_enough, truth) == pytest.approx(_psnr(mc, truth) - 1.0, abs=0.05)
  with pytest.raises(ValueError, match='not uncorrelated'):  # Noise above Monte Carlo's error.
    error_budget.one_evaluation_budget(40.0, 36.0, 35.0)


def test_radial_power_sums_to_the_mean_squared_error_and_is_flat_for_white_noise():
  rng = np.random.default_rng(0)
  noise = rng.normal(0.0, 0.1, (3, 48, 64, 3))
  power = error_spectrum.radial_power(noise)
  windowed = noise * error_spectrum.hann_window(48, 64)
  assert power.sum() == pytest.approx(np.mean(windowed**2), rel=1e-9)  # Parseval.
  assert power.sum() == pytest.approx(np.mean(noise**2), rel=0.05)  # Stationary: its power.
  shares = error_spectrum.band_shares(48, 64)
  # Inside the Nyquist radius a band's share is its annulus's area in the unit square of
  # frequencies (to the grid's counting, finer for a larger image).
  edges = np.asarray(error_spectrum.BAND_EDGES[:10])
  annuli = np.pi * np.diff(edges**2)
  np.testing.assert_allclose(error_spectrum.band_shares(512, 512)[2:9], annuli[2:], rtol=0.02)
  # White: each band holds its share of the frequencies (the lowest bands hold too few of them
  # for a steady estimate).
  np.testing.assert_allclose(power[4:] / shares[4:], np.mean(noise**2), rtol=0.15)
  smooth_power = error_spectrum.radial_power(error_spectrum.gaussian_blur(noise, 3.0))
  # A 3 px blur passes 2% of the amplitude at 0.15 cycles / px: the window keeps the borders'
  # wrap-around jumps from leaking above it.
  assert smooth_power[:5].sum() > 0.999 * smooth_power.sum()
  with pytest.raises(ValueError, match='band edges end'):
    error_spectrum.radial_power(noise, edges=(0.0, 0.25, 0.5))


def test_error_spectrum_recovers_each_error_from_the_four_renders():
  """Brute force: a blur B, one evaluation with a smooth error of its own, two Monte Carlo
  renders with white noise, a truth with an error of its own. The spectra take the noise out of
  one evaluation's distance from Monte Carlo, put its error in the low bands, and the post-blur
  test tells an under-blurred evaluation from this one."""
  rng = np.random.default_rng(1)
  shape = (2, 64, 64, 3)
  blur = 0.5 + error_spectrum.gaussian_blur(rng.normal(0.0, 0.3, shape), 2.0)
  truth = blur + rng.normal(0.0, 0.004, shape)
  mc, mc_other = (blur + rng.normal(0.0, 0.01, shape) for _ in range(2))
  smooth_error = error_spectrum.gaussian_blur(rng.normal(0.0, 0.1, shape), 4.0)
  ours = blur + smooth_error
  row = error_spectrum.setting_row('s', 4.5, ours, mc, mc_other, truth, [0.0, 1.0])
  mse = lambda a, b: np.mean((a - b)**2)
  assert row['psnr']['ours_vs_blur'] == pytest.approx(
      error_spectrum.psnr_of_mse(mse(ours, blur)), abs=0.3)
  assert row['psnr']['mc_noise'] == pytest.approx(error_spectrum.psnr_of_mse(mse(mc, blur)),
                                                  abs=0.1)
  assert row['psnr']['blur_vs_truth'] == pytest.approx(
      error_spectrum.psnr_of_mse(mse(truth, blur)), abs=0.5)
  bands = np.asarray(row['bands']['ours_vs_blur'])
  assert bands[:4].sum() > 0.9 * bands.sum()  # A 4 px smooth error: under 0.1 cycle/px.
  assert row['post_blur'][1]['vs_truth'] < row['post_blur'][0]['vs_truth']  # Not under-blurred.
  # Its error is independent of the blur: gain 1 where the blur has content (a 2 px blur of
  # white noise: up to 0.15 cycle / px); the attenuated blur's gain is its factor.
  np.testing.assert_allclose(row['gain'][1:5], 1.0, atol=0.1)  # Band 0: too few frequencies.
  halved = blur.mean() + 0.5 * (blur - blur.mean())
  faded = error_spectrum.setting_row('s', 4.5, halved, mc, mc_other, truth, [0.0])
  np.testing.assert_allclose(faded['gain'][:5], 0.5, atol=0.05)
  sharp_detail = ours + rng.normal(0.0, 0.05, shape)  # Detail the blur does not have.
  under = error_spectrum.setting_row('s', 4.5, sharp_detail, mc, mc_other, truth, [0.0, 1.0])
  assert under['post_blur'][1]['vs_truth'] > under['post_blur'][0]['vs_truth']
  excess = np.asarray(under['bands']['ours_vs_blur']) - bands
  assert excess[4:].sum() > 0.9 * excess.sum()  # White detail: mostly above 0.1 cycle / px.


def test_error_spectrum_keeps_one_evaluation_apart_per_pattern_copies():
  # The Monte Carlo renders and the truth are shared; one evaluation at other copies is not.
  assert error_spectrum.render_key('s2', 'ours', 1) == 's2/ours'
  assert error_spectrum.render_key('s2', 'ours', 2) == 's2/ours_copies2'
  assert error_spectrum.render_key('s2', 'mc', 2) == 's2/mc'
  assert error_spectrum.copies_text(1) == ''
  assert '2 pattern copies' in error_spectrum.copies_text(2)


def test_error_spectrum_post_blur_widths_start_at_zero_and_name_the_flag(capsys):
  parser = argparse.ArgumentParser()
  assert error_spectrum.sigmas(parser, '2,0.5') == [0.0, 0.5, 2.0]
  for bad in ('1,x', '-1'):
    with pytest.raises(SystemExit):
      error_spectrum.sigmas(parser, bad)
    assert '--post_blur' in capsys.readouterr().err


def test_error_budget_pairs_one_render_of_the_two_results():
  gap = {'name': 'g', 'views': 1, 'mc': 256, 'rows': [
      {'step': 20, 'setting': 's2', 'blur_px': 4.5, 'all': {'ours': 36.5, 'mc': 41.5},
       'ours_vs_mc_psnr': 36.2}]}
  fit = {'name': 'f', 'mc': 256, 'step': 20, 'copies': [1, 2], 'settings': {'s2': {}},
         'mc_vs_mc': {'s2/test/0': 40.8},
         'rows': [{'copies': c, 'setting': 's2', 'split': split, 'view': v, 'ours_vs_mc': s}
                  for c, split, v, s in [(1, 'train', 0, 37.0), (1, 'test', 0, 36.2),
                                         (2, 'test', 0, 38.0)]]}
  rows = error_budget.budget_rows(gap, fit, 1.0)
  assert [(row['copies'], row['ours_vs_truth']) for row in rows] == [(1, 36.5), (2, None)]
  assert rows[1]['ours_vs_blur'] > rows[0]['ours_vs_blur']
  assert rows[0]['needed'] == rows[1]['needed']  # The same Monte Carlo render and truth.
  for field, value, message in [('ours_vs_mc_psnr', 36.5, 'not the same Monte Carlo render'),
                                ('views', 2, 'views is 2')]:
    broken = json.loads(json.dumps(gap))
    (broken['rows'][0] if field != 'views' else broken)[field] = value
    with pytest.raises(ValueError, match=message):
      error_budget.budget_rows(broken, fit, 1.0)
  with pytest.raises(ValueError, match='f.json: no mc_vs_mc'):
    error_budget.budget_rows(gap, {**fit, 'mc_vs_mc': {}}, 1.0)
  with pytest.raises(ValueError, match='f.json: no rows or mc_vs_mc of s2/test/0'):
    error_budget.budget_rows(gap, {**fit, 'mc_vs_mc': {'s2/test/1': 40.8}}, 1.0)


def test_fit_and_generalisation_means_each_split_over_its_views(tmp_path):
  rows = [{'copies': c, 'setting': 's2', 'split': split, 'view': v, 'sharp_vs_photo': 40.0,
           'ours_vs_mc': score}
          for c, split, v, score in [(1, 'train', 0, 39.0), (1, 'train', 37, 41.0),
                                     (1, 'test', 0, 37.0), (2, 'train', 0, 40.0),
                                     (2, 'train', 37, 42.0), (2, 'test', 0, 39.0)]]
  summary = {'name': 'fit', 'configs': ['c.gin'], 'bindings': [], 'mc': 256, 'step': 5,
             'copies': [1, 2], 'machine': 'm', 'settings': {'s2': {'blur_px': 4.5}},
             'rows': rows}
  assert fit_and_generalisation.split_means(summary) == {
      (1, 's2', 'train'): 40.0, (1, 's2', 'test'): 37.0, (2, 's2', 'train'): 41.0,
      (2, 's2', 'test'): 39.0}
  fit_and_generalisation.write_table(str(tmp_path / 'fit.md'), summary)
  table = (tmp_path / 'fit.md').read_text()
  assert '| s2 | 4.5 | train | 37 | 40.00 | 41.00 | 42.00 |' in table
  assert '| s2 | | test, mean | | | 37.00 | 39.00 |' in table
  fit_and_generalisation.write_plot(str(tmp_path / 'fit.png'), summary)
  assert (tmp_path / 'fit.png').stat().st_size > 0
  summary['mc_vs_mc'] = {'s2/train/0': 43.0, 's2/train/37': 44.0, 's2/test/0': 45.0}
  fit_and_generalisation.write_table(str(tmp_path / 'noise.md'), summary)
  table = (tmp_path / 'noise.md').read_text()
  assert table.splitlines()[4].endswith('| ours vs MC, 2 copies | MC vs MC, other samples |')
  assert '| s2 | 4.5 | train | 37 | 40.00 | 41.00 | 42.00 | 44.00 |' in table
  assert '| s2 | | test, mean | | | 37.00 | 39.00 | |' in table


def test_gap_to_monte_carlo_takes_saved_steps_in_order_and_names_the_missing(tmp_path, capsys):
  run_dir = str(tmp_path / 'run')
  manager = checkpoints.open_manager(run_dir, 5)
  for step in (10, 5):
    checkpoints.save(manager, step, {'w': np.full(2, step, np.float32)})
  manager.close()
  parser = argparse.ArgumentParser()
  assert gap_to_monte_carlo.chosen_steps(parser, run_dir, '') == [5, 10]
  assert gap_to_monte_carlo.chosen_steps(parser, run_dir, '10,5,10') == [5, 10]
  for text, message in [('5,7', f'--steps: {run_dir} holds no checkpoint [7]; it holds [5, 10]'),
                        ('5,', "--steps: '5,' is not comma-separated steps")]:
    with pytest.raises(SystemExit):
      gap_to_monte_carlo.chosen_steps(parser, run_dir, text)
    assert message in capsys.readouterr().err
  missing = str(tmp_path / 'typo')
  with pytest.raises(SystemExit):
    gap_to_monte_carlo.chosen_steps(parser, missing, '')
  assert 'holds no checkpoint (train first)' in capsys.readouterr().err
  assert not os.path.exists(missing)  # Reading the steps creates no folder.


def test_gap_to_monte_carlo_scores_ours_minus_monte_carlo_per_region(tmp_path):
  from internal import evaluation
  rng = np.random.default_rng(0)
  gt = rng.uniform(0.2, 0.8, (2, 6, 8, 3)).astype(np.float32)
  masks = np.zeros((2, 6, 8), bool)
  masks[:, :, :3] = True
  mc = gt + 0.01
  ours = gt - 0.003
  ours[:, :, :3] += 0.04  # Ours worse than Monte Carlo on the edge pixels, better elsewhere.
  scores = gap_to_monte_carlo.gap_scores(gt, ours, mc, masks)
  assert scores['gap']['edge'] < 0 < scores['gap']['smooth']
  for region, mask in [('all', np.ones_like(masks)), ('edge', masks), ('smooth', ~masks)]:
    assert scores['gap'][region] == pytest.approx(
        evaluation.masked_psnr(ours, gt, mask) - evaluation.masked_psnr(mc, gt, mask))
  assert scores['ours_vs_mc_psnr'] == pytest.approx(
      evaluation.masked_psnr(ours, mc, np.ones_like(masks)))
  with np.errstate(divide='ignore'):  # Identical renders: ours against MC is infinite PSNR.
    assert gap_to_monte_carlo.gap_scores(gt, mc, mc, masks)['gap'] == {
        'all': 0.0, 'edge': 0.0, 'smooth': 0.0}
  rows = [{'step': step, 'setting': name, 'blur_px': 4.5, 'sharp_psnr': 40.0, **scores}
          for step in (10, 20) for name in ('s0', 's2')]
  summary = {'name': 'gap', 'configs': ['c.gin'], 'bindings': [], 'mc': 256, 'views': 2,
             'relative_jump': 0.12, 'mask_step': 20, 'machine': 'here', 'rows': rows}
  gap_to_monte_carlo.write_table(str(tmp_path / 'gap.md'), summary)
  gap_to_monte_carlo.write_plot(str(tmp_path / 'gap.png'), summary)
  table = (tmp_path / 'gap.md').read_text()
  assert f'| 20 | s2 | 4.5 | 40.00 | {scores["all"]["ours"]:.2f} |' in table
  assert f'{scores["gap"]["edge"]:+.2f} | {scores["gap"]["smooth"]:+.2f} |' in table
  assert (tmp_path / 'gap.png').stat().st_size > 0


def test_latest_tables_replaces_only_the_marked_section(tmp_path):
  (tmp_path / 'a.md').write_text('# Title\n\n## dof\n\n| x |\n')
  section = latest_tables.tables_section(str(tmp_path), ('a',))
  assert '### a.md\n\n#### Title\n\n##### dof\n\n| x |' in section
  readme = f'intro\n{latest_tables.BEGIN}\nstale\n{latest_tables.END}\nafter\n'
  assert latest_tables.with_tables(readme, section) == f'intro\n{section}\nafter\n'
  with pytest.raises(errors.FilteredNerfError, match='marker'):
    latest_tables.with_tables('no markers', section)
  with pytest.raises(errors.FilteredNerfError, match='b.md: no such table'):
    latest_tables.tables_section(str(tmp_path), ('b',))


def test_benchmarks_readme_holds_the_latest_tables():
  """benchmarks/README.md's tables section is the committed results (latest_tables.py --check)."""
  readme, latest = latest_tables.readme_and_latest()
  assert latest == readme, 'run python benchmarks/latest_tables.py'


def test_occupied_segment_holds_the_asked_mass_of_the_weights():
  # Brute force: the weight inside [lo, hi], each interval's weight spread uniformly over it.
  rng = np.random.default_rng(0)
  sdist = np.sort(rng.uniform(size=(50, 9)), axis=-1)
  sdist[:, 0], sdist[:, -1] = 0.0, 1.0
  weights = rng.exponential(size=(50, 8)) * (rng.uniform(size=(50, 8)) < 0.6)
  weights[:, 3] += 0.1  # No empty ray.
  lo, hi = empty_space.occupied_segment(sdist, weights, 0.9)
  grid = np.linspace(0, 1, 200001)
  for r in range(50):
    density = weights[r] / np.diff(sdist[r])
    per_point = density[np.clip(np.searchsorted(sdist[r], grid, side='right') - 1, 0, 7)]
    inside = (grid >= lo[r]) & (grid <= hi[r])
    mass = per_point[inside].sum() / per_point.sum()
    assert mass == pytest.approx(0.9, abs=2e-3)
  # Runs of empty intervals on both sides are skipped: the whole mass is in [0.4, 0.5].
  lo, hi = empty_space.occupied_segment(np.array([[0.0, 0.1, 0.2, 0.4, 0.5, 0.7, 0.8, 1.0]]),
                                        np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]), 1.0)
  assert lo == pytest.approx([0.4]) and hi == pytest.approx([0.5])
  # One interval holds all the weight: the central half of it.
  lo, hi = empty_space.occupied_segment(np.array([[0.0, 0.25, 0.5, 1.0]]),
                                        np.array([[0.0, 2.0, 0.0]]), 0.5)
  assert lo == pytest.approx([0.3125]) and hi == pytest.approx([0.4375])


def test_sample_statistics_measures_concentration_against_uniform():
  # Two rays hit a surface whose weight fills [0.5, 0.6]; the NeRF level puts 2 of its 4
  # intervals there (5x the density of uniform sampling); a uniform level of 10 intervals has
  # 1 midpoint there: 1x.
  nerf_sdist = np.array([[0.0, 0.5, 0.55, 0.6, 1.0]] * 2 + [[0.0, 0.25, 0.5, 0.75, 1.0]])
  nerf_weights = np.array([[0.0, 0.5, 0.5, 0.0]] * 2 + [[0.0, 0.0, 0.0, 0.0]])
  uniform = np.linspace(0, 1, 11)[None].repeat(3, axis=0)
  levels = [{'sdist': uniform, 'weights': np.full((3, 10), 0.1)},
            {'sdist': nerf_sdist, 'weights': nerf_weights, 'acc': np.array([1.0, 1.0, 0.0])}]
  stats = empty_space.sample_statistics(levels, mass=1.0)
  assert stats['hit_rays'] == 2 and stats['rays'] == 3
  assert stats['segment_length_median'] == pytest.approx(0.1)
  nerf, prop = stats['levels'][1], stats['levels'][0]
  assert nerf['share_inside'] == pytest.approx(0.5)
  assert nerf['concentration_median'] == pytest.approx(5.0)
  assert nerf['uniform_equivalent_median'] == pytest.approx(20.0)
  assert prop['share_inside'] == pytest.approx(0.1)
  assert prop['concentration_median'] == pytest.approx(1.0)


def test_sample_statistics_takes_the_median_over_rays():
  # Three hit rays whose NeRF samples are 1x, 2x and 5x denser than uniform at the surface:
  # the median is 2x, not the mean (8/3).
  sdist = np.array([[0.0, 0.25, 0.5, 0.75, 1.0],      # segment [0.25, 0.5], 1 of 4 inside
                    [0.0, 0.25, 0.375, 0.5, 1.0],     # segment [0.25, 0.5]: 2 of 4
                    [0.0, 0.4, 0.45, 0.5, 1.0]])      # segment [0.4, 0.5]: 2 of 4
  weights = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.5, 0.5, 0.0], [0.0, 0.5, 0.5, 0.0]])
  levels = [{'sdist': sdist, 'weights': weights, 'acc': np.ones(3)}]
  nerf = empty_space.sample_statistics(levels, mass=1.0)['levels'][0]
  assert nerf['concentration_median'] == pytest.approx(2.0)


def test_step_costs_count_both_programs_of_the_train_step(blender_scene):
  """cost_of_features.step_costs over train_utils.TrainStep's two programs: the lens config
  without its filter traces the plain step (same digest and costs); with it, the step differs
  and its kernel draws (the draw program) are counted on top of the update."""
  from internal import datasets
  from internal import train_utils

  def build(configs_files, bindings=()):
    config = configs.load_config(configs_files, [f"Config.data_dir = '{blender_scene}'",
                                                 *bindings])
    split = datasets.load_split(config.data_dir, 'train', near=2.0, far=6.0)
    model = train_utils.construct_model(config, split)
    mesh = train_utils.make_mesh()
    state = train_utils.create_train_state(model, config, mesh)
    batch = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)(0)
    return train_utils.TrainStep(model, config, mesh), state, batch

  lens_files = ['configs/debug.gin', 'configs/filters/lens.gin']
  plain = cost_of_features.step_costs(*build(['configs/debug.gin'],
                                             ["Config.data_loss = 'filtered_mle'"]))
  not_enabled = cost_of_features.step_costs(*build(lens_files, ['Model.filters = ()']))
  step, state, batch = build(lens_files)
  lens = cost_of_features.step_costs(step, state, batch)
  update = cost_of_features.costs_of(step.update, state, batch,
                                     step.draw(state.step, batch.rays))
  assert not_enabled == plain
  assert lens['graph'] != plain['graph'] and lens['flops'] > plain['flops']
  assert lens['flops'] > update['flops']
