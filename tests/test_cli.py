"""Bad input to the command-line entry points (train.py, render.py, eval.py): one line on stderr
that names the file or flag and the problem, exit code 2, no traceback, nothing written.

BAD_INPUTS is the table. Each case runs its command's `main` through `cli.run`, exactly what the
script's `__main__` does; `test_the_scripts_answer_like_the_table` runs one case per command as a
real `python <script>` process.
"""

import dataclasses
import os
import re
import shutil
import subprocess
import sys
from typing import Callable

import gin
import pytest

import eval as eval_command
import render as render_command
import train
from conftest import edit_json, resize_image, write_text
from internal import cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COMMANDS = {'train.py': train.main, 'render.py': render_command.main,
            'eval.py': eval_command.main}


@dataclasses.dataclass(frozen=True)
class BadInput:
  """A command run on a valid tiny Blender scene ({scene}) with one thing wrong.

  Attributes:
    command: 'train.py', 'render.py' or 'eval.py'.
    named: texts the error line must contain: the file or flag, and the problem.
    edit: breaks the scene folder, or None.
    flags: command-line flags after the gin flags ({scene}, {tmp} filled in).
    bindings: extra --gin_bindings.
    config: the --gin_configs file.
    out: give render.py its required --out {tmp}/out.
  """
  command: str
  named: tuple[str, ...]
  edit: Callable[[str], None] | None = None
  flags: tuple[str, ...] = ()
  bindings: tuple[str, ...] = ()
  config: str = 'configs/debug.gin'
  out: bool = True

  def argv(self, scene: str, tmp: str) -> list[str]:
    fill = lambda text: text.format(scene=scene, tmp=tmp)
    bindings = [f"Config.data_dir = '{scene}'", f"Config.checkpoint_dir = '{tmp}/run'",
                *self.bindings]
    out = ['--out', f'{tmp}/out'] if self.command == 'render.py' and self.out else []
    return [f'--gin_configs={self.config}', *[f'--gin_bindings={b}' for b in bindings],
            *out, *map(fill, self.flags)]


def _scale_rotation(meta: dict) -> None:
  matrix = meta['frames'][0]['transform_matrix']
  for row in matrix[:3]:
    row[:3] = [2 * v for v in row[:3]]


def _remove(relative: str) -> Callable[[str], None]:
  return lambda root: os.remove(os.path.join(root, relative))


BAD_INPUTS = {
    # Data files, poses and images.
    'missing data dir': BadInput('train.py', ('{scene}', 'does not exist'), edit=shutil.rmtree),
    'malformed transforms.json': BadInput(
        'train.py', ('{scene}/transforms_train.json', 'malformed JSON', 'line 1 column'),
        edit=write_text('transforms_train.json', '{"camera_angle_x": 0.9, "frames": [}')),
    'transforms.json missing camera_angle_x': BadInput(
        'train.py', ('{scene}/transforms_train.json', 'camera_angle_x', 'missing'),
        edit=edit_json('train', lambda m: m.pop('camera_angle_x'))),
    'NaN in a transform_matrix': BadInput(
        'train.py', ('{scene}/transforms_train.json', 'frames[2].transform_matrix', 'non-finite'),
        edit=edit_json('train', lambda m: m['frames'][2]['transform_matrix'][0].__setitem__(
            3, float('nan')))),
    'transform_matrix not 4x4': BadInput(
        'train.py', ('{scene}/transforms_train.json', 'frames[1].transform_matrix', '4x4'),
        edit=edit_json('train', lambda m: m['frames'][1].update(
            transform_matrix=m['frames'][1]['transform_matrix'][:3]))),
    'transform_matrix not a rotation': BadInput(
        'train.py', ('{scene}/transforms_train.json', 'frames[0].transform_matrix',
                     'not a rotation'), edit=edit_json('train', _scale_rotation)),
    'missing image': BadInput('train.py', ('{scene}/train/r_3.png', 'does not exist'),
                              edit=_remove('train/r_3.png')),
    'unreadable PNG': BadInput('train.py', ('{scene}/train/r_1.png', 'cannot be read'),
                               edit=write_text('train/r_1.png', 'not a png')),
    'image of the wrong size': BadInput(
        'train.py', ('{scene}/train/r_2.png', '10x6', '{scene}/train/r_0.png', '8x6'),
        edit=resize_image('train/r_2.png')),
    'no near/far (scene.json missing)': BadInput(
        'train.py', ('{scene}/scene.json', 'near', 'missing'), edit=_remove('scene.json')),
    'COLMAP folder without sparse/0': BadInput(
        'train.py', ('{scene}/sparse/0', 'does not exist'),
        bindings=("Config.dataset_format = 'colmap'",)),
    'unknown split': BadInput('eval.py', ('{scene}/transforms_nosuch.json', 'does not exist'),
                              flags=('--split', 'nosuch')),
    'no ground truth to score against': BadInput(
        'eval.py', ('{scene}/gt/settings.json', 'does not exist'),
        flags=('--renders', '{tmp}/renders', '--setting', 'dof_gauss_s0')),
    # Configs.
    'missing gin config file': BadInput('train.py', ('configs/nonexistent.gin', 'not found'),
                                        config='configs/nonexistent.gin'),
    'unknown gin binding': BadInput('train.py', ('Model.num_levelz', 'num_levelz'),
                                    bindings=('Model.num_levelz = 2',)),
    'gin binding without a value': BadInput(
        'train.py', ("--gin_bindings='Config.max_steps = '", 'Unable to parse'),
        bindings=('Config.max_steps = ',)),
    'zero batch size': BadInput('train.py', ('Config.batch_size', 'must be positive'),
                                bindings=('Config.batch_size = 0',)),
    'zero checkpoints to keep': BadInput(
        'train.py', ('Config.max_checkpoints_to_keep', 'must be positive'),
        bindings=('Config.max_checkpoints_to_keep = 0',)),
    'unknown data loss': BadInput('train.py', ('Config.data_loss', "'l1'"),
                                  bindings=("Config.data_loss = 'l1'",)),
    'downsampling factor larger than the images': BadInput(
        'train.py', ('factor', '100 is larger than the image'), bindings=('Config.factor = 100',)),
    # Command flags.
    'unknown flag': BadInput('train.py', ('unrecognized arguments: --fast',), flags=('--fast',)),
    'negative aperture': BadInput('render.py', ('--aperture', '-0.1'),
                                  flags=('--aperture', '-0.1')),
    'zero focus depth': BadInput('render.py', ('--focus', 'positive depth'),
                                 flags=('--focus', '0')),
    'focus depth not a number': BadInput('render.py', ('--focus', "invalid float value: 'far'"),
                                         flags=('--focus', 'far')),
    'bad --motion string': BadInput('render.py', ('--motion', 'six finite numbers', "'0,0,1'"),
                                    flags=('--motion', '0,0,1')),
    'bad --sweep value': BadInput('render.py', ('--sweep', "invalid choice: 'zoom'"),
                                  flags=('--sweep', 'zoom')),
    'aperture sweep without an aperture': BadInput(
        'render.py', ('--aperture', 'largest aperture'), flags=('--sweep', 'aperture')),
    'motion sweep without a motion': BadInput(
        'render.py', ('--motion', "longest exposure's twist"), flags=('--sweep', 'motion')),
    'negative --mc_samples': BadInput('render.py', ('--mc_samples', '-4'),
                                      flags=('--mc_samples', '-4')),
    '--exposure_parts without --motion': BadInput(
        'render.py', ('--exposure_parts', 'needs --motion'), flags=('--exposure_parts', '4')),
    'zero --exposure_parts': BadInput('render.py', ('--exposure_parts', 'must be >= 1'),
                                      flags=('--exposure_parts', '0')),
    '--aperture_parts without --aperture': BadInput(
        'render.py', ('--aperture_parts', 'needs --aperture > 0'),
        flags=('--aperture_parts', '4')),
    '--aperture_parts not a square of 1-3': BadInput(
        'render.py', ('--aperture_parts', 'must be one of (1, 4, 9)'),
        flags=('--aperture_parts', '3', '--aperture', '0.1')),
    'zero --n_frames': BadInput('render.py', ('--n_frames', 'must be positive'),
                                flags=('--path', 'orbit', '--n_frames', '0')),
    'zero --fps': BadInput('render.py', ('--fps', 'must be positive'), flags=('--fps', '0')),
    '--focus with --focus_at': BadInput('render.py', ('--focus_at', 'not both'),
                                        flags=('--focus', '3', '--focus_at', '3,4')),
    'missing --out': BadInput('render.py', ('required', '--out'), out=False),
    'no checkpoint to render': BadInput('render.py', ('Config.checkpoint_dir', '{tmp}/run')),
    '--renders without --setting': BadInput('eval.py', ('--setting', 'one per --renders'),
                                            flags=('--renders', '{tmp}/renders')),
}


@pytest.fixture(autouse=True)
def _no_gin_bindings_left_behind():
  """The commands parse gin configs in this process; later tests must not inherit them."""
  yield
  gin.clear_config()


def _snapshot(folder) -> set[tuple[str, int]]:
  """Every folder and file under `folder`, files with their sizes."""
  entries = set()
  for root, dirs, files in os.walk(folder):
    entries |= {(os.path.join(root, d), -1) for d in dirs}
    entries |= {(os.path.join(root, f), os.path.getsize(os.path.join(root, f))) for f in files}
  return entries


def _check_one_line(case: BadInput, stderr: str, scene: str, tmp: str) -> str:
  lines = [line for line in stderr.splitlines() if line.strip()]
  assert len(lines) == 1 and lines[0].startswith('error: '), stderr[-3000:]
  assert 'Traceback' not in stderr
  for text in case.named:
    assert text.format(scene=scene, tmp=tmp) in lines[0], (text, lines[0])
  return lines[0]


def _broken_scene(case: BadInput, make_blender_scene) -> str:
  scene = make_blender_scene()
  if case.edit is not None:
    case.edit(scene)
  return scene


@pytest.mark.parametrize('name', BAD_INPUTS)
def test_bad_input_is_answered_in_one_line_naming_it(name, make_blender_scene, tmp_path, capfd):
  case = BAD_INPUTS[name]
  scene = _broken_scene(case, make_blender_scene)
  before = _snapshot(tmp_path)
  with pytest.raises(SystemExit) as info:
    cli.run(COMMANDS[case.command], case.argv(scene, str(tmp_path)))
  assert info.value.code == 2
  stdout, stderr = capfd.readouterr()
  _check_one_line(case, stderr, scene, str(tmp_path))
  assert not stdout
  assert _snapshot(tmp_path) == before, 'files were written'


@pytest.mark.parametrize('name', ['NaN in a transform_matrix', 'bad --sweep value',
                                  'unknown split'])
def test_the_scripts_answer_like_the_table(name, make_blender_scene, tmp_path):
  case = BAD_INPUTS[name]
  scene = _broken_scene(case, make_blender_scene)
  before = _snapshot(tmp_path)
  result = subprocess.run(
      [sys.executable, os.path.join(REPO, case.command), *case.argv(scene, str(tmp_path))],
      cwd=REPO, capture_output=True, text=True, timeout=120)
  assert result.returncode == 2, result.stderr[-3000:]
  _check_one_line(case, result.stderr, scene, str(tmp_path))
  assert not result.stdout
  assert _snapshot(tmp_path) == before, 'files were written'


@pytest.mark.parametrize('text, kernel, expected', [
    ('', 'exposure', []), ('2,4', 'exposure', [2, 4]), ('4, 9', 'aperture', [4, 9]),
    ('3', 'exposure', [3])])
def test_part_counts_parse(text, kernel, expected):
  import argparse
  assert cli.parse_part_counts(argparse.ArgumentParser(), '--parts', text, kernel) == expected


@pytest.mark.parametrize('text, kernel, message', [
    ('3', 'aperture', r'--parts: the aperture splits into \(1, 4, 9\)'),
    ('0,2', 'exposure', '--parts: need K >= 1'),
    ('2,x', 'exposure', '--parts: comma-separated integers')])
def test_bad_part_counts_name_the_flag(text, kernel, message, capsys):
  import argparse
  with pytest.raises(SystemExit) as exit_info:
    cli.parse_part_counts(argparse.ArgumentParser(), '--parts', text, kernel)
  assert exit_info.value.code == 2
  assert re.search(message, capsys.readouterr().err)


def test_a_saved_figure_is_written_whole_and_closed(tmp_path):
  import matplotlib
  matplotlib.use('Agg')
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots()
  ax.plot([0, 1], [1, 0])
  path = str(tmp_path / 'plot.png')
  cli.save_figure_atomic(fig, path)
  with open(path, 'rb') as f:
    assert f.read(8) == b'\x89PNG\r\n\x1a\n'
  assert not plt.fignum_exists(fig.number)
  assert os.listdir(tmp_path) == ['plot.png']  # no temporary file left beside it
