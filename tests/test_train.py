"""Training end to end on tiny scenes: the loss falls, checkpoints round-trip, resuming after an
interruption continues the same run, and data parallelism matches one device."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import train
from internal import checkpoints
from internal import configs
from internal import datasets
from internal import train_utils

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _args(scene_dir, run_dir, *bindings):
  return ['--gin_configs=configs/debug.gin',
          f"--gin_bindings=Config.data_dir = '{scene_dir}'",
          f"--gin_bindings=Config.checkpoint_dir = '{run_dir}'", *[f'--gin_bindings={b}' for b in bindings]]


def _metrics(run_dir):
  with open(os.path.join(run_dir, 'metrics.jsonl')) as f:
    return [json.loads(line) for line in f]


def _final_params(scene_dir, run_dir):
  config = configs.load_config(['configs/debug.gin'], [
      f"Config.data_dir = '{scene_dir}'", f"Config.checkpoint_dir = '{run_dir}'"])
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, datasets.load_split(scene_dir, 'train'))
  like = train_utils.create_train_state(model, config, mesh)
  return checkpoints.restore_latest(checkpoints.open_manager(run_dir, 3), like)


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
  restored = checkpoints.restore_latest(checkpoints.open_manager(str(tmp_path / 'ckpt'), 2), fresh)
  for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(restored)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert int(restored.step) == 7


def test_resuming_after_an_interruption_continues_the_same_run(blender_scene, tmp_path, monkeypatch):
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
  step = train_utils.make_train_step(model, config, mesh)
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


def test_data_parallel_over_two_devices_matches_one(blender_scene):
  env = dict(os.environ, XLA_FLAGS='--xla_force_host_platform_device_count=2',
             PYTHONPATH=REPO)
  result = subprocess.run([sys.executable, '-c', _DATA_PARALLEL_SCRIPT, blender_scene],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
  assert result.returncode == 0, result.stderr[-3000:]
  assert 'OK' in result.stdout


def test_a_non_finite_step_is_skipped_and_counted(blender_scene):
  config = configs.load_config(['configs/debug.gin'], [f"Config.data_dir = '{blender_scene}'"])
  split = datasets.load_split(config.data_dir, 'train')
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, split)
  state = train_utils.create_train_state(model, config, mesh)
  before = jax.device_get(state.params)
  step = train_utils.make_train_step(model, config, mesh)
  batch = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)(0)
  poisoned = batch.replace(rgb=batch.rgb.at[0, 0].set(np.nan))
  state, stats = step(state, poisoned)
  assert not bool(stats['finite'])
  assert int(state.skipped_steps) == 1 and int(state.step) == 1
  for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(state.params)):
    np.testing.assert_array_equal(a, np.asarray(b))
  state, stats = step(state, batch)
  assert bool(stats['finite']) and int(state.skipped_steps) == 1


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
  render_command.main(args + ['--path', 'orbit', '--n_frames', '4', '--out', str(tmp_path / 'orbit')])
  files = sorted(os.listdir(tmp_path / 'orbit'))
  assert files == ['000.png', '001.png', '002.png', '003.png', 'timing.json', 'video.mp4']
  timing = json.loads((tmp_path / 'orbit' / 'timing.json').read_text())
  assert timing['seconds_per_image'] > 0 and timing['rays_per_second'] > 0
