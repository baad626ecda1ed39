"""Trains a model: python train.py --gin_configs=configs/cpu.gin [--gin_bindings=...].

Resumes from the newest checkpoint in Config.checkpoint_dir, if the run there was trained with
the same config (its config.gin, compared binding by binding, where it writes, how often it
reports and its render chunk size aside); a different config is an error that names the
differing bindings, unless --allow_config_change (the old config is then kept as
config_until_step_<N>.gin). Appends one JSON line per `print_every` steps to
checkpoint_dir/metrics.jsonl (and test-set metrics every `eval_every`).

On several hosts (or several processes of one), start the same command in every process with
--distributed: JAX's own runtime (jax.distributed.initialize) joins them, detecting Slurm, Open
MPI and Cloud TPU clusters by itself; elsewhere add --coordinator_address HOST:PORT
--num_processes N --process_id I. Config.checkpoint_dir must be one folder shared by every
process (checked). Every process draws the same batch indices and gathers the rays of its own
devices' share; checkpoints are written together (orbax), metrics.jsonl and config.gin by
process 0, which alone reports.
"""

import json
import os
import sys
import time

import gin
import jax
from jax.experimental import multihost_utils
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
  # Before anything asks JAX for its devices.
  join_processes(args.distributed, args.coordinator_address, args.num_processes, args.process_id)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  if config.checkpoint_dir is None:
    raise cli.flag_error('Config.checkpoint_dir', 'not set')
  if config.checkpoint_step is not None:  # Resuming from an older one would discard the newer.
    raise cli.flag_error('Config.checkpoint_step', 'is for render.py, eval.py and the '
                         'benchmarks; train.py resumes from the newest checkpoint')
  train_split = cli.load_split(config, 'train')
  test_split = cli.load_split(config, 'test') if config.eval_every else None
  config_text = gin.config_str()
  # On several hosts (a shared checkpoint_dir) one process writes the run's own files and
  # reports; orbax coordinates the checkpoints itself.
  primary = jax.process_index() == 0
  manager = checkpoints.open_manager(config.checkpoint_dir, config.max_checkpoints_to_keep)
  resumed_step = manager.latest_step()
  check_processes_agree(resumed_step, config.checkpoint_dir)
  resume_differences = []
  if resumed_step is not None:  # Checked before the minutes of building and compiling.
    resume_differences = check_resumed_config(config.checkpoint_dir, resumed_step, config_text,
                                              args.allow_config_change, keep_old_config=primary)

  mesh = train_utils.make_mesh()
  model = train_utils.construct_model(config, train_split)
  if primary:
    report_priors(model, train_split)
  state = train_utils.create_train_state(model, config, mesh)
  restored = checkpoints.restore(manager, state, resume_differences)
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
  train_step = train_utils.TrainStep(model, config, mesh)
  progress = tqdm.tqdm(total=config.max_steps, initial=start_step, desc='train',
                       dynamic_ncols=True, disable=None if primary else True)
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
      if primary:
        progress.write(f'step {step}: test PSNR {result["mean"]["psnr"]:.2f} dB, '
                       f'SSIM {result["mean"]["ssim"]:.4f}')
      interval_start += time.perf_counter() - eval_start  # Evaluation is not training time.
    if step % config.checkpoint_every == 0 or step == config.max_steps:
      save_start = time.perf_counter()
      checkpoints.save(manager, step, state)
      interval_start += time.perf_counter() - save_start
  progress.close()
  manager.close()


PROCESS_FLAGS = ('--coordinator_address', '--num_processes', '--process_id')


def join_processes(distributed: bool, coordinator_address: str | None,
                   num_processes: int | None, process_id: int | None) -> None:
  """With `distributed`, joins this process to a multi-process run (jax.distributed.initialize):
  the three PROCESS_FLAGS values together, or none of them (Slurm, Open MPI and Cloud TPU
  provide them). Raises FilteredNerfError naming the flags for an incomplete or bad set."""
  values = (coordinator_address, num_processes, process_id)
  given = [flag for flag, value in zip(PROCESS_FLAGS, values) if value is not None]
  if not distributed:
    if given:
      raise cli.flag_error(', '.join(given), 'needs --distributed')
    return
  if given and len(given) < len(PROCESS_FLAGS):
    missing = ' and '.join(f for f in PROCESS_FLAGS if f not in given)
    raise cli.flag_error(', '.join(given), f'needs {missing} too (or none of the three where '
                         'Slurm, Open MPI or Cloud TPU provide them)')
  if given and num_processes < 1:
    raise cli.flag_error('--num_processes', f'must be at least 1, got {num_processes}')
  if given and not 0 <= process_id < num_processes:
    raise cli.flag_error('--process_id', f'must be in [0, {num_processes}), got {process_id}')
  try:
    jax.distributed.initialize(coordinator_address, num_processes, process_id)
  except (ValueError, RuntimeError) as e:  # No cluster detected, coordinator unreachable, ...
    cause = ' '.join(str(e).split())
    if given:
      raise errors.FilteredNerfError(f'--distributed: {cause}') from e
    raise errors.FilteredNerfError(
        f'--distributed: no Slurm, Open MPI or Cloud TPU cluster found (jax: {cause}); give '
        f'{", ".join(PROCESS_FLAGS)}') from e


def check_processes_agree(resumed_step: int | None, checkpoint_dir: str) -> None:
  """On several processes, raises FilteredNerfError (in every one) unless they all see the same
  newest checkpoint (`resumed_step`, None for none) in `checkpoint_dir`: it must be one folder
  that every process shares, or they would resume different runs and wait on each other."""
  if jax.process_count() == 1:
    return
  steps = multihost_utils.process_allgather(np.int32(-1 if resumed_step is None else resumed_step))
  steps = [int(s) for s in np.asarray(steps).reshape(-1)]
  if len(set(steps)) > 1:
    seen = ', '.join(f'process {i}: {"none" if s < 0 else s}' for i, s in enumerate(steps))
    raise cli.flag_error('Config.checkpoint_dir', f'{checkpoint_dir}: the processes see '
                         f'different newest checkpoints ({seen}); it must be one folder '
                         'shared by every process')


def check_resumed_config(checkpoint_dir: str, step: int, config_text: str,
                         allow_change: bool, keep_old_config: bool = True) -> list[str]:
  """Raises FilteredNerfError where the run in `checkpoint_dir` (newest checkpoint `step`) was
  trained with another config than `config_text` (gin.config_str()), naming the bindings that
  differ; with `allow_change`, prints them instead and (with `keep_old_config`, which one
  process of several hosts has) keeps the old config.gin as config_until_step_<step>.gin. A run
  without config.gin is resumed with a warning. Returns the differences (allowed ones only)."""
  saved_path, saved, differences = configs.saved_config_differences(checkpoint_dir, config_text)
  if saved is None:
    print(f'warning: {saved_path} is missing: resuming step {step} without checking its config',
          file=sys.stderr)
    return []
  if not differences:
    return []
  if not allow_change:
    raise errors.FilteredNerfError(
        f'{saved_path}: the run there (checkpoint {step}) was trained with another config '
        f'(- that run, + this one):{configs.listing(differences)}\n'
        'Train into another directory (--gin_bindings="Config.checkpoint_dir = \'...\'"), '
        'or pass --allow_config_change to resume it anyway')
  print(f'warning: resuming checkpoint {step} with a changed config (- before, + now):'
        f'{configs.listing(differences)}', file=sys.stderr)
  if keep_old_config:
    cli.write_text_atomic(os.path.join(checkpoint_dir, f'config_until_step_{step}.gin'), saved)
  return differences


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
