"""Trains a model: python train.py --gin_configs=configs/cpu.gin [--gin_bindings=...].

Resumes from the newest checkpoint in Config.checkpoint_dir, if the run there was trained with
the same config (its config.gin, compared binding by binding, where it writes and how often it
reports aside); a different config is an error that names the differing bindings, unless
--allow_config_change (the old config is then kept as config_until_step_<N>.gin). Appends one
JSON line per `print_every` steps to checkpoint_dir/metrics.jsonl (and test-set metrics every
`eval_every`).

On several hosts (or several processes of one), start the same command in every process with
--distributed: JAX's own runtime (jax.distributed.initialize) joins them, detecting Slurm, Open
MPI and Cloud TPU clusters by itself; elsewhere add --coordinator_address HOST:PORT
--num_processes N --process_id I. Every process draws the same global batch and feeds its own
devices' share of it; checkpoints are written together (orbax), metrics.jsonl and config.gin by
process 0.
"""

import json
import os
import sys
import time

import gin
import jax
import numpy as np
import tqdm

from internal import camera_utils
from internal import checkpoints
from internal import cli
from internal import configs
from internal import datasets
from internal import errors
from internal import evaluation
from internal import filters
from internal import models
from internal import train_utils


def main(argv: list[str]) -> None:
  parser = cli.ArgumentParser(description=__doc__)
  cli.add_gin_flags(parser)
  parser.add_argument('--allow_config_change', action='store_true',
                      help='resume the run in Config.checkpoint_dir even where its config.gin '
                      'differs from this config (the differences are printed)')
  parser.add_argument('--distributed', action='store_true',
                      help='one process of a run over several (see the module docstring)')
  parser.add_argument('--coordinator_address', default=None,
                      help='with --distributed outside Slurm/Open MPI/TPU: process 0\'s HOST:PORT')
  parser.add_argument('--num_processes', type=int, default=None,
                      help='with --coordinator_address: how many processes the run has')
  parser.add_argument('--process_id', type=int, default=None,
                      help='with --coordinator_address: this process\'s index, 0 to N - 1')
  args = parser.parse_args(argv)
  process_flags = (args.coordinator_address, args.num_processes, args.process_id)
  if args.distributed:  # Before anything asks JAX for its devices.
    join_processes(*process_flags)
  elif any(v is not None for v in process_flags):
    raise cli.flag_error('--coordinator_address', 'and --num_processes, --process_id need '
                         '--distributed')
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  if config.checkpoint_dir is None:
    raise cli.flag_error('Config.checkpoint_dir', 'not set')
  train_split = cli.load_split(config, 'train')
  test_split = cli.load_split(config, 'test') if config.eval_every else None
  config_text = gin.config_str()
  # On several hosts (a shared checkpoint_dir) one process writes the run's own files; orbax
  # coordinates the checkpoints itself.
  primary = jax.process_index() == 0
  manager = checkpoints.open_manager(config.checkpoint_dir, config.max_checkpoints_to_keep)
  resumed_step = manager.latest_step()
  if resumed_step is not None:  # Checked before the minutes of building and compiling.
    check_resumed_config(config.checkpoint_dir, resumed_step, config_text,
                         args.allow_config_change, keep_old_config=primary)

  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, train_split)
  report_priors(model, train_split)
  state = train_utils.create_train_state(model, config, mesh)
  restored = checkpoints.restore_latest(manager, state)
  if restored is not None:
    state = restored
  start_step = int(state.step)
  metrics_log = MetricsLog(os.path.join(config.checkpoint_dir, 'metrics.jsonl'), start_step,
                           writes=primary)
  if primary:
    cli.write_text_atomic(os.path.join(config.checkpoint_dir, configs.SAVED_CONFIG_NAME),
                          config_text)

  view_weights = (camera_utils.view_balance_weights(train_split.camtoworlds)
                  if config.view_sampling == 'balanced' else None)
  batcher = train_utils.RayBatcher(train_split, config.batch_size, config.seed, mesh,
                                   view_weights)
  train_step = train_utils.make_train_step(model, config, mesh)
  progress = tqdm.tqdm(total=config.max_steps, initial=start_step, desc='train',
                       dynamic_ncols=True, disable=None)
  interval_start, interval_stats = time.perf_counter(), []
  for step in range(start_step + 1, config.max_steps + 1):
    state, stats = train_step(state, batcher(step - 1))
    interval_stats.append(stats)  # Still on device: fetched once per print interval.
    if step % config.print_every == 0 or step == config.max_steps:
      interval_steps = len(interval_stats)
      # Means over the interval: one step's loss is too noisy to read.
      fetched = jax.device_get(interval_stats)
      record = {k: float(np.mean([s[k] for s in fetched])) for k in stats}
      elapsed = time.perf_counter() - interval_start
      metrics_log.train_seconds += elapsed
      record.update(step=step, skipped_steps=int(state.skipped_steps),
                    steps_per_second=interval_steps / elapsed,
                    rays_per_second=interval_steps * config.batch_size / elapsed)
      metrics_log.write(record)
      progress.set_postfix(loss=f'{record["loss"]:.4f}', psnr=f'{record["psnr"]:.2f}',
                           rays_s=f'{record["rays_per_second"]:.0f}')
      progress.update(interval_steps)
      interval_start, interval_stats = time.perf_counter(), []
    if test_split is not None and (step % config.eval_every == 0 or step == config.max_steps):
      eval_start = time.perf_counter()
      render_fn = train_utils.make_render_fn(model, state.params)
      result = evaluation.evaluate_split(render_fn, test_split, config.render_chunk_size)
      metrics_log.write({'step': step, 'test_psnr': result['mean']['psnr'],
                         'test_ssim': result['mean']['ssim']})
      progress.write(f'step {step}: test PSNR {result["mean"]["psnr"]:.2f} dB, '
                     f'SSIM {result["mean"]["ssim"]:.4f}')
      interval_start += time.perf_counter() - eval_start  # Evaluation is not training time.
    if step % config.checkpoint_every == 0 or step == config.max_steps:
      save_start = time.perf_counter()
      checkpoints.save(manager, step, state)
      interval_start += time.perf_counter() - save_start
  progress.close()
  manager.close()


def join_processes(coordinator_address: str | None, num_processes: int | None,
                   process_id: int | None) -> None:
  """Joins this process to a multi-process run with jax.distributed.initialize: the three
  values together, or none of them (the cluster environment provides them)."""
  given = [v is not None for v in (coordinator_address, num_processes, process_id)]
  if any(given) and not all(given):
    raise cli.flag_error('--coordinator_address', 'give it with --num_processes and '
                         '--process_id, or none of the three (detected on Slurm, Open MPI, TPU)')
  if all(given) and not 0 <= process_id < num_processes:
    raise cli.flag_error('--process_id', f'must be in [0, {num_processes}), got {process_id}')
  try:
    jax.distributed.initialize(coordinator_address, num_processes, process_id)
  except (ValueError, RuntimeError) as e:  # No cluster detected, coordinator unreachable, ...
    raise errors.FilteredNerfError(f'--distributed: {" ".join(str(e).split())}') from e


def check_resumed_config(checkpoint_dir: str, step: int, config_text: str,
                         allow_change: bool, keep_old_config: bool = True) -> None:
  """Raises FilteredNerfError where the run in `checkpoint_dir` (newest checkpoint `step`) was
  trained with another config than `config_text` (gin.config_str()), naming the bindings that
  differ; with `allow_change`, prints them instead and (with `keep_old_config`, which one
  process of several hosts has) keeps the old config.gin as config_until_step_<step>.gin. A run
  without config.gin is resumed with a warning."""
  saved_path, saved, differences = configs.saved_config_differences(checkpoint_dir, config_text)
  if saved is None:
    print(f'warning: {saved_path} is missing: resuming step {step} without checking its config',
          file=sys.stderr)
    return
  if not differences:
    return
  listing = '\n  '.join(differences)
  if not allow_change:
    raise errors.FilteredNerfError(
        f'{saved_path}: the run there (checkpoint {step}) was trained with another config '
        f'(- that run, + this one):\n  {listing}\nTrain into another directory (--gin_bindings='
        '"Config.checkpoint_dir = \'...\'"), or pass --allow_config_change to resume it anyway')
  print(f'warning: resuming checkpoint {step} with a changed config (- before, + now):\n  '
        f'{listing}', file=sys.stderr)
  if keep_old_config:
    cli.write_text_atomic(os.path.join(checkpoint_dir, f'config_until_step_{step}.gin'), saved)


def report_priors(model: models.Model, split: datasets.SceneSplit) -> None:
  """Prints how far the model's filter priors blur in this scene's pixels, and warns (stderr)
  where that suggests a prior in the wrong units."""
  lines, warnings = filters.describe_priors(model.filters, float(split.intrinsics[0][0]),
                                            split.width)
  for line in lines:
    print(f'prior: {line}')
  for warning in warnings:
    print(f'warning: {warning}', file=sys.stderr)


class MetricsLog:
  """metrics.jsonl: one JSON object per line, each with 'step' and 'train_seconds'.

  On resume, lines past the restored step (written after the last checkpoint) are dropped, so the
  log stays continuous, and training time carries on from the last kept line. With `writes`
  False (the other processes of a run on several hosts) it only reads: the file is the primary
  process's, and every process appending to it would repeat each line.
  """

  def __init__(self, path: str, resume_step: int, writes: bool = True):
    self.path = path
    self.writes = writes
    kept = []
    if os.path.exists(path):
      with open(path) as f:
        for line in f:
          if not line.strip():
            continue
          try:
            record = json.loads(line)
          except json.JSONDecodeError:
            break  # A line cut short by a kill: nothing after it can be trusted.
          if record.get('step', 0) > resume_step:
            break
          kept.append(record)
    if writes:
      cli.write_text_atomic(path, ''.join(json.dumps(r) + '\n' for r in kept))
    self.train_seconds = kept[-1].get('train_seconds', 0.0) if kept else 0.0

  def write(self, record: dict) -> None:
    if not self.writes:
      return
    record = dict(record, train_seconds=self.train_seconds, time=time.time())
    with open(self.path, 'a') as f:
      f.write(json.dumps(record) + '\n')
      f.flush()


if __name__ == '__main__':
  cli.run(main, sys.argv[1:])
