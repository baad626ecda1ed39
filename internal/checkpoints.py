"""Checkpoints with orbax: atomic (orbax writes to a temporary folder and renames it when
complete), the newest few kept, resumed automatically by train.py."""

import os

import jax
import orbax.checkpoint as ocp

from internal import errors


def open_manager(checkpoint_dir: str, max_to_keep: int) -> ocp.CheckpointManager:
  """A synchronous manager for `checkpoint_dir/<step>/`, created if missing."""
  options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                         enable_async_checkpointing=False)
  return ocp.CheckpointManager(os.path.abspath(checkpoint_dir), options=options)


def save(manager: ocp.CheckpointManager, step: int, state) -> None:
  """Saves `state` (a pytree) as checkpoint `step`; returns when it is on disk."""
  manager.save(step, args=ocp.args.StandardSave(state), force=True)
  manager.wait_until_finished()


def restore_latest(manager: ocp.CheckpointManager, like):
  """The newest checkpoint restored with the structure, dtypes and shardings of `like`, or None.

  Raises FilteredNerfError naming the folder if the checkpoint cannot be read.
  """
  step = manager.latest_step()
  if step is None:
    return None
  abstract = jax.tree_util.tree_map(ocp.utils.to_shape_dtype_struct, like)
  try:
    return manager.restore(step, args=ocp.args.StandardRestore(abstract))
  except Exception as e:  # orbax raises many types for unreadable files; name the folder.
    path = os.path.join(str(manager.directory), str(step))
    message = ' '.join(str(e).split())[:300]
    raise errors.FilteredNerfError(f'{path}: checkpoint cannot be restored ({message})') from e
