"""Training end to end on tiny scenes: the loss falls, checkpoints round-trip, resuming after an
interruption (an exception or SIGKILL at random points) continues the same run, a damaged
checkpoint is reported in one line, a run is resumed only under its own config, the same seed
repeats a run exactly, and data parallelism matches one device."""

import json
import os
import random
import shutil
import signal
import socket
import subprocess
import sys
import time
from typing import NamedTuple

import cv2
import gin
import jax
import numpy as np
import pytest

import train
from internal import camera_utils
from internal import checkpoints
from internal import cli
from internal import configs
from internal import datasets
from internal import train_utils
from internal.errors import FilteredNerfError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _args(scene_dir, run_dir, *bindings):
  return ['--gin_configs=configs/debug.gin',
          f"--gin_bindings=Config.data_dir = '{scene_dir}'",
          f"--gin_bindings=Config.checkpoint_dir = '{run_dir}'",
          *[f'--gin_bindings={b}' for b in bindings]]


def _metrics(run_dir):
  with open(os.path.join(run_dir, 'metrics.jsonl')) as f:
    return [json.loads(line) for line in f]


def _final_params(scene_dir, run_dir):
  config = configs.load_config(['configs/debug.gin'], [
      f"Config.data_dir = '{scene_dir}'", f"Config.checkpoint_dir = '{run_dir}'"])
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, datasets.load_split(scene_dir, 'train'))
  like = train_utils.create_train_state(model, config, mesh)
  return checkpoints.restore(checkpoints.open_manager(run_dir, 3), like)


BUNDLED_SCENE = os.path.join(REPO, 'data', 'stilllife')


def test_short_training_lowers_the_loss(tmp_path):
  run_dir = str(tmp_path / 'run')
  train.main(_args(BUNDLED_SCENE, run_dir, 'Config.max_steps = 100', 'Config.print_every = 20'))
  records = _metrics(run_dir)
  assert [r['step'] for r in records] == list(range(20, 101, 20))
  first, last = records[0], records[-1]
  assert last['data_loss'] < 0.7 * first['data_loss'], [r['data_loss'] for r in records]
  assert last['skipped_steps'] == 0


def test_checkpoint_round_trip_is_bit_exact(blender_scene, tmp_path):
  config = configs.load_config(['configs/debug.gin'], [])
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, datasets.load_split(blender_scene, 'train'))
  state = train_utils.create_train_state(model, config, mesh)
  state = state.replace(step=state.step + 7)
  manager = checkpoints.open_manager(str(tmp_path / 'ckpt'), 2)
  checkpoints.save(manager, 7, state)
  fresh = train_utils.create_train_state(model, config.__class__(seed=99), mesh)
  restored = checkpoints.restore(checkpoints.open_manager(str(tmp_path / 'ckpt'), 2), fresh)
  for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(restored)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert int(restored.step) == 7


@pytest.mark.slow
def test_resuming_after_an_interruption_continues_the_same_run(blender_scene, tmp_path,
                                                               monkeypatch):
  straight = str(tmp_path / 'straight')
  train.main(_args(blender_scene, straight))

  interrupted = str(tmp_path / 'interrupted')
  real_save = checkpoints.save
  def save_then_die(manager, step, state):
    real_save(manager, step, state)
    raise KeyboardInterrupt  # As if killed right after the step-20 checkpoint.
  monkeypatch.setattr(checkpoints, 'save', save_then_die)
  with pytest.raises(KeyboardInterrupt):
    train.main(_args(blender_scene, interrupted))
  monkeypatch.setattr(checkpoints, 'save', real_save)
  assert [r['step'] for r in _metrics(interrupted)] == [10, 20]
  train.main(_args(blender_scene, interrupted))

  steps = [r['step'] for r in _metrics(interrupted)]
  assert steps == [10, 20, 30, 40]
  a, b = _final_params(blender_scene, straight), _final_params(blender_scene, interrupted)
  assert int(a.step) == int(b.step) == 40
  for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
  losses_a = [r['loss'] for r in _metrics(straight)]
  losses_b = [r['loss'] for r in _metrics(interrupted)]
  assert losses_a == losses_b


_TIMING_FIELDS = ('steps_per_second', 'rays_per_second', 'train_seconds', 'time')


@pytest.mark.slow
def test_the_same_seed_repeats_the_loss_curve_exactly(blender_scene, tmp_path):
  runs = []
  for name in ('first', 'second'):
    run_dir = str(tmp_path / name)
    train.main(_args(blender_scene, run_dir, 'Config.max_steps = 30', 'Config.print_every = 1',
                     'Config.seed = 3'))
    runs.append(([{k: v for k, v in r.items() if k not in _TIMING_FIELDS}
                  for r in _metrics(run_dir)], _final_params(blender_scene, run_dir)))
  (curve_a, state_a), (curve_b, state_b) = runs
  assert [r['step'] for r in curve_a] == list(range(1, 31))
  assert len({r['loss'] for r in curve_a}) > 1  # A curve, not a constant.
  assert curve_a == curve_b  # Every step's loss, PSNR and loss terms, bit for bit.
  for x, y in zip(jax.tree_util.tree_leaves(state_a), jax.tree_util.tree_leaves(state_b)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


_DATA_PARALLEL_SCRIPT = r'''
import sys, jax, numpy as np
from jax.sharding import PartitionSpec
from internal import configs, datasets, train_utils
assert jax.device_count() == 2, jax.devices()
config = configs.load_config(['configs/debug.gin'], [f"Config.data_dir = '{sys.argv[1]}'"])
split = datasets.load_split(config.data_dir, 'train', near=2.0, far=6.0)
model = train_utils.construct_model(config, split)
final = []
for devices in (jax.devices()[:1], jax.devices()):
  mesh = train_utils.make_mesh(devices)
  state = train_utils.create_train_state(model, config, mesh)
  batcher = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)
  step = train_utils.TrainStep(model, config, mesh)
  batch = batcher(0)
  assert batch.rgb.sharding.spec == PartitionSpec('data')
  assert len(batch.rgb.sharding.device_set) == len(devices)
  for i in range(10):
    state, stats = step(state, batcher(i))
  assert len(state.params['NerfMLP']['Dense_0']['kernel'].sharding.device_set) == len(devices)
  final.append(jax.device_get(state.params))
for a, b in zip(jax.tree_util.tree_leaves(final[0]), jax.tree_util.tree_leaves(final[1])):
  np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-5)
print('OK')
'''


@pytest.mark.slow
def test_data_parallel_over_two_devices_matches_one(blender_scene):
  env = dict(os.environ, XLA_FLAGS='--xla_force_host_platform_device_count=2',
             PYTHONPATH=REPO)
  result = subprocess.run([sys.executable, '-c', _DATA_PARALLEL_SCRIPT, blender_scene],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
  assert result.returncode == 0, result.stderr[-3000:]
  assert 'OK' in result.stdout


def _free_port() -> int:
  with socket.socket() as sock:
    sock.bind(('127.0.0.1', 0))
    return sock.getsockname()[1]


def _joined_processes(scene_dir, run_dirs, *bindings):
  """train.py in len(run_dirs) processes of one device each, joined by --distributed on a free
  local port (process i trains into run_dirs[i]); the running Popen objects."""
  port = _free_port()
  env = dict(os.environ, XLA_FLAGS='--xla_force_host_platform_device_count=1')
  return [subprocess.Popen(
      [sys.executable, os.path.join(REPO, 'train.py'), *_args(scene_dir, run_dir, *bindings),
       '--distributed', '--coordinator_address', f'127.0.0.1:{port}', '--num_processes',
       str(len(run_dirs)), '--process_id', str(i)], cwd=REPO, env=env, stdout=subprocess.PIPE,
      stderr=subprocess.PIPE, text=True) for i, run_dir in enumerate(run_dirs)]


def _finish(processes, timeout=600):
  """(return code, stderr) of each process; every one is killed if any does not end in time."""
  try:
    errs = [p.communicate(timeout=timeout)[1] for p in processes]
    return [(p.returncode, err) for p, err in zip(processes, errs)]
  finally:
    for p in processes:
      if p.poll() is None:
        p.kill()


@pytest.mark.slow
def test_two_processes_joined_by_jax_distributed_train_as_one_with_two_devices(
    blender_scene, tmp_path):
  """train.py --distributed: two processes of one device each (JAX's runtime, gloo on CPU)
  train the run one process with two devices trains, to float tolerance, test-set evaluation
  included; process 0 alone writes metrics.jsonl (each line once). Processes that see
  different newest checkpoints (folders not shared) stop, all of them, naming the folder."""
  joined, single = str(tmp_path / 'joined'), str(tmp_path / 'single')
  eval_binding = 'Config.eval_every = 40'
  processes = _joined_processes(blender_scene, [joined, joined], eval_binding)
  two_devices = subprocess.run(
      [sys.executable, os.path.join(REPO, 'train.py'),
       *_args(blender_scene, single, eval_binding)], cwd=REPO,
      env=dict(os.environ, XLA_FLAGS='--xla_force_host_platform_device_count=2'),
      capture_output=True, text=True, timeout=600)
  finished = _finish(processes)
  assert two_devices.returncode == 0, two_devices.stderr[-3000:]
  for code, err in finished:
    assert code == 0, err[-3000:]
  metrics = [_metrics(run) for run in (joined, single)]
  assert [m['step'] for m in metrics[0]] == [10, 20, 30, 40, 40]
  assert metrics[0][-1]['test_psnr'] == pytest.approx(metrics[1][-1]['test_psnr'], abs=0.01)
  final = [_final_params(blender_scene, run) for run in (joined, single)]
  assert int(final[0].step) == int(final[1].step) == 40
  for a, b in zip(jax.tree_util.tree_leaves(final[0].params),
                  jax.tree_util.tree_leaves(final[1].params)):
    np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-5)

  empty = str(tmp_path / 'empty')
  finished = _finish(_joined_processes(blender_scene, [joined, empty]), timeout=300)
  for code, err in finished:
    assert code == 2, err[-3000:]
    assert err.startswith('error: Config.checkpoint_dir: ') and (
        'the processes see different newest checkpoints (process 0: 40, process 1: none); it '
        'must be one folder shared by every process') in err, err[-3000:]


def test_process_flags_are_checked_before_jax_starts():
  """--distributed's flags: incomplete or bad sets are errors naming the flags given."""
  cases = {(False, None, None, 1): '--process_id: needs --distributed',
           (True, 'h:1', 2, None): '--coordinator_address, --num_processes: needs --process_id too',
           (True, 'h:1', 0, 0): '--num_processes: must be at least 1, got 0',
           (True, 'h:1', 2, 2): '--process_id: must be in [0, 2), got 2'}
  for args, message in cases.items():
    with pytest.raises(FilteredNerfError) as info:
      train.join_processes(*args)
    assert str(info.value).startswith(message), (args, str(info.value))
  train.join_processes(False, None, None, None)  # A single process: nothing to join.
  env = {k: v for k, v in os.environ.items() if not k.startswith(('SLURM', 'OMPI', 'TPU'))}
  process = subprocess.run([sys.executable, os.path.join(REPO, 'train.py'), '--distributed'],
                           cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
  assert process.returncode == 2 and process.stderr.startswith(
      'error: --distributed: no Slurm, Open MPI or Cloud TPU cluster found'), process.stderr
  assert process.stderr.rstrip().endswith(
      'give --coordinator_address, --num_processes, --process_id'), process.stderr


def test_a_non_finite_step_is_skipped_and_counted(blender_scene):
  config = configs.load_config(['configs/debug.gin'], [f"Config.data_dir = '{blender_scene}'"])
  split = datasets.load_split(config.data_dir, 'train')
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, split)
  state = train_utils.create_train_state(model, config, mesh)
  before = jax.device_get(state.params)
  step = train_utils.TrainStep(model, config, mesh)
  batch = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)(0)
  poisoned = batch.replace(rgb=batch.rgb.at[0, 0].set(np.nan))
  state, stats = step(state, poisoned)
  assert not bool(stats['finite'])
  assert int(state.skipped_steps) == 1 and int(state.step) == 1
  for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(state.params)):
    np.testing.assert_array_equal(a, np.asarray(b))
  state, stats = step(state, batch)
  assert bool(stats['finite']) and int(state.skipped_steps) == 1


def test_ray_batcher_draws_views_by_their_weights_and_pixels_with_their_colours(blender_scene):
  split = datasets.load_split(blender_scene, 'train')
  mesh = train_utils.make_mesh()
  centres = split.camtoworlds[:, :3, 3]
  weights = np.array([0.6, 0.2, 0.1, 0.05, 0.05])
  batcher = train_utils.RayBatcher(split, 4096, 7, mesh, weights)
  counts = np.zeros(len(weights))
  for step in range(5):
    batch = jax.device_get(batcher(step))
    # Each ray's view, from its origin; its colour is that view's pixel along the ray.
    views = np.argmin(np.linalg.norm(batch.rays.origins[:, None] - centres[None], axis=-1), 1)
    counts += np.bincount(views, minlength=len(weights))
    for view in range(len(weights)):
      ours = views == view
      x, y = np.floor(camera_utils.project_points(
          batch.rays.origins[ours] + batch.rays.directions[ours], split.camtoworlds[view],
          *split.intrinsics[view])).astype(int).T
      np.testing.assert_array_equal(batch.rgb[ours], split.images[view, y, x])
  np.testing.assert_allclose(counts / counts.sum(), weights, atol=0.01)
  again = jax.device_get(train_utils.RayBatcher(split, 4096, 7, mesh, weights)(3))
  np.testing.assert_array_equal(again.rgb, jax.device_get(batcher(3)).rgb)
  # Without weights: every pixel of every view equally likely, the draw of earlier versions.
  uniform = jax.device_get(train_utils.RayBatcher(split, 64, 7, mesh)(3))
  index = np.random.default_rng([7, 3]).integers(0, split.images[..., 0].size, 64)
  np.testing.assert_array_equal(uniform.rgb, split.images.reshape(-1, 3)[index])
  with pytest.raises(ValueError, match='one per view'):
    train_utils.RayBatcher(split, 64, 7, mesh, weights[:3])


@pytest.mark.slow
def test_eval_and_render_commands_write_their_outputs(blender_scene, tmp_path):
  import eval as eval_command
  import render as render_command
  run_dir = tmp_path / 'run'
  args = _args(blender_scene, str(run_dir), 'Config.max_steps = 10')
  train.main(args)
  eval_command.main(args)
  result = json.loads((run_dir / 'eval_test.json').read_text())
  assert len(result['views']) == 3 and np.isfinite(result['mean']['psnr'])
  render_command.main(args + ['--split', 'test', '--out', str(tmp_path / 'test')])
  assert sorted(os.listdir(tmp_path / 'test')) == ['000.png', '001.png', '002.png', 'timing.json']
  render_command.main(
      args + ['--path', 'orbit', '--n_frames', '4', '--out', str(tmp_path / 'orbit')])
  files = sorted(os.listdir(tmp_path / 'orbit'))
  assert files == ['000.png', '001.png', '002.png', '003.png', 'timing.json', 'video.mp4']
  timing = json.loads((tmp_path / 'orbit' / 'timing.json').read_text())
  assert timing['seconds_per_image'] > 0 and timing['rays_per_second'] > 0


def _train_and_render_in_parts(blender_scene, tmp_path, filter_name: str, blur: list[str],
                               parts_flag: str, num_parts: int):
  """Trains 10 steps with one filter, renders the test views blurred in one evaluation (into
  tmp_path/one) and in `num_parts` parts (tmp_path/parts), and checks the parts' timing.json and
  that they differ from the one evaluation. Returns the command's args and the first view of
  the one-evaluation render."""
  import render as render_command
  args = _args(blender_scene, str(tmp_path / 'run'), 'Config.max_steps = 10',
               f'Model.filters = (@{filter_name}(),)')
  train.main(args)
  render_command.main(args + blur + ['--out', str(tmp_path / 'one')])
  render_command.main(args + blur + [parts_flag, str(num_parts), '--out', str(tmp_path / 'parts')])
  timing = json.loads((tmp_path / 'parts' / 'timing.json').read_text())
  assert timing[parts_flag[2:]] == num_parts and timing['evaluations_per_pixel'] == num_parts
  one, parts = (cv2.imread(str(tmp_path / d / '000.png')) for d in ('one', 'parts'))
  assert one.shape == parts.shape and np.any(one != parts)
  return args, one


@pytest.mark.slow
def test_render_splits_a_motion_exposure_into_parts(blender_scene, tmp_path):
  import render as render_command
  motion = ['--split', 'test', '--motion', '0.02,0,0.03,0.2,0.1,0']
  args, one = _train_and_render_in_parts(blender_scene, tmp_path, 'MotionFilter', motion,
                                         '--exposure_parts', 3)
  # A motion sweep: the same twist scaled from 0 (a sharp frame) to 1 (the one-evaluation
  # render above); the frames' distance from the sharp one grows with the exposure.
  render_command.main(args + ['--split', 'test', '--out', str(tmp_path / 'sharp')])
  render_command.main(args + motion + ['--sweep', 'motion', '--n_frames', '3',
                                       '--out', str(tmp_path / 'sweep')])
  assert sorted(os.listdir(tmp_path / 'sweep')) == [
      '000.png', '001.png', '002.png', 'contact_sheet.png', 'timing.json', 'video.mp4']
  sharp = cv2.imread(str(tmp_path / 'sharp' / '000.png')).astype(np.float32)
  sweep = [cv2.imread(str(tmp_path / 'sweep' / f'{i:03d}.png')).astype(np.float32)
           for i in range(3)]
  np.testing.assert_allclose(sweep[0], sharp, atol=1)
  np.testing.assert_allclose(sweep[2], one, atol=1)
  distances = [np.abs(frame - sharp).mean() for frame in sweep]
  assert distances[0] < distances[1] < distances[2], distances
  frames = json.loads((tmp_path / 'sweep' / 'timing.json').read_text())['frames']
  np.testing.assert_allclose([f['motion'] for f in frames],
                             np.outer([0, 0.5, 1], [0.02, 0, 0.03, 0.2, 0.1, 0]), rtol=1e-6)


@pytest.mark.slow
def test_render_splits_a_gaussian_aperture_into_parts(blender_scene, tmp_path):
  _train_and_render_in_parts(blender_scene, tmp_path, 'LensFilter',
                             ['--split', 'test', '--focus', '3.0', '--aperture', '0.3'],
                             '--aperture_parts', 4)


def _complete_steps(run_dir) -> list[int]:
  """The finished checkpoints' steps (orbax renames a step's temporary folder when it is done)."""
  if not os.path.isdir(run_dir):
    return []
  return sorted(int(n) for n in os.listdir(run_dir)
                if n.isdigit() and os.path.isdir(os.path.join(run_dir, n)))


def _train_env(cache_dir) -> dict:
  """train.py's environment with a persistent compilation cache, so that relaunches skip the
  compilation (about 8 of a launch's 14 s here); it does not change what runs."""
  return dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(cache_dir),
              JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS='0',
              JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES='0')


_FAULT_BINDINGS = ('Config.max_steps = 200', 'Config.checkpoint_every = 10')


@pytest.mark.slow
def test_training_killed_at_random_points_resumes_to_the_same_run(blender_scene, tmp_path):
  """SIGKILL train.py three times, each at a random moment after a new checkpoint appears (mid
  step, mid metrics line or mid save: saving takes most of the time here), resume each time."""
  run_dir = str(tmp_path / 'run')
  args = _args(blender_scene, run_dir, *_FAULT_BINDINGS)
  command = [sys.executable, os.path.join(REPO, 'train.py'), *args]
  env = _train_env(tmp_path / 'jax_cache')
  rng = random.Random(6)
  kills = []
  for _ in range(3):
    resumed_from = max(_complete_steps(run_dir), default=0)
    with open(tmp_path / 'stderr.txt', 'w') as stderr:
      process = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                 stderr=stderr)
    try:
      deadline = time.monotonic() + 300
      while max(_complete_steps(run_dir), default=0) <= resumed_from:
        assert process.poll() is None, (tmp_path / 'stderr.txt').read_text()[-3000:]
        assert time.monotonic() < deadline, 'no new checkpoint in 300 s'
        time.sleep(0.005)
      time.sleep(rng.uniform(0, 0.3))
    finally:  # Also when an assertion fails: leave no train.py behind.
      process.send_signal(signal.SIGKILL)
    assert process.wait() == -signal.SIGKILL, 'train.py finished before it was killed'
    kills.append({'last_checkpoint': max(_complete_steps(run_dir)),
                  'partial': sorted(n for n in os.listdir(run_dir) if 'tmp' in n)})
  print(f'kills: {kills}')
  assert max(_complete_steps(run_dir)) < 200  # Work was left for the last run.

  final = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                         timeout=300)
  assert final.returncode == 0, final.stderr[-3000:]
  assert max(_complete_steps(run_dir)) == 200
  leftovers = [n for n in os.listdir(run_dir) if not (n.isdigit() or n in (
      'metrics.jsonl', 'config.gin'))]
  assert not leftovers, f'half-written checkpoint folders left: {leftovers}'
  killed_records = _metrics(run_dir)
  assert [r['step'] for r in killed_records] == list(range(10, 201, 10))

  # The same run as one without kills: same loss curve, same final parameters.
  straight_dir = str(tmp_path / 'straight')
  train.main(_args(blender_scene, straight_dir, *_FAULT_BINDINGS))
  assert [r['loss'] for r in killed_records] == [r['loss'] for r in _metrics(straight_dir)]
  killed, straight = _final_params(blender_scene, run_dir), _final_params(blender_scene,
                                                                          straight_dir)
  assert int(killed.step) == int(straight.step) == 200
  for x, y in zip(jax.tree_util.tree_leaves(killed), jax.tree_util.tree_leaves(straight)):
    np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _data_file(step_dir: str) -> str:
  """The largest file of the arrays' data (orbax's OCDBT layout)."""
  folder = os.path.join(step_dir, 'default', 'ocdbt.process_0', 'd')
  return max((os.path.join(folder, name) for name in os.listdir(folder)), key=os.path.getsize)


def _truncate_to_half(path: str) -> None:
  os.truncate(path, os.path.getsize(path) // 2)


def _flip_a_byte(path: str) -> None:
  with open(path, 'r+b') as f:
    f.seek(os.path.getsize(path) // 2)
    byte = f.read(1)
    f.seek(-1, os.SEEK_CUR)
    f.write(bytes([byte[0] ^ 0xFF]))


def _empty_folder(folder: str) -> None:
  for name in os.listdir(folder):
    path = os.path.join(folder, name)
    shutil.rmtree(path) if os.path.isdir(path) else os.remove(path)


# Ways a step folder gets damaged (a disk filling up, a copy cut short, a stray rm, bit rot),
# applied to the newest checkpoint; file names are orbax's (OCDBT layout). An emptied folder has
# no file list left, so it tests orbax's own error.
CHECKPOINT_CORRUPTIONS = {
    'truncated data file': lambda step_dir: _truncate_to_half(_data_file(step_dir)),
    'deleted data file': lambda step_dir: os.remove(_data_file(step_dir)),
    'changed byte in data file': lambda step_dir: _flip_a_byte(_data_file(step_dir)),
    'deleted tree metadata': lambda step_dir: os.remove(
        os.path.join(step_dir, 'default', '_METADATA')),
    'deleted manifest': lambda step_dir: os.remove(
        os.path.join(step_dir, 'default', 'manifest.ocdbt')),
    'emptied folder': _empty_folder,
}


def _corrupted_copy(run_dir: str, copy_dir: str, corruption: str) -> str:
  """A copy of the run whose newest checkpoint is damaged; returns that step's folder."""
  shutil.copytree(run_dir, copy_dir)
  step_dir = os.path.join(copy_dir, str(max(_complete_steps(copy_dir))))
  CHECKPOINT_CORRUPTIONS[corruption](step_dir)
  return step_dir


def _snapshot(folder: str) -> dict[str, int]:
  """Every file under `folder` with its size."""
  return {os.path.relpath(os.path.join(root, name), folder): os.path.getsize(
      os.path.join(root, name)) for root, _, names in os.walk(folder) for name in names}


def _debug_run_without_training(scene_dir, run_dir):
  """What a debug.gin run leaves in `run_dir` (checkpoints 20 and 40, config.gin), from an
  untrained state; returns that state."""
  config = configs.load_config(['configs/debug.gin'], [f"Config.data_dir = '{scene_dir}'"])
  config_text = gin.config_str()
  model = train_utils.construct_model(config, datasets.load_split(scene_dir, 'train'))
  like = train_utils.create_train_state(model, config, train_utils.make_mesh())
  manager = checkpoints.open_manager(run_dir, 3)
  for step in (20, 40):
    checkpoints.save(manager, step, like.replace(step=like.step + step))
  manager.close()
  with open(os.path.join(run_dir, 'config.gin'), 'w') as f:
    f.write(config_text)
  return like


def test_resuming_a_run_trained_with_another_config_is_refused(blender_scene, tmp_path, capsys):
  """train.py resumes a run only under the config it was trained with (bookkeeping aside): a
  changed binding is an error naming both lines, before anything is built or written;
  --allow_config_change resumes it and keeps the old config."""
  run_dir = str(tmp_path / 'run')
  _debug_run_without_training(blender_scene, run_dir)
  saved = (tmp_path / 'run' / 'config.gin').read_text()
  bindings = [f"Config.data_dir = '{blender_scene}'"]
  configs.load_config(['configs/debug.gin'], bindings + ['Config.print_every = 7',
                                                         "Config.checkpoint_dir = 'x'"])
  train.check_resumed_config(run_dir, 40, gin.config_str(), allow_change=False)  # Bookkeeping.
  configs.load_config(['configs/debug.gin'], bindings + ['Config.max_steps = 60'])
  changed = gin.config_str()
  with pytest.raises(FilteredNerfError) as info:
    train.check_resumed_config(run_dir, 40, changed, allow_change=False)
  message = str(info.value)
  assert message.startswith(f'{run_dir}/config.gin: the run there (checkpoint 40)'), message
  assert '- Config.max_steps = 40\n  + Config.max_steps = 60\n' in message, message
  assert '--allow_config_change' in message and 'Config.checkpoint_dir' in message, message

  # Another process of a run on several hosts prints the differences and writes nothing.
  train.check_resumed_config(run_dir, 40, changed, allow_change=True, keep_old_config=False)
  assert '+ Config.max_steps = 60' in capsys.readouterr().err
  assert not (tmp_path / 'run' / 'config_until_step_40.gin').exists()
  train.check_resumed_config(run_dir, 40, changed, allow_change=True)
  assert '+ Config.max_steps = 60' in capsys.readouterr().err
  assert (tmp_path / 'run' / 'config_until_step_40.gin').read_text() == saved
  (tmp_path / 'run' / 'config_until_step_40.gin').unlink()

  # The command: exit code 2, the error on stderr, the run folder untouched.
  before = _snapshot(run_dir)
  process = subprocess.run([sys.executable, os.path.join(REPO, 'train.py'),
                            *_args(blender_scene, run_dir, 'Config.max_steps = 60')],
                           cwd=REPO, capture_output=True, text=True, timeout=300)
  assert process.returncode == 2, process.stderr[-3000:]
  assert process.stderr.startswith(f'error: {run_dir}/config.gin: the run there'), (
      process.stderr[-3000:])
  assert 'Traceback' not in process.stderr and not process.stdout
  assert _snapshot(run_dir) == before


def test_metrics_log_resumes_at_the_step_and_only_the_primary_process_writes(tmp_path):
  """On resume the log keeps the lines up to the restored step (a line cut short by a kill ends
  it) and carries the training time on; a reading-only log (another host's process) neither
  truncates nor appends."""
  path = tmp_path / 'metrics.jsonl'
  lines = [json.dumps({'step': s, 'train_seconds': float(s)}) for s in (10, 20, 30)]
  path.write_text('\n'.join(lines) + '\n{"step": 4')
  before = path.read_text()
  reader = train.MetricsLog(str(path), 20, writes=False)
  reader.write({'step': 21})
  assert path.read_text() == before and reader.train_seconds == 20.0
  log = train.MetricsLog(str(path), 40)  # The cut line ends the log.
  assert log.train_seconds == 30.0 and path.read_text() == '\n'.join(lines) + '\n'
  log = train.MetricsLog(str(path), 20)
  assert log.train_seconds == 20.0 and path.read_text() == '\n'.join(lines[:2]) + '\n'
  log.write({'step': 21})
  assert [json.loads(l)['step'] for l in path.read_text().splitlines()] == [10, 20, 21]


def test_rendering_a_model_under_another_config_warns(blender_scene, tmp_path, capsys):
  """render.py, eval.py and the benchmarks load a model through cli.load_trained_model, which
  warns where the run was trained with other bindings than those given now (naming them) and
  where its config.gin is missing; bookkeeping and training-only bindings say nothing. A changed
  architecture fails before orbax reads an array (the error names the differing arrays, which
  only the check before the restore does; so no read is left running), and names the differing
  bindings."""
  run_dir = str(tmp_path / 'run')
  _debug_run_without_training(blender_scene, run_dir)
  bindings = [f"Config.data_dir = '{blender_scene}'", f"Config.checkpoint_dir = '{run_dir}'"]

  def load(*extra):
    config = configs.load_config(['configs/debug.gin'], bindings + list(extra))
    step = cli.load_trained_model(config, cli.load_split(config, 'train'))[2]
    return step, capsys.readouterr().err

  assert load('Config.render_chunk_size = 32', 'Config.print_every = 3', 'Config.seed = 3',
              'Config.max_steps = 60', 'LensFilter.sharp_fraction = 0.25') == (40, '')
  step, err = load('Model.num_nerf_samples = 6', 'Config.max_steps = 60')
  assert step == 40
  assert err == (f'warning: {run_dir}/config.gin: checkpoint 40 was trained with another '
                 'config; using the one given now (- trained, + now):\n'
                 '  - Model.num_nerf_samples = 4\n  + Model.num_nerf_samples = 6\n'), err
  with pytest.raises(FilteredNerfError) as info:
    load('NerfMLP.net_width = 48')
  message = str(info.value)
  assert message.startswith(f'{run_dir}/40: checkpoint does not fit the model of the config '
                            'given now (its arrays differ: params.NerfMLP.Dense_0.bias: saved '
                            '(32,), model (48,); '), message
  assert 'and 14 more); its run' in message, message
  assert message.endswith('(- trained, + now):\n  - NerfMLP.net_width = 32\n'
                          '  + NerfMLP.net_width = 48\nUse the config it was trained with '
                          '(its config.gin)'), message
  assert 'delete' not in message, message
  os.remove(os.path.join(run_dir, 'config.gin'))
  assert load()[1] == (f'warning: {run_dir}/config.gin is missing: cannot check the config '
                       'checkpoint 40 was trained with\n')

def test_checkpoint_shape_differences_name_arrays_across_container_types():
  """A saved tree reads back as dicts and lists where the state had dataclasses and tuples:
  the arrays are matched by their names, whatever containers their paths run through."""
  class State(NamedTuple):  # Its fields' paths are attributes, as a TrainState's are.
    params: dict
    opt_state: tuple

  like = State(params={'Dense_0': {'kernel': jax.ShapeDtypeStruct((60, 48), np.float32)}},
               opt_state=(jax.ShapeDtypeStruct((), np.int32),))
  saved = {'params': {'Dense_0': {'kernel': np.zeros((60, 32))}}, 'opt_state': [np.zeros(())]}
  assert checkpoints._shape_differences(saved, like) == [
      'params.Dense_0.kernel: saved (60, 32), model (60, 48)']
  saved['opt_state'].append(np.zeros(3))
  saved['params']['Dense_0']['kernel'] = np.zeros((60, 48))
  assert checkpoints._shape_differences(saved, like) == ['opt_state.1: saved only']
  assert checkpoints._shape_differences(None, like) == []  # No metadata: left to the restore.


# orbax leaves the reads of a failed restore running, and they raise when garbage-collected.
@pytest.mark.filterwarnings('ignore::pytest.PytestUnraisableExceptionWarning')
def test_a_damaged_checkpoint_is_reported_in_one_line_naming_its_folder(blender_scene, tmp_path):
  run_dir = str(tmp_path / 'run')
  like = _debug_run_without_training(blender_scene, run_dir)
  restore = lambda folder: checkpoints.restore(checkpoints.open_manager(folder, 3), like)

  for corruption in CHECKPOINT_CORRUPTIONS:  # Every corruption, through the restore function.
    copy_dir = str(tmp_path / corruption.replace(' ', '_'))
    step_dir = _corrupted_copy(run_dir, copy_dir, corruption)
    with pytest.raises(FilteredNerfError) as info:
      restore(copy_dir)
    message = str(info.value)
    assert message.startswith(f'{step_dir}: checkpoint is damaged or incomplete ('), (
        corruption, message)
    assert '\n' not in message and len(message) < 600, (corruption, message)
    print(f'{corruption}: {message}')
  shutil.rmtree(step_dir)  # As the message advises: the checkpoint before it is used.
  assert int(restore(copy_dir).step) == 20

  # train.py and render.py, end to end (in parallel): one line on stderr naming the folder, exit
  # code 2, no traceback, nothing written.
  commands = {'train.py': [], 'render.py': ['--out', str(tmp_path / 'renders')]}
  launched = {}
  for (script, flags), corruption in zip(commands.items(), CHECKPOINT_CORRUPTIONS):
    copy_dir = str(tmp_path / f'cli_{script}')
    step_dir = _corrupted_copy(run_dir, copy_dir, corruption)
    command = [sys.executable, os.path.join(REPO, script), *_args(blender_scene, copy_dir),
               *flags]
    launched[script] = (subprocess.Popen(command, cwd=REPO, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True),
                        step_dir, copy_dir, _snapshot(copy_dir))
  for script, (process, step_dir, copy_dir, before) in launched.items():
    stdout, stderr = process.communicate(timeout=300)
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert process.returncode == 2, (script, stderr[-3000:])
    assert len(lines) == 1 and lines[0].startswith(f'error: {step_dir}: checkpoint is damaged'), (
        script, stderr[-3000:])
    assert 'Traceback' not in stderr and not stdout, (script, stderr[-3000:])
    assert _snapshot(copy_dir) == before, script
  assert not (tmp_path / 'renders').exists()


def test_checkpoint_step_loads_that_checkpoint_and_names_the_saved_ones_otherwise(
    blender_scene, tmp_path, capsys):
  run_dir = str(tmp_path / 'run')
  _debug_run_without_training(blender_scene, run_dir)  # Checkpoints 20 and 40.
  split = datasets.load_split(blender_scene, 'test')
  def load(*bindings):
    config = configs.load_config(['configs/debug.gin'], [
        f"Config.data_dir = '{blender_scene}'", f"Config.checkpoint_dir = '{run_dir}'",
        *bindings])
    return cli.load_trained_model(config, split)

  assert load()[2] == 40
  assert load('Config.checkpoint_step = 20')[2] == 20
  assert 'warning' not in capsys.readouterr().err  # Which step is read is no config change.
  for bad in ('True', '20.0', '-1', "'20'"):  # True == 1 and 20.0 == 20 would pass a lookup.
    with pytest.raises(FilteredNerfError, match=r'^Config\.checkpoint_step: must be a step'):
      load(f'Config.checkpoint_step = {bad}')
  import eval as eval_command
  eval_command.main(_args(blender_scene, run_dir, 'Config.checkpoint_step = 20'))
  assert not os.path.exists(os.path.join(run_dir, 'eval_test.json'))  # The newest's name.
  with open(os.path.join(run_dir, 'eval_test_step20.json')) as f:
    assert json.load(f)['step'] == 20
  os.remove(os.path.join(run_dir, 'eval_test_step20.json'))
  with pytest.raises(FilteredNerfError) as info:
    load('Config.checkpoint_step = 30')
  assert str(info.value) == (f'{run_dir}: no checkpoint 30 (Config.checkpoint_step); it holds '
                             '20, 40')
  # train.py resumes from the newest only: an older step would be trained over.
  with pytest.raises(FilteredNerfError, match=r'^Config\.checkpoint_step: is for render\.py'):
    train.main(_args(blender_scene, run_dir, 'Config.checkpoint_step = 20'))
  assert sorted(os.listdir(run_dir)) == ['20', '40', 'config.gin']
