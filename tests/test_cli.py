"""Bad input to the command-line entry points: one line on stderr naming the culprit, exit code
2, no traceback, nothing written."""

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(script, *args):
  return subprocess.run([sys.executable, os.path.join(REPO, script), *args], cwd=REPO,
                        capture_output=True, text=True, timeout=120)


def _scene_with_bad_json(make_blender_scene):
  root = make_blender_scene('badjson')
  with open(os.path.join(root, 'transforms_train.json'), 'w') as f:
    f.write('{"camera_angle_x": 0.9, "frames": [}')
  return root


def _colmap_without_sparse(tmp_path):
  root = tmp_path / 'colmap_nosparse'
  (root / 'images').mkdir(parents=True)
  return str(root)


@pytest.mark.parametrize('case', ['missing_data_dir', 'unknown_binding', 'malformed_json',
                                  'colmap_without_sparse', 'missing_config_file'])
def test_train_rejects_bad_input_with_one_line(case, tmp_path, make_blender_scene):
  run_dir = tmp_path / 'run'
  bindings = [f"--gin_bindings=Config.checkpoint_dir = '{run_dir}'"]
  configs = ['--gin_configs=configs/debug.gin']
  if case == 'missing_data_dir':
    named = str(tmp_path / 'nowhere')
    bindings.append(f"--gin_bindings=Config.data_dir = '{named}'")
  elif case == 'unknown_binding':
    named = 'num_levelz'
    bindings.append('--gin_bindings=Model.num_levelz = 2')
  elif case == 'malformed_json':
    scene = _scene_with_bad_json(make_blender_scene)
    named = 'transforms_train.json'
    bindings.append(f"--gin_bindings=Config.data_dir = '{scene}'")
  elif case == 'colmap_without_sparse':
    named = 'sparse'
    bindings += [f"--gin_bindings=Config.data_dir = '{_colmap_without_sparse(tmp_path)}'",
                 "--gin_bindings=Config.dataset_format = 'colmap'"]
  else:
    named = 'nonexistent.gin'
    configs = ['--gin_configs=configs/nonexistent.gin']
  result = _run('train.py', *configs, *bindings)
  assert result.returncode == 2, result.stderr[-2000:]
  lines = [line for line in result.stderr.splitlines() if line.strip()]
  assert len(lines) == 1 and lines[0].startswith('error: '), result.stderr[-2000:]
  assert named in lines[0]
  assert 'Traceback' not in result.stderr
  assert not run_dir.exists()


def test_render_without_a_checkpoint_says_so(tmp_path, blender_scene):
  result = _run('render.py', '--gin_configs=configs/debug.gin',
                f"--gin_bindings=Config.data_dir = '{blender_scene}'",
                f"--gin_bindings=Config.checkpoint_dir = '{tmp_path / 'none'}'",
                '--out', str(tmp_path / 'out'))
  assert result.returncode == 2
  assert 'Config.checkpoint_dir' in result.stderr and 'Traceback' not in result.stderr


@pytest.mark.parametrize('flags,named', [
    (['--aperture', '-0.1'], '--aperture'),
    (['--focus', '0'], '--focus'),
    (['--motion', '0,0,1'], '--motion'),
    (['--mc_samples', '-4'], '--mc_samples'),
    (['--focus', '3', '--focus_at', '3,4'], '--focus_at'),
])
def test_render_rejects_bad_filter_flags(flags, named, tmp_path, blender_scene):
  out = tmp_path / 'out'
  result = _run('render.py', '--gin_configs=configs/debug.gin',
                f"--gin_bindings=Config.data_dir = '{blender_scene}'",
                f"--gin_bindings=Config.checkpoint_dir = '{tmp_path / 'none'}'",
                '--out', str(out), *flags)
  assert result.returncode == 2, result.stderr[-2000:]
  lines = [line for line in result.stderr.splitlines() if line.strip()]
  assert len(lines) == 1 and named in lines[0] and 'Traceback' not in result.stderr
  assert not out.exists()
