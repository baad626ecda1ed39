"""The experiment configuration (data, optimisation, logging) and strict gin parsing.

Model hyper-parameters are bound where they live (`Model.*`, `NerfMLP.*`, `PropMLP.*`); `Config`
holds what the training and rendering loops need. Unknown or misspelled bindings are errors.
"""

import ast
import dataclasses
import difflib
import inspect
import os
from typing import Sequence

import gin

from internal import errors

_REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@gin.configurable
@dataclasses.dataclass(frozen=True)
class Config:
  """What train.py, eval.py and render.py need besides the model.

  Attributes:
    dataset_format: 'blender' (transforms_*.json) or 'colmap' (images/ + sparse/0).
    data_dir: the scene folder.
    checkpoint_dir: where checkpoints, metrics.jsonl and renders go.
    background: sRGB background colour that RGBA images are composited over (and the model
      renders behind the far plane).
    factor: image downsampling factor.
    near, far: ray bounds in the dataset's world units (None: the dataset's scene.json or the
      loader's default).
    normalize_poses: recentre and scale the cameras into the unit cube (None: the format's
      default, on for COLMAP, off for Blender).
    batch_size: rays per training step, over all devices.
    view_sampling: how training rays are drawn: 'uniform' (every training pixel equally likely)
      or 'balanced' (a view by `camera_utils.view_balance_weights`, then a pixel of it: sparsely
      placed viewpoints get more rays than crowded ones).
    max_steps: length of training (and of the learning-rate schedule).
    lr_init, lr_final, lr_warmup_steps: log-linear decay from lr_init to lr_final, after a
      linear warm-up from 0.
    adam_beta1, adam_beta2, adam_eps: Adam's constants.
    grad_max_norm: clip the global gradient norm to this (0 disables).
    grid_lr_multiplier: grid tables (MLPs with `encoding = 'grid'`) learn at this times the
      schedule; the other weights at the schedule itself.
    data_loss: 'mse' (plain L2) or 'filtered_mle' (the filtered maximum-likelihood loss of
      DESIGN.md section 2, in linear RGB: what filtered models train with).
    data_loss_space: 'srgb' or 'linear': where the 'mse' loss is taken.
    all_sharp_fraction: fraction of training rays on which every filter of the model takes its
      identity parameters at once, on top of each filter's own `sharp_fraction`. With several
      filters their own sharp draws are independent and rarely coincide (configs/dof_motion.gin
      without it: 0.5 x 0.29, 14% of rays fully sharp); this raises that share and leaves the
      mix of the other rays as the priors draw it. 0 traces nothing.
    interlevel_loss_mult, distortion_loss_mult: weights of the proposal and distortion losses.
    distortion_loss_rays: 'all' or 'sharp': the rays the distortion loss applies to. It pulls a
      ray's weights together in depth, and a blurred ray past an out-of-focus occluder rightly
      has them apart (the occluder's share in front, what is behind it after); 'sharp' leaves
      blurred rays out of it (they count as zero in the mean).
    blur_target: what a blurred training ray x∘v is fitted to. 'pixel': the unperturbed
      training pixel gt(x), the filtered loss of DESIGN.md section 2 (its expectation over the
      kernel is the blurred photo). 'sharp_monte_carlo': the model's own sharp render averaged
      over `blur_target_samples` kernel draws around x∘v, without gradient (a teacher whose
      mean is the model's own sharp field's blur, not the photos', with less spread than one
      pixel); sharp rays keep their pixel. An experiment on the one-evaluation deficit
      (docs/depth_of_field.md); 'pixel' traces no teacher.
    blur_target_samples: kernel draws of the 'sharp_monte_carlo' target, each a full render.
    seed: seeds parameter init, ray batches and jitter (the same seed repeats a run exactly).
    print_every: steps between metrics lines (progress bar, metrics.jsonl).
    checkpoint_every: steps between checkpoints (one is also written at the end).
    eval_every: steps between test-set evaluations during training (0: never).
    max_checkpoints_to_keep: older checkpoints are deleted.
    checkpoint_step: the checkpoint that render.py, eval.py and the benchmarks load (None: the
      newest), to look at a run part-way through training; train.py always resumes from the
      newest and refuses a value.
    render_chunk_size: rays per rendering call; memory does not grow with image size.
  """
  dataset_format: str = 'blender'
  data_dir: str | None = None
  checkpoint_dir: str | None = None
  background: tuple[float, float, float] = (1.0, 1.0, 1.0)
  factor: int = 1
  near: float | None = None
  far: float | None = None
  normalize_poses: bool | None = None
  batch_size: int = 4096
  view_sampling: str = 'uniform'
  max_steps: int = 25000
  lr_init: float = 2e-3
  lr_final: float = 2e-5
  lr_warmup_steps: int = 512
  adam_beta1: float = 0.9
  adam_beta2: float = 0.999
  adam_eps: float = 1e-6
  grad_max_norm: float = 0.001
  grid_lr_multiplier: float = 1.0
  data_loss: str = 'mse'
  data_loss_space: str = 'srgb'
  all_sharp_fraction: float = 0.0
  interlevel_loss_mult: float = 1.0
  distortion_loss_mult: float = 0.01
  distortion_loss_rays: str = 'all'
  blur_target: str = 'pixel'
  blur_target_samples: int = 4
  seed: int = 0
  print_every: int = 100
  checkpoint_every: int = 5000
  eval_every: int = 0
  max_checkpoints_to_keep: int = 3
  checkpoint_step: int | None = None
  render_chunk_size: int = 4096


def parse_gin(gin_configs: list[str], gin_bindings: list[str]) -> None:
  """Parses config files, then bindings, strictly; errors name the file or binding at fault."""
  gin.clear_config()
  gin.add_config_file_search_path(_REPO_ROOT)  # So `include 'configs/...'` works from anywhere.
  sources = [(path, True) for path in gin_configs] + [(b, False) for b in gin_bindings]
  for source, is_file in sources:
    if is_file and not os.path.isfile(source):
      raise errors.FilteredNerfError(f'{source}: gin config file not found')
    try:
      if is_file:
        gin.parse_config_file(source, skip_unknown=False)
      else:
        gin.parse_config(source, skip_unknown=False)
    except Exception as e:  # gin raises ValueError, KeyError, SyntaxError, ... for bad input.
      what = source if is_file else f'--gin_bindings={source!r}'
      message = ' '.join(str(e).split())  # One line.
      raise errors.FilteredNerfError(f'{what}: {message}') from e


# Bindings that say where a run writes, how often it reports, which of its checkpoints is read
# and in what chunks it renders, not what it learns or what a step costs.
RUN_BOOKKEEPING = ('Config.checkpoint_dir', 'Config.eval_every', 'Config.checkpoint_every',
                   'Config.print_every', 'Config.max_checkpoints_to_keep',
                   'Config.checkpoint_step', 'Config.render_chunk_size')
# Bindings that shape training alone: a trained model renders the same under any value of them.
TRAINING_ONLY = (
    'Config.batch_size', 'Config.view_sampling', 'Config.max_steps', 'Config.lr_init',
    'Config.lr_final', 'Config.lr_warmup_steps', 'Config.adam_beta1', 'Config.adam_beta2',
    'Config.adam_eps', 'Config.grad_max_norm', 'Config.grid_lr_multiplier', 'Config.data_loss',
    'Config.data_loss_space', 'Config.all_sharp_fraction', 'Config.interlevel_loss_mult',
    'Config.distortion_loss_mult', 'Config.distortion_loss_rays', 'Config.blur_target',
    'Config.blur_target_samples', 'Config.seed',
    'Model.anneal_slope', 'Model.stop_level_grad', 'Model.single_jitter',
    'LensFilter.aperture_range', 'LensFilter.focus_range', 'LensFilter.sharp_fraction',
    'MotionFilter.sharp_fraction', 'MotionFilter.magnitude_range')
# The config a training run writes into its checkpoint_dir (train.py), as gin.config_str().
SAVED_CONFIG_NAME = 'config.gin'


def learning_bindings(config_text: str, ignore: Sequence[str] = RUN_BOOKKEEPING) -> list[str]:
  """The bindings of a gin config string (gin.config_str()) that decide what a run learns, one
  line each, in order: comments, blank lines, the `ignore` bindings (default RUN_BOOKKEEPING)
  and bindings that restate their parameter's default (`restates_default`) dropped, and a value
  that gin wrapped onto indented continuation lines joined back onto its binding's line."""
  bindings = []
  for line in config_text.splitlines():
    if not line.strip() or line.startswith('#'):
      continue
    if line[0].isspace() and bindings:  # A continuation (gin wraps long values).
      bindings[-1] = bindings[-1].removesuffix('\\').rstrip() + ' ' + line.strip()
    else:
      bindings.append(line.rstrip())
  return [b for b in bindings
          if b.split('=')[0].strip() not in ignore and not restates_default(b)]


def restates_default(binding: str) -> bool:
  """Whether a binding line 'Name.param = value' binds its parameter to the default it has in
  the code now, so that binding it or not makes the same run. Only literal values (numbers,
  strings, tuples, ...) of unscoped parameters of registered configurables count, and only of the
  default's own type (32.0 or True do not restate 32 or 1); anything else (a reference such as
  @LensFilter(), an unknown name) is taken as a real binding. The defaults are the code's now: a
  default changed since a run saved its config.gin (which holds explicit bindings only) would
  hide that run's difference."""
  name, _, value = binding.partition('=')
  selector, _, parameter = name.strip().rpartition('.')
  try:
    default = inspect.signature(gin.get_configurable(selector)).parameters[parameter].default
    return (default is not inspect.Parameter.empty
            and repr(ast.literal_eval(value.strip())) == repr(default))
  except (ValueError, KeyError, TypeError, SyntaxError):  # Not a literal default we can compare.
    return False


def config_differences(before: str, after: str, ignore: Sequence[str] = RUN_BOOKKEEPING
                       ) -> list[str]:
  """The binding lines only in `before` ('- ' prefixed) or only in `after` ('+ '), both gin
  config strings compared by learning_bindings (with `ignore`); empty when they learn the same
  (for `ignore` = RUN_BOOKKEEPING + TRAINING_ONLY: when their models render the same)."""
  diff = difflib.ndiff(learning_bindings(before, ignore), learning_bindings(after, ignore))
  return [line.rstrip() for line in diff if line[:2] in ('- ', '+ ')]


def listing(differences: Sequence[str]) -> str:
  """config_differences as the indented lines every message that names them shows."""
  return ''.join('\n  ' + line for line in differences)


def saved_config_differences(checkpoint_dir: str, config_text: str,
                             ignore: Sequence[str] = RUN_BOOKKEEPING
                             ) -> tuple[str, str | None, list[str]]:
  """How the config a run was trained with differs from `config_text` (gin.config_str()).

  Returns:
    (path of checkpoint_dir's SAVED_CONFIG_NAME, its text or None where it is missing,
    config_differences(that text, config_text, ignore): '- ' lines the run's, '+ ' lines
    config_text's).
  """
  path = os.path.join(checkpoint_dir, SAVED_CONFIG_NAME)
  if not os.path.isfile(path):
    return path, None, []
  with open(path) as f:
    saved = f.read()
  return path, saved, config_differences(saved, config_text, ignore)


def load_config(gin_configs: list[str], gin_bindings: list[str]) -> Config:
  """Parses gin and returns the bound Config, checking the values that must make sense."""
  parse_gin(gin_configs, gin_bindings)
  config = Config()
  _validate(config)
  return config


def _validate(config: Config) -> None:
  def fail(field, problem):
    raise errors.FilteredNerfError(f'Config.{field}: {problem}')

  if config.data_dir is None:
    fail('data_dir', 'not set (bind it with --gin_bindings="Config.data_dir = \'...\'")')
  if config.dataset_format not in ('blender', 'colmap'):
    fail('dataset_format', f'{config.dataset_format!r} is not "blender" or "colmap"')
  for field in ('batch_size', 'max_steps', 'print_every', 'checkpoint_every', 'factor',
                'render_chunk_size', 'max_checkpoints_to_keep'):
    if getattr(config, field) <= 0:
      fail(field, f'must be positive, got {getattr(config, field)}')
  step = config.checkpoint_step
  if step is not None and not (isinstance(step, int) and not isinstance(step, bool)
                               and step >= 0):
    fail('checkpoint_step', f'must be a step (an integer >= 0) or None, got {step!r}')
  if not (config.lr_init > 0 and config.lr_final > 0):
    fail('lr_init', 'learning rates must be positive')
  if not config.grid_lr_multiplier > 0:
    fail('grid_lr_multiplier', f'must be positive, got {config.grid_lr_multiplier}')
  if config.data_loss not in ('mse', 'filtered_mle'):
    fail('data_loss', f'{config.data_loss!r} is not "mse" or "filtered_mle"')
  if config.distortion_loss_rays not in ('all', 'sharp'):
    fail('distortion_loss_rays', f'{config.distortion_loss_rays!r} is not "all" or "sharp"')
  if config.blur_target not in ('pixel', 'sharp_monte_carlo'):
    fail('blur_target', f'{config.blur_target!r} is not "pixel" or "sharp_monte_carlo"')
  if config.blur_target_samples <= 0:
    fail('blur_target_samples', f'must be positive, got {config.blur_target_samples}')
  if config.view_sampling not in ('uniform', 'balanced'):
    fail('view_sampling', f'{config.view_sampling!r} is not "uniform" or "balanced"')
  if config.data_loss_space not in ('srgb', 'linear'):
    fail('data_loss_space', f'{config.data_loss_space!r} is not "srgb" or "linear"')
  if not 0 <= config.all_sharp_fraction < 1:
    fail('all_sharp_fraction', f'must be in [0, 1), got {config.all_sharp_fraction}')
  if len(config.background) != 3:
    fail('background', f'needs 3 values, got {config.background!r}')
