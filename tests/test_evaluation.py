"""Region masks and regional PSNR of internal/evaluation.py (used by benchmarks/edge_error.py),
and what time_and_score hands back: the renders it scored (for figures), per-view PSNRs, and a
render time measured after compilation over repeated renders."""

import numpy as np
import pytest

from internal import evaluation
from internal import image


def test_depth_edge_mask_marks_exactly_the_footprints_that_span_a_step():
  depth = np.full((8, 64), 3.0)
  depth[:, 32:] = 5.0
  mask = evaluation.depth_edge_mask(depth, np.ones_like(depth), radius_px=2,
                                    relative_jump=0.12, background_depth=20.0)
  # A pixel's footprint reaches 2 columns either side: columns 30..33 see both depths.
  np.testing.assert_array_equal(np.flatnonzero(mask[4]), [30, 31, 32, 33])
  assert mask.all(axis=0)[30:34].all()


def test_depth_edge_mask_ignores_slopes_and_sees_background_as_far():
  depth = np.tile(np.linspace(3.0, 4.0, 64), (16, 1))  # A floor receding: 1.6% per pixel.
  acc = np.ones_like(depth)
  assert not evaluation.depth_edge_mask(depth, acc, 3, 0.12, 20.0).any()
  acc[:, 40:] = 0.0  # Background to the right: its rendered depth is meaningless.
  depth[:, 40:] = np.random.default_rng(0).uniform(0.0, 10.0, (16, 24))
  mask = evaluation.depth_edge_mask(depth, acc, 3, 0.12, 20.0)
  np.testing.assert_array_equal(np.flatnonzero(mask[8]), np.arange(37, 43))


def test_masked_psnr_matches_the_image_psnr_and_a_brute_force_subset():
  rng = np.random.default_rng(0)
  reference = rng.uniform(0, 1, (2, 16, 16, 3))
  rendered = np.clip(reference + rng.normal(0, 0.05, reference.shape), 0, 1)
  everything = np.ones((2, 16, 16), bool)
  whole = image.psnr(image.quantize_srgb(rendered), image.quantize_srgb(reference))
  assert evaluation.masked_psnr(rendered, reference, everything) == pytest.approx(whole)
  mask = rng.uniform(size=(2, 16, 16)) < 0.3
  a = image.quantize_srgb(rendered)[mask] / 255.0
  b = image.quantize_srgb(reference)[mask] / 255.0
  expected = -10 * np.log10(np.mean((a - b) ** 2))
  assert evaluation.masked_psnr(rendered, reference, mask) == pytest.approx(expected)
  assert np.isnan(evaluation.masked_psnr(rendered, reference, np.zeros_like(mask)))


def _random_view(rng: np.random.Generator):
  from internal import camera_utils
  leaf = lambda d: rng.uniform(size=(4, 5, d)).astype(np.float32)
  return camera_utils.Rays(origins=leaf(3), directions=leaf(3), viewdirs=leaf(3),
                           radii=leaf(1), near=leaf(1), far=leaf(1))


def test_time_and_score_hands_back_exactly_the_images_it_scored():
  rng = np.random.default_rng(0)
  views = [_random_view(rng) for _ in range(3)]
  references = [rng.uniform(size=(4, 5, 3)) for _ in range(3)]
  render_fn = lambda rays: {'rgb': rays.origins * 0.5}
  renders = []
  scores = evaluation.time_and_score(render_fn, views, references, chunk_size=7, renders=renders)
  assert len(renders) == 3
  for rgb, rays in zip(renders, views):
    np.testing.assert_allclose(rgb, np.asarray(rays.origins) * 0.5)
  per_view = [evaluation.image_metrics(r, g)['psnr'] for r, g in zip(renders, references)]
  np.testing.assert_allclose(scores['psnr_per_view'], per_view)
  np.testing.assert_allclose(scores['psnr'], np.mean(per_view))


class _FakeClock:
  """Stands in for `time` in internal/evaluation.py: perf_counter reads a counter that only
  the fake renderer advances, so the timings are exact and the test does not depend on load."""

  def __init__(self):
    self.now = 0.0

  def perf_counter(self) -> float:
    return self.now


def _fake_render_fn(clock: _FakeClock, first_seconds: float, later_seconds: float):
  """A chunk renderer whose first call stands for compilation; counts its calls."""
  calls = []
  def render_fn(rays):
    clock.now += first_seconds if not calls else later_seconds
    calls.append(1)
    return {'rgb': rays.origins}
  return render_fn, calls


def _timed_setup(monkeypatch, seed: int, num_views: int):
  """Random views [4, 5] and references, and a fake clock standing in for evaluation's time."""
  rng = np.random.default_rng(seed)
  views = [_random_view(rng) for _ in range(num_views)]
  references = [rng.uniform(size=(4, 5, 3)) for _ in range(num_views)]
  clock = _FakeClock()
  monkeypatch.setattr(evaluation, 'time', clock)
  return views, references, clock


def test_time_and_score_times_repeats_after_compilation(monkeypatch):
  views, references, clock = _timed_setup(monkeypatch, seed=1, num_views=2)
  render_fn, calls = _fake_render_fn(clock, 5.0, 0.1)
  scores = evaluation.time_and_score(render_fn, views, references, chunk_size=20)
  # The second view and two repeats of it are timed; the first view's compilation is not.
  assert scores['timed_renders'] == evaluation.MIN_TIMINGS == 3 and len(calls) == 4
  assert scores['seconds_per_image'] == pytest.approx(0.1)
  # A slow renderer stops repeating once its timings add up to MIN_TIMING_SECONDS (2 s).
  render_fn, calls = _fake_render_fn(clock, 5.0, 1.5)
  scores = evaluation.time_and_score(render_fn, views, references, chunk_size=20)
  assert scores['timed_renders'] == 2 and len(calls) == 3
  assert scores['seconds_per_image'] == pytest.approx(1.5)
  # One view alone: its compilation is never the timing.
  render_fn, calls = _fake_render_fn(clock, 5.0, 0.1)
  scores = evaluation.time_and_score(render_fn, views[:1], references[:1], chunk_size=20)
  assert scores['timed_renders'] == 3 and len(calls) == 4
  assert scores['seconds_per_image'] == pytest.approx(0.1)


def test_time_and_score_reads_each_render_against_the_yardstick_around_it(monkeypatch):
  views, references, clock = _timed_setup(monkeypatch, seed=3, num_views=3)
  # A render costs 3 yardsticks; the machine runs at half speed from the fourth job on.
  order = []
  slowdown = lambda: 1.0 if len(order) < 4 else 2.0
  def render_fn(rays):
    clock.now += 5.0 if not order else 0.3 * slowdown()
    order.append('render')
    return {'rgb': rays.origins}
  def yardstick():
    seconds = 0.1 * slowdown()
    order.append('yardstick')
    return seconds
  scores = evaluation.time_and_score(render_fn, views, references, chunk_size=20,
                                     yardstick=yardstick)
  # Every render (the compiling one and the repeat of the last view included) is followed by
  # the yardstick.
  assert order == ['render', 'yardstick'] * 4
  # Timings 0.3, 0.6, 0.6 s; yardsticks 0.1, 0.1, 0.2, 0.2 s. Read against the yardsticks
  # around them: 3, 4 (the change of speed fell within) and 3, median 3, the renders' true
  # cost; the raw seconds read 0.6 s, the speed of the slow spell.
  assert scores['timed_renders'] == 3
  assert scores['seconds_per_image'] == pytest.approx(0.6)
  assert scores['yardstick_ratio'] == pytest.approx(3.0)
  assert scores['yardstick_seconds'] == pytest.approx(0.15)
  # Without a yardstick nothing else runs and no ratio is claimed.
  order.clear()
  assert 'yardstick_ratio' not in evaluation.time_and_score(render_fn, views, references, 20)
  assert 'yardstick' not in order


def test_interleaved_time_ratio_alternates_after_compiling_each(monkeypatch):
  rng = np.random.default_rng(2)
  view = _random_view(rng)
  clock = _FakeClock()
  monkeypatch.setattr(evaluation, 'time', clock)
  fast, fast_calls = _fake_render_fn(clock, 5.0, 0.1)
  slow, slow_calls = _fake_render_fn(clock, 9.0, 0.3)
  result = evaluation.interleaved_time_ratio(slow, view, fast, view, chunk_size=20, rounds=4)
  # One compiling call each (not timed into the ratio), then 4 timed rounds of both.
  assert len(fast_calls) == len(slow_calls) == 5
  assert result['ratio'] == pytest.approx(3.0)
  assert result['seconds_a'] == pytest.approx(0.3) and result['seconds_b'] == pytest.approx(0.1)
  assert result['rounds'] == 4


def test_alternating_ratio_is_the_median_of_per_round_ratios_in_turn():
  order = []
  a = iter([2.0, 9.0, 4.0])
  b = iter([1.0, 3.0, 1.0])
  timing = evaluation.alternating_ratio(lambda: order.append('a') or next(a),
                                        lambda: order.append('b') or next(b), rounds=3)
  assert order == ['a', 'b'] * 3
  assert timing['ratio_per_round'] == [2.0, 3.0, 4.0] and timing['ratio'] == 3.0
  assert timing['seconds_a'] == 4.0 and timing['seconds_b'] == 1.0 and timing['rounds'] == 3
