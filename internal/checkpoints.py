"""Checkpoints with orbax: atomic (orbax writes to a temporary folder and renames it when
complete), the newest few kept, resumed automatically by train.py.

Each step folder also gets a file list, `FILE_LIST` (every file's size and sha256), written when
the save is complete. A restore checks it first, so a damaged checkpoint (a file deleted,
truncated or changed since) is reported by name before orbax reads anything: orbax alone misses
changed bytes, and when a read fails it leaves other reads running that print tracebacks to
stderr. A step folder without the list (written before it existed, or killed between the save
and the list) is restored by orbax alone. For the same reason a restore compares the saved
arrays' names and shapes (orbax's metadata) with the model's before reading any: a model of
another architecture is reported with the arrays that differ.
"""

import hashlib
import json
import os
import tempfile
from typing import Sequence

import jax
import orbax.checkpoint as ocp

from internal import configs
from internal import errors

FILE_LIST = 'filtered_nerf_files.json'


def open_manager(checkpoint_dir: str, max_to_keep: int) -> ocp.CheckpointManager:
  """A synchronous manager for `checkpoint_dir/<step>/`, created if missing."""
  if max_to_keep < 1:  # orbax would delete each checkpoint as soon as it is saved.
    raise ValueError(f'max_to_keep must be at least 1, got {max_to_keep}')
  options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                         enable_async_checkpointing=False)
  # The handler named up front, so that the manager can read a step's metadata before a restore.
  return ocp.CheckpointManager(os.path.abspath(checkpoint_dir), options=options,
                               item_handlers=ocp.StandardCheckpointHandler())


def saved_steps(checkpoint_dir: str) -> list[int]:
  """The steps of the checkpoints in `checkpoint_dir`, ascending ([] if it is not a folder);
  creates nothing."""
  if not os.path.isdir(checkpoint_dir):
    return []
  manager = open_manager(checkpoint_dir, 1)  # max_to_keep only matters when saving.
  steps = sorted(manager.all_steps())
  manager.close()
  return steps


def save(manager: ocp.CheckpointManager, step: int, state) -> None:
  """Saves `state` (a pytree) as checkpoint `step`; returns when it is on disk."""
  manager.save(step, args=ocp.args.StandardSave(state), force=True)
  manager.wait_until_finished()
  if jax.process_index() == 0:
    _write_file_list(os.path.join(str(manager.directory), str(step)))


def restore(manager: ocp.CheckpointManager, like, config_differences: Sequence[str] = (),
            step: int | None = None):
  """Checkpoint `step` (None: the newest) restored with the structure, dtypes and shardings of
  `like`, or None where the folder holds no checkpoint.

  Raises FilteredNerfError naming the folder if the checkpoint is damaged or cannot be read, or
  if the folder has checkpoints but not `step` (naming those it has).
  `config_differences` (configs.config_differences of the run's config.gin and the config that
  built `like`): where they are not empty and orbax cannot restore an intact checkpoint, the
  error names them instead: a changed architecture, not damage, is then the likely cause.
  """
  steps = sorted(manager.all_steps())  # (Not the module's saved_steps: it opens a manager.)
  if not steps:
    return None
  if step is None:
    step = steps[-1]
  elif step not in steps:
    raise errors.FilteredNerfError(
        f'{manager.directory}: no checkpoint {step} (Config.checkpoint_step); it holds '
        f'{", ".join(map(str, steps))}')
  path = os.path.join(str(manager.directory), str(step))
  damage = _check_file_list(path)
  if damage is None:
    abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
    # Compared before orbax reads anything: a restore that fails part-way leaves reads running.
    misfits = _shape_differences(_saved_metadata(manager, step), abstract)
    if misfits:
      raise _misfit_error(path, f'its arrays differ: {"; ".join(misfits[:4])}'
                          f'{f"; and {len(misfits) - 4} more" if len(misfits) > 4 else ""}',
                          config_differences)
    try:
      return manager.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as e:  # orbax raises many types for unreadable files; name the folder.
      damage = f'orbax cannot restore it: {_telling_message(e, path)}'
      if config_differences:
        raise _misfit_error(path, damage, config_differences) from e
  raise errors.FilteredNerfError(f'{path}: checkpoint is damaged or incomplete ({damage}); '
                                 'delete that folder to use the one before it')


def _misfit_error(path: str, why: str,
                  config_differences: Sequence[str]) -> errors.FilteredNerfError:
  """The error for a checkpoint that the model of the config given now cannot hold."""
  if not config_differences:
    return errors.FilteredNerfError(
        f'{path}: checkpoint does not fit the model of the config given now ({why}); it was '
        'saved from another model: another config than the run\'s config.gin (or it has '
        'none), or another version of the code')
  return errors.FilteredNerfError(
      f'{path}: checkpoint does not fit the model of the config given now ({why}); '
      f'its run was trained with another config (- trained, + now):'
      f'{configs.listing(config_differences)}\n'
      'Use the config it was trained with (its config.gin)')


def _saved_metadata(manager: ocp.CheckpointManager, step: int):
  """The tree of step `step`'s array metadata, or None where orbax cannot read it (the
  restore that follows then fails and reports the folder as damaged)."""
  try:
    return manager.item_metadata(step)
  except Exception:  # orbax raises many types for unreadable files (see restore).
    return None


def _array_shapes(tree) -> dict[str, tuple[int, ...]]:
  """Each array leaf of `tree` (arrays, ShapeDtypeStructs or orbax's ArrayMetadata) by its
  path, e.g. 'params.NerfMLP.Dense_0.kernel', whichever containers the path runs through
  (a saved tree reads back as dicts and lists where the state has dataclasses and tuples)."""
  def part(key) -> str:
    for attribute in ('key', 'name', 'idx'):  # DictKey, GetAttrKey, SequenceKey.
      if hasattr(key, attribute):
        return str(getattr(key, attribute))
    return str(key)
  return {'.'.join(part(k) for k in path): tuple(leaf.shape)
          for path, leaf in jax.tree_util.tree_leaves_with_path(tree) if hasattr(leaf, 'shape')}


def _shape_differences(saved, abstract) -> list[str]:
  """How the arrays of a checkpoint's metadata `saved` differ from those of `abstract`, one
  line each ('name: saved (59, 16), model (63, 16)', 'name: saved only', 'name: model only'),
  the model parameters' first; [] where they match, or where orbax gives no metadata (left to
  the restore)."""
  if saved is None:
    return []
  saved, wanted = _array_shapes(saved), _array_shapes(abstract)
  lines = [f'{name}: saved {saved[name]}, model {wanted[name]}'
           for name in saved.keys() & wanted.keys() if saved[name] != wanted[name]]
  lines += [f'{name}: saved only' for name in saved.keys() - wanted.keys()]
  lines += [f'{name}: model only' for name in wanted.keys() - saved.keys()]
  return sorted(lines, key=lambda line: (not line.startswith('params.'), line))  # Params first.


def _sha256(path: str) -> str:
  digest = hashlib.sha256()
  with open(path, 'rb') as f:
    for block in iter(lambda: f.read(1 << 20), b''):
      digest.update(block)
  return digest.hexdigest()


def _files(folder: str) -> list[str]:
  """The files under `folder`, relative to it, except the file list."""
  paths = [os.path.relpath(os.path.join(root, name), folder)
           for root, _, names in os.walk(folder) for name in names]
  return sorted(p for p in paths if p != FILE_LIST)


def _write_file_list(folder: str) -> None:
  """Writes FILE_LIST into a finished step folder, atomically."""
  files = {p: [os.path.getsize(os.path.join(folder, p)), _sha256(os.path.join(folder, p))]
           for p in _files(folder)}
  fd, tmp = tempfile.mkstemp(dir=folder, prefix='.' + FILE_LIST + '.')
  try:
    with os.fdopen(fd, 'w') as f:
      json.dump({'sha256': files}, f, indent=0)
      f.flush()
      os.fsync(f.fileno())
    os.replace(tmp, os.path.join(folder, FILE_LIST))
  except BaseException:
    os.unlink(tmp)
    raise


def _check_file_list(folder: str) -> str | None:
  """What is wrong with the step folder's files against its FILE_LIST, or None (also when it has
  no list)."""
  list_path = os.path.join(folder, FILE_LIST)
  if not os.path.exists(list_path):
    return None
  try:
    with open(list_path) as f:
      files = json.load(f)['sha256']
  except (OSError, ValueError, KeyError, TypeError) as e:
    return f'its file list {FILE_LIST} cannot be read: {e}'
  for name, (size, digest) in sorted(files.items()):
    path = os.path.join(folder, name)
    if not os.path.isfile(path):
      return f'{name} is missing'
    if os.path.getsize(path) != size:
      return f'{name} has {os.path.getsize(path)} bytes, {size} when it was saved'
    if _sha256(path) != digest:
      return f'{name} has changed since it was saved (sha256)'
  return None


def _telling_message(error: BaseException, folder: str) -> str:
  """One line from an orbax error chain: the innermost message that names a file of `folder`
  (tensorstore's, e.g. 'NOT_FOUND: ... local file ".../d/5e4a..."'), else the outermost one;
  its first line, without tensorstore's JSON specs."""
  chain = []
  while error is not None and len(chain) < 20:
    chain.append(error)
    error = error.__cause__ or error.__context__
  naming = [e for e in chain if folder in str(e)]
  message = str(naming[-1] if naming else chain[0]).strip()
  message = message.splitlines()[0] if message else type(chain[0]).__name__
  for noise in (' [tensorstore_spec', ' See full TensorStore details'):
    message = message.split(noise)[0]
  return message[:300]
