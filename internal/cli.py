"""What the command-line entry points share: gin flags, loading splits from a Config, atomic
writes, and turning user-input errors into one line and a non-zero exit."""

import argparse
import io
import os
import sys
import tempfile
from typing import Callable, NoReturn

import gin

from internal import checkpoints
from internal import configs
from internal import datasets
from internal import errors
from internal import filters
from internal import models
from internal import train_utils


class ArgumentParser(argparse.ArgumentParser):
  """argparse whose usage errors (an unknown flag, a bad value, a missing required flag) are
  FilteredNerfErrors, so `run` reports them in one line like any other bad input."""

  def error(self, message: str) -> NoReturn:
    raise errors.FilteredNerfError(message)


def add_gin_flags(parser: argparse.ArgumentParser) -> None:
  parser.add_argument('--gin_configs', action='append', default=[],
                      help='gin config file (repeatable; later files override earlier ones)')
  parser.add_argument('--gin_bindings', action='append', default=[],
                      help="gin binding such as \"Config.max_steps = 100\" (repeatable)")


def flag_error(flag: str, problem: str) -> errors.FilteredNerfError:
  return errors.FilteredNerfError(f'{flag}: {problem}')


def parse_part_counts(parser: argparse.ArgumentParser, flag: str, text: str,
                      kernel: str) -> list[int]:
  """The part counts K of a comma-separated flag ('2,4'; '' for none) for a kernel split into
  parts: 'aperture' (K one of filters.APERTURE_PART_COUNTS) or 'exposure' (K >= 1); anything
  else ends the program through `parser.error`, naming the flag."""
  try:
    counts = [int(k) for k in text.split(',') if k.strip()]
  except ValueError:
    parser.error(f'{flag}: comma-separated integers, got {text!r}')
  if kernel == 'aperture' and any(k not in filters.APERTURE_PART_COUNTS for k in counts):
    parser.error(f'{flag}: the aperture splits into {filters.APERTURE_PART_COUNTS} parts, '
                 f'got {text}')
  if any(k < 1 for k in counts):
    parser.error(f'{flag}: need K >= 1, got {text}')
  return counts


def load_split(config: configs.Config, split: str) -> datasets.SceneSplit:
  """The split of the config's dataset, with the config's data options."""
  return datasets.load_split(
      config.data_dir, split, dataset_format=config.dataset_format,
      background=tuple(config.background), factor=config.factor, near=config.near,
      far=config.far, normalize_poses=config.normalize_poses)


def load_trained_model(config: configs.Config, split: datasets.SceneSplit
                       ) -> tuple[models.Model, dict, int]:
  """The model (filters bound to the split's scene), its parameters and step, from checkpoint
  config.checkpoint_step (None: the newest) in config.checkpoint_dir."""
  if config.checkpoint_dir is None or not os.path.isdir(config.checkpoint_dir):
    raise flag_error('Config.checkpoint_dir', f'{config.checkpoint_dir!r} is not a folder '
                     '(train first)')
  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, split)
  template = train_utils.create_train_state(model, config, mesh)
  path, saved, differences = configs.saved_config_differences(
      config.checkpoint_dir, gin.config_str(), configs.RUN_BOOKKEEPING + configs.TRAINING_ONLY)
  manager = checkpoints.open_manager(config.checkpoint_dir, config.max_checkpoints_to_keep)
  state = checkpoints.restore(manager, template, differences, config.checkpoint_step)
  manager.close()
  if state is None:
    raise flag_error('Config.checkpoint_dir', f'{config.checkpoint_dir}: no checkpoint found '
                     '(train first)')
  _warn_of_config_differences(path, saved, differences, int(state.step))
  return model, state.params, int(state.step)


def _warn_of_config_differences(path: str, saved: str | None, differences: list[str],
                               step: int) -> None:
  """Warns (stderr) where a model is rendered under other bindings than it was trained with
  (`differences` from configs.saved_config_differences of its config.gin at `path`, whose text
  is `saved`, None where missing), naming them. Only a warning: rendering under another sample
  count or encoding option is sometimes meant. (A changed architecture fails at the restore,
  whose error names the same differences.)"""
  if saved is None:
    print(f'warning: {path} is missing: cannot check the config checkpoint {step} was trained '
          'with', file=sys.stderr)
  elif differences:
    print(f'warning: {path}: checkpoint {step} was trained with another config; using the one '
          f'given now (- trained, + now):{configs.listing(differences)}', file=sys.stderr)


def write_text_atomic(path: str, text: str) -> None:
  """Writes a file so that readers see the old or the new contents, never a partial one."""
  write_bytes_atomic(path, text.encode())


def write_bytes_atomic(path: str, data: bytes) -> None:
  directory = os.path.dirname(os.path.abspath(path))
  os.makedirs(directory, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=directory, prefix='.' + os.path.basename(path) + '.')
  try:
    with os.fdopen(fd, 'wb') as f:
      f.write(data)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, path)
  except BaseException:
    os.unlink(tmp)
    raise


def save_figure_atomic(fig, path: str) -> None:
  """Lays out a pyplot figure (tight_layout), saves it (format from the path's extension) with
  `write_bytes_atomic`, and closes it."""
  import matplotlib.pyplot as plt  # Here, not above: train.py and render.py draw no figures.
  fig.tight_layout()
  buffer = io.BytesIO()
  fig.savefig(buffer, format=os.path.splitext(path)[1][1:])
  write_bytes_atomic(path, buffer.getvalue())
  plt.close(fig)  # pyplot holds every figure it made until it is closed.


def run(main: Callable[[list[str]], None], argv: list[str]) -> None:
  """Runs an entry point; bad user input ends it with one line on stderr and exit code 2."""
  try:
    main(argv)
  except errors.FilteredNerfError as e:
    print(f'error: {e}', file=sys.stderr)
    sys.exit(2)
