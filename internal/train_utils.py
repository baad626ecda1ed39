"""Training: optimiser and schedule, ray batches, the data-parallel train step.

Data parallelism uses `jax.sharding`: a 1-D mesh over all devices with axis 'data'; ray batches
are split along it, parameters and optimiser state are replicated, and XLA inserts the gradient
all-reduce. Multi-host runs use the same code after `jax.distributed.initialize()`.
"""

import functools
from typing import Any, Callable

import flax
import gin
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from internal import camera_utils
from internal import configs
from internal import datasets
from internal import errors
from internal import filters as filters_lib
from internal import grid_encoding
from internal import image
from internal import losses
from internal import models


@flax.struct.dataclass
class Batch:
  """Training rays and their target colours (linear RGB). Leaves [B, ...]."""
  rays: camera_utils.Rays
  rgb: jax.Array


@flax.struct.dataclass
class TrainState:
  """Everything a checkpoint holds: resuming from it continues the run exactly."""
  step: jax.Array            # [] int32, steps taken (skipped ones included)
  params: Any
  opt_state: Any
  skipped_steps: jax.Array   # [] int32, steps whose loss or gradients were not finite


def learning_rate_schedule(config: configs.Config) -> Callable[[jax.Array], jax.Array]:
  """Linear warm-up from 0 over lr_warmup_steps, times log-linear decay lr_init -> lr_final."""
  def schedule(step):
    progress = jnp.clip(step / config.max_steps, 0, 1)
    decayed = jnp.exp(
        jnp.log(config.lr_init) * (1 - progress) + jnp.log(config.lr_final) * progress)
    warmup = jnp.clip(step / max(1, config.lr_warmup_steps), 0, 1)
    return decayed * warmup
  return schedule


def param_labels(params) -> Any:
  """The optimiser group of every parameter: 'grid' for grid tables, 'frozen' for a grid's box
  (never trained), 'mlp' for the rest."""
  def label(path, _):
    keys = [getattr(k, 'key', None) for k in path]
    if 'grid' not in keys:
      return 'mlp'
    return 'frozen' if keys[-1] == 'box' else 'grid'
  return jax.tree_util.tree_map_with_path(label, params)


def create_optimizer(config: configs.Config, params=None) -> optax.GradientTransformation:
  """Adam on the schedule, after global-norm gradient clipping (if enabled).

  When `params` hold grid tables (decided from the tree's structure, at trace time), the tables
  get their own Adam at `config.grid_lr_multiplier` times the schedule (no weight decay) and the
  grids' boxes stay fixed; otherwise (IPE models) the optimiser is the plain Adam.
  """
  schedule = learning_rate_schedule(config)
  adam = lambda lr: optax.adam(lr, b1=config.adam_beta1, b2=config.adam_beta2,
                               eps=config.adam_eps)
  optimizer = adam(schedule)
  labels = None if params is None else param_labels(params)
  if labels is not None and 'grid' in jax.tree_util.tree_leaves(labels):
    grid_schedule = lambda step: config.grid_lr_multiplier * schedule(step)
    optimizer = optax.multi_transform(
        {'mlp': optimizer, 'grid': adam(grid_schedule), 'frozen': optax.set_to_zero()}, labels)
  if config.grad_max_norm > 0:
    return optax.chain(optax.clip_by_global_norm(config.grad_max_norm), optimizer)
  return optimizer


def make_mesh(devices: list[jax.Device] | None = None) -> Mesh:
  """A 1-D mesh, axis 'data', over `devices` (default: every device of every host)."""
  return Mesh(np.array(jax.devices() if devices is None else devices), ('data',))


def create_train_state(model: models.Model, config: configs.Config, mesh: Mesh) -> TrainState:
  """Initialises parameters and optimiser state from config.seed, replicated over the mesh."""
  init_rng = jax.random.PRNGKey(config.seed)
  params = jax.jit(lambda r, x: model.init(r, None, x, 1.0))(
      init_rng, example_rays(1, model))['params']
  state = TrainState(step=jnp.zeros((), jnp.int32), params=params,
                     opt_state=create_optimizer(config, params).init(params),
                     skipped_steps=jnp.zeros((), jnp.int32))
  return jax.device_put(state, NamedSharding(mesh, PartitionSpec()))


class RayBatcher:
  """Random training rays, drawn on the host from the training pixels.

  `view_weights` None: uniformly over all pixels. Otherwise [N] probabilities of the N views
  (`camera_utils.view_balance_weights`): a view is drawn by them, then a pixel of it uniformly.
  The batch for a step depends only on (seed, step), so a resumed run sees the same batches as
  an uninterrupted one.
  """

  def __init__(self, split: datasets.SceneSplit, batch_size: int, seed: int, mesh: Mesh,
               view_weights: np.ndarray | None = None):
    if batch_size % mesh.size:
      raise errors.FilteredNerfError(
          f'Config.batch_size: {batch_size} is not divisible by the {mesh.size} devices')
    rays = split.all_rays()
    num_pixels = split.images.shape[0] * split.height * split.width
    leading = rays.origins.ndim - 1  # [N, H, W] -> [N*H*W], keeping each leaf's trailing dims.
    self._rays = jax.tree_util.tree_map(
        lambda x: np.asarray(x).reshape((num_pixels,) + x.shape[leading:]), rays)
    self._rgb = split.images.reshape(num_pixels, 3)
    self._batch_size, self._seed = batch_size, seed
    self._sharding = NamedSharding(mesh, PartitionSpec('data'))
    self._pixels_per_view = split.height * split.width
    self._view_weights = None if view_weights is None else np.asarray(view_weights, np.float64)
    if self._view_weights is not None and self._view_weights.shape != (len(split.names),):
      raise ValueError(f'view_weights: shape {self._view_weights.shape}, want '
                       f'({len(split.names)},), one per view')

  def __call__(self, step: int) -> Batch:
    rng = np.random.default_rng([self._seed, step])
    if self._view_weights is None:
      idx = rng.integers(0, self._rgb.shape[0], self._batch_size)
    else:
      views = rng.choice(len(self._view_weights), self._batch_size, p=self._view_weights)
      idx = views * self._pixels_per_view + rng.integers(0, self._pixels_per_view,
                                                         self._batch_size)
    # Each process gathers only the rows of its own devices' shards (the same indices on every
    # process): no host copy of the whole batch, no cross-process check that the copies agree.
    def shard(rows: np.ndarray) -> jax.Array:
      return jax.make_array_from_callback((self._batch_size,) + rows.shape[1:], self._sharding,
                                          lambda index: rows[idx[index[0]]])
    return Batch(rays=jax.tree_util.tree_map(shard, self._rays), rgb=shard(self._rgb))


def _all_finite(tree) -> jax.Array:
  leaves = jax.tree_util.tree_leaves(tree)
  return jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves]))


def apply_filter_kernels(model: models.Model, rng: jax.Array, rays: camera_utils.Rays,
                         all_sharp_fraction: float = 0.0) -> camera_utils.Rays:
  """Training rays x∘v: per ray, each filter's parameters from its prior, then a kernel sample.

  A fraction `all_sharp_fraction` of the rays (`Config.all_sharp_fraction`) gets every filter's
  identity parameters instead, whatever the priors drew. A filter whose prior is always sharp
  (`sharp_fraction` >= 1) is left at its identity when tracing: no parameters on the rays, so
  none of its blur is traced (models.Model).
  """
  key_params, key_perturb = jax.random.split(rng)
  blurring = []
  for i, f in enumerate(model.filters):
    if f.sharp_fraction < 1:
      rays = f.sample_params(jax.random.fold_in(key_params, i), rays)
      blurring.append(f)
  if blurring and all_sharp_fraction > 0:
    key_sharp = jax.random.fold_in(key_params, len(model.filters))
    sharp = jax.random.uniform(key_sharp, rays.near.shape) < all_sharp_fraction  # [R, 1].
    for f in blurring:
      identity = getattr(f.identity_params(rays), f.field)
      rays = rays.replace(**{f.field: jnp.where(sharp, identity, getattr(rays, f.field))})
  return filters_lib.perturb_in_order(tuple(blurring), key_perturb, rays)


def sharp_rays(model: models.Model, rays: camera_utils.Rays) -> jax.Array | None:
  """[R] bool: the rays at which every filter of the model is at its identity (no blur); None
  when all are (no filter carries parameters: every ray is sharp)."""
  sharp = None
  # identity_params keeps what does not blur (the lens's focus depth) and zeroes what does, so
  # a ray is sharp exactly where its parameters equal their own identity.
  for f in model.filters:
    params = getattr(rays, f.field)
    if params is None:
      continue
    at_identity = jnp.all(params == getattr(f.identity_params(rays), f.field), axis=-1)
    sharp = at_identity if sharp is None else sharp & at_identity
  return sharp


def data_loss(config: configs.Config, rendered: jax.Array, target: jax.Array) -> jax.Array:
  if config.data_loss == 'filtered_mle':
    return losses.filtered_mle_loss(rendered, target)
  return losses.rgb_loss(rendered, target, config.data_loss_space)


@flax.struct.dataclass
class TeacherRays:
  """The 'sharp_monte_carlo' target's rays: `blur_target_samples` sets of sharp rays (no
  filter parameters), each one draw of every kernel around the blurred rays, and one render
  key per set."""
  rays: tuple[camera_utils.Rays, ...]
  render_keys: tuple[jax.Array, ...]


@flax.struct.dataclass
class TrainingRays:
  """The rays one training step renders, drawn from its key before its update program.

  rays: x∘v, the batch's rays moved by the filters' kernels and carrying their parameters.
  render_key: the key of their render's samples (jitter, proposal resampling).
  teacher: for Config.blur_target = 'sharp_monte_carlo', the sharp kernel draws around `rays`
    and their render keys (TeacherRays); else None.
  """
  rays: camera_utils.Rays
  render_key: jax.Array
  teacher: TeacherRays | None


def draw_training_rays(model: models.Model, config: configs.Config, rng: jax.Array,
                       batch_rays: camera_utils.Rays) -> TrainingRays:
  """The step's rays and render keys, all from its key `rng`: the kernel draws x∘v and, with
  the teacher target, the sharp kernel draws around them (teacher_kernel_rays)."""
  key_kernel, key_render = jax.random.split(rng)
  rays = apply_filter_kernels(model, key_kernel, batch_rays, config.all_sharp_fraction)
  teacher = None
  if config.blur_target == 'sharp_monte_carlo':
    teacher = teacher_kernel_rays(model, config.blur_target_samples,
                                  jax.random.fold_in(rng, 1), rays)
  return TrainingRays(rays=rays, render_key=key_render, teacher=teacher)


def compute_loss(params, model: models.Model, config: configs.Config, batch: Batch,
                 drawn: TrainingRays, train_frac: jax.Array
                 ) -> tuple[jax.Array, dict[str, jax.Array]]:
  """The total training loss and its parts, rendering the step's rays `drawn`
  (draw_training_rays) against the batch's pixels."""
  rays = drawn.rays
  renderings = model.apply({'params': params}, drawn.render_key, rays, train_frac)
  target = batch.rgb
  if drawn.teacher is not None:
    target = sharp_monte_carlo_target(params, model, rays, drawn.teacher, batch.rgb,
                                      train_frac)
  data = data_loss(config, renderings[-1]['rgb'], target)
  interlevel = losses.interlevel_loss(renderings)
  distortion = losses.distortion_loss(
      renderings, sharp_rays(model, rays) if config.distortion_loss_rays == 'sharp' else None)
  loss = (data + config.interlevel_loss_mult * interlevel
          + config.distortion_loss_mult * distortion)
  srgb_mse = jnp.mean((image.linear_to_srgb(jnp.clip(renderings[-1]['rgb'], 0, 1))
                       - image.linear_to_srgb(batch.rgb))**2)
  return loss, {'loss': loss, 'data_loss': data, 'interlevel_loss': interlevel,
                'distortion_loss': distortion, 'psnr': image.mse_to_psnr(srgb_mse)}


def teacher_kernel_rays(model: models.Model, num_samples: int, rng: jax.Array,
                        rays: camera_utils.Rays) -> TeacherRays | None:
  """`num_samples` sets of sharp rays, each one draw of every kernel whose parameters `rays`
  carry (sharp_kernel_sample), and their render keys, all from `rng`; None when no filter
  carries parameters (nothing is blurred)."""
  kernel_filters = tuple(f for f in model.filters if getattr(rays, f.field) is not None)
  if not kernel_filters:
    return None
  return TeacherRays(
      rays=tuple(sharp_kernel_sample(model, kernel_filters, jax.random.fold_in(rng, 2 * k + 1),
                                     rays) for k in range(num_samples)),
      render_keys=tuple(jax.random.fold_in(rng, 2 * k) for k in range(num_samples)))


def sharp_monte_carlo_target(params, model: models.Model, rays: camera_utils.Rays,
                             teacher: TeacherRays, pixels: jax.Array, train_frac: jax.Array
                             ) -> jax.Array:
  """[R, 3] the 'sharp_monte_carlo' blur target (Config.blur_target): for each blurred ray of
  `rays` (x∘v, carrying its filters' parameters), the mean of the model's sharp renders of the
  `teacher` rays drawn around it (teacher_kernel_rays), with no gradient; sharp rays keep
  `pixels` [R, 3]."""
  frozen = jax.lax.stop_gradient(params)
  renders = [model.apply({'params': frozen}, key, moved, train_frac)[-1]['rgb']
             for moved, key in zip(teacher.rays, teacher.render_keys)]
  mean = sum(renders) / len(renders)
  return jnp.where(sharp_rays(model, rays)[:, None], pixels, mean)


class TrainStep:
  """The train step (state, batch) -> (state, stats), as two jitted programs: `draw` (step,
  batch rays) -> TrainingRays, then `update` (state, batch, TrainingRays) -> (state, stats),
  which donates the state.

  Two programs, not one: in one, XLA on CPU rendered the rays it had computed itself slower
  than rays given it as input (an optimization barrier between did not help), as the Monte
  Carlo render found (_compiled_sharp_perturbation). configs/dof_grid.gin's train.py, one
  program against two, alternating 100 s runs, 2 rounds: 15.44 / 17.51 against 17.96 / 21.89
  steps/s; with the 'sharp_monte_carlo' target's 4 renders 2.95 / 3.27 against 7.27 / 8.71.

  A step whose loss or gradients are not finite leaves parameters and optimiser state as they
  were and counts itself in `skipped_steps`.
  """

  def __init__(self, model: models.Model, config: configs.Config, mesh: Mesh):
    replicated = NamedSharding(mesh, PartitionSpec())

    def draw(step: jax.Array, batch_rays: camera_utils.Rays) -> TrainingRays:
      step_key = jax.random.fold_in(jax.random.PRNGKey(config.seed), step)
      return draw_training_rays(model, config, step_key, batch_rays)

    def update(state: TrainState, batch: Batch, drawn: TrainingRays
               ) -> tuple[TrainState, dict[str, jax.Array]]:
      optimizer = create_optimizer(config, state.params)  # Its groups follow the param tree.
      train_frac = state.step / config.max_steps
      grad_fn = jax.value_and_grad(compute_loss, has_aux=True)
      (loss, stats), grads = grad_fn(state.params, model, config, batch, drawn, train_frac)
      updates, new_opt_state = optimizer.update(grads, state.opt_state, state.params)
      new_params = optax.apply_updates(state.params, updates)
      finite = jnp.isfinite(loss) & _all_finite(grads)
      keep = lambda new, old: jax.tree_util.tree_map(lambda n, o: jnp.where(finite, n, o),
                                                     new, old)
      new_state = TrainState(
          step=state.step + 1,
          params=keep(new_params, state.params),
          opt_state=keep(new_opt_state, state.opt_state),
          skipped_steps=state.skipped_steps + (~finite).astype(jnp.int32))
      stats = dict(stats, grad_norm=optax.global_norm(grads),
                   learning_rate=learning_rate_schedule(config)(state.step),
                   finite=finite)
      return new_state, stats

    self.draw = jax.jit(draw)
    self.update = jax.jit(update, out_shardings=(replicated, replicated), donate_argnums=(0,))

  def __call__(self, state: TrainState, batch: Batch) -> tuple[TrainState, dict[str, jax.Array]]:
    return self.update(state, batch, self.draw(state.step, batch.rays))


def make_render_fn(model: models.Model, params) -> Callable[[camera_utils.Rays], dict]:
  """Deterministic rendering of a chunk of rays, one evaluation per pixel: NeRF-level rgb,
  depth and acc. Filter parameters are read from the rays; rays that carry none for a filter
  are rendered with its identity (sharp) parameters, and none of its blur is traced."""
  return functools.partial(compiled_render(model), params)


def _cached_per_gin_config(build: Callable) -> Callable:
  """`build(*args)` (hashable args) cached per args and gin configuration, at most 16 kept (they
  hold compiled programs); `.cache_clear()` forgets them. The gin configuration is part of the
  key because the bindings of a model's submodules (e.g. `NerfMLP.grid_pattern_copies`) are
  read when the model is traced and are no fields of the Model: keyed on the model alone, a
  binding changed within a process silently reused the first trace."""
  cache = functools.lru_cache(maxsize=16)(lambda gin_config, *args: build(*args))

  @functools.wraps(build)
  def cached(*args):
    return cache(gin.config_str(), *args)
  cached.cache_clear = cache.cache_clear
  return cached


@_cached_per_gin_config
def compiled_render(model: models.Model) -> Callable:
  """The jitted (params, rays) -> one-evaluation render of `make_render_fn`, one per model and
  gin configuration (params an argument, not a constant baked into the program): every render
  function of a model, whatever its params, shares the compilation. `.lower(params, rays)`
  gives XLA's view of it (benchmarks/cost_of_features.py)."""
  return jax.jit(functools.partial(_render_once, model))


def _render_once(model: models.Model, params, rays: camera_utils.Rays) -> dict:
  """One evaluation per ray (filters without parameters on the rays at their identity)."""
  out = model.apply({'params': params}, None, rays, 1.0)[-1]
  return {k: out[k] for k in ('rgb', 'depth', 'acc')}


def _weighted_parts_render_fn(model: models.Model, params, part: Callable, part_args: list,
                              weights) -> Callable[[camera_utils.Rays], dict]:
  """Renders `part(rays, arg)` for each arg in one evaluation each and averages the outputs
  (rgb in linear RGB, depth, acc) with `weights` (sum 1). As for Monte Carlo, each part's rays
  are made by a jitted program of their own (one compilation for every arg) and rendered by the
  model's shared render (`compiled_render`), which the one-evaluation render of such rays
  compiles too."""
  move = jax.jit(part)
  render = compiled_render(model)

  def render_fn(rays):
    outs = [render(params, move(rays, arg)) for arg in part_args]
    return jax.tree_util.tree_map(
        lambda *xs: sum(float(w) * x for w, x in zip(weights, xs)), *outs)
  return render_fn


def make_exposure_parts_render_fn(
    model: models.Model, params, num_parts: int) -> Callable[[camera_utils.Rays], dict]:
  """Motion blur in `num_parts` evaluations per pixel: the exposure split into equal parts
  (`filters.exposure_part`), each rendered in one evaluation with its own, 1 / K as long, blur,
  and averaged in linear RGB (depth and acc too). K = 1 is `make_render_fn`; as K grows it
  tends to Monte Carlo over the exposure with K strata, each stratum pre-blurred by the model.
  Rays must carry `motion`; the model must have a motion filter."""
  if not any(isinstance(f, filters_lib.MotionFilter) for f in model.filters):
    raise errors.FilteredNerfError(
        'exposure parts: the model has no MotionFilter (Model.filters = '
        f'{[type(f).__name__ for f in model.filters]})')
  if num_parts < 1:
    raise errors.FilteredNerfError(f'exposure parts: need at least 1, got {num_parts}')
  part = lambda rays, index: filters_lib.exposure_part(rays, index, num_parts)
  return _weighted_parts_render_fn(model, params, part,
                                   [jnp.float32(k) for k in range(num_parts)],
                                   [1 / num_parts] * num_parts)


def make_aperture_parts_render_fn(
    model: models.Model, params, num_parts: int) -> Callable[[camera_utils.Rays], dict]:
  """Depth of field in `num_parts` (1, 4 or 9) evaluations per pixel: the Gaussian aperture as
  a mixture of narrower ones (`filters.aperture_parts`), each rendered in one evaluation from
  its lens point with its own, narrower, blur, and averaged with the quadrature weights. K = 1
  is `make_render_fn`. Rays must carry `lens`; the model must have a Gaussian-aperture lens
  filter (a disk is no mixture of smaller disks)."""
  lenses = [f for f in model.filters if isinstance(f, filters_lib.LensFilter)]
  if not lenses:
    raise errors.FilteredNerfError(
        'aperture parts: the model has no LensFilter (Model.filters = '
        f'{[type(f).__name__ for f in model.filters]})')
  if lenses[0].aperture_shape != 'gaussian':
    raise errors.FilteredNerfError(
        f'aperture parts: need LensFilter.aperture_shape = "gaussian", got '
        f'{lenses[0].aperture_shape!r} (a disk is no mixture of smaller disks)')
  parts = filters_lib.aperture_parts(num_parts)
  part = lambda rays, node: filters_lib.aperture_part(rays, node, parts.centre_share)
  return _weighted_parts_render_fn(model, params, part, [jnp.asarray(n) for n in parts.nodes],
                                   parts.weights)


def make_monte_carlo_render_fn(
    model: models.Model, params, kernel_filters: tuple, num_samples: int, seed: int = 0
) -> Callable[[camera_utils.Rays], dict]:
  """The Monte Carlo baseline: the mean over `num_samples` kernel samples of sharp renders.

  Each sample moves every ray by each of `kernel_filters` (with the parameters the rays carry),
  then renders it with the model's filters at their identity (the sharp model); rgb is averaged
  in linear RGB, depth and acc too. The samples of a chunk are drawn from `seed` and the
  chunk's rays (`rays_digest`): chunks do not share lens points or exposure times, and the same
  rays give the same render however often, or after whatever else, they are rendered.
  """
  move = _compiled_sharp_perturbation(model, tuple(kernel_filters))
  render = compiled_render(model)

  def render_fn(rays):
    key = jax.random.fold_in(jax.random.PRNGKey(seed), rays_digest(rays.origins, rays.directions))
    outs = [render(params, move(jax.random.fold_in(key, k), rays)) for k in range(num_samples)]
    return jax.tree_util.tree_map(lambda *xs: sum(xs) / num_samples, *outs)
  return render_fn


@jax.jit
def rays_digest(origins: jax.Array, directions: jax.Array) -> jax.Array:
  """A uint32 of the rays' float32 bits (origins and directions [..., 3]), each position
  weighted by its own odd multiplier: equal for equal rays, and almost surely different for
  different ones (a change of one bit of one ray changes it)."""
  bits = jax.lax.bitcast_convert_type(
      jnp.concatenate([origins, directions], -1).astype(jnp.float32), jnp.uint32).ravel()
  weights = jnp.arange(bits.size, dtype=jnp.uint32) * jnp.uint32(2) + jnp.uint32(2654435761)
  return jnp.sum(bits * weights, dtype=jnp.uint32)


def clear_compiled_renders() -> None:
  """Forgets the shared compilations of render functions (the next call of each traces anew)."""
  compiled_render.cache_clear()
  _compiled_sharp_perturbation.cache_clear()


@_cached_per_gin_config
def _compiled_sharp_perturbation(model: models.Model, kernel_filters: tuple) -> Callable:
  """(key, rays) -> the rays moved by one draw of each kernel filter, without the model's
  filter parameters (so they render sharp), jit-compiled once per model, kernel and gin
  configuration (as `compiled_render` is, for the same reason).

  A program apart from the render's: compiled into one program with it, XLA on CPU made each
  depth-of-field sample take 1.38x the render of the same moved rays (timed alternately, 7
  rounds), the perturbation itself taking 1.7 ms of it."""
  return jax.jit(functools.partial(sharp_kernel_sample, model, kernel_filters))


def sharp_kernel_sample(model: models.Model, kernel_filters: tuple, key: jax.Array,
                        rays: camera_utils.Rays) -> camera_utils.Rays:
  """The rays moved by one draw of each of `kernel_filters` (with the parameters the rays
  carry), stripped of every filter parameter of the model: rendered, they are one Monte Carlo
  sample of the blur, through the sharp model."""
  rays = filters_lib.perturb_in_order(kernel_filters, key, rays)
  return rays.replace(**{f.field: None for f in model.filters})


def construct_model(config: configs.Config, split: datasets.SceneSplit) -> models.Model:
  """The gin-configured model, compositing over the config's background, with its filters
  bound to the split's depth range and scale, and (bounded scenes, unless `Model.grid_box` is
  bound) the box of the split's ray frustums for grid encodings.

  The box only initialises a grid: a trained model keeps the box it was trained with, whatever
  split it is later constructed with."""
  model = models.Model(background=tuple(config.background))
  model = model.clone(filters=filters_lib.bind_to_scene(
      model.filters, split.near, split.far, split.world_scale))
  if model.grid_box is None and not model.contract_scene:
    model = model.clone(grid_box=scene_grid_box(split))
  return model


def scene_grid_box(split: datasets.SceneSplit) -> tuple:
  """The box of every point between near and far on the split's pixel rays (from each view's
  border pixels, which bound its frustum), padded by 5% on each side."""
  border = lambda x: np.concatenate([x[0], x[-1], x[:, 0], x[:, -1]])
  origins, directions = [], []
  for i in range(len(split.names)):
    rays = split.rays(i)
    origins.append(border(np.asarray(rays.origins)))
    directions.append(border(np.asarray(rays.directions)))
  box = grid_encoding.frustum_box(np.concatenate(origins), np.concatenate(directions),
                                  split.near, split.far)
  return tuple(tuple(float(v) for v in corner) for corner in box)


def example_rays(num_rays: int, model: models.Model) -> camera_utils.Rays:
  """Dummy rays with the leaf shapes of a batch (filter parameters included), for init."""
  ones = lambda d: jnp.ones((num_rays, d), jnp.float32)
  rays = camera_utils.Rays(
      origins=ones(3), directions=ones(3), viewdirs=ones(3) / np.sqrt(3), radii=ones(1) * 1e-3,
      near=ones(1), far=ones(1) * 2, cam_rotation=jnp.broadcast_to(jnp.eye(3), (num_rays, 3, 3)))
  for f in model.filters:
    rays = f.identity_params(rays)
  return rays
