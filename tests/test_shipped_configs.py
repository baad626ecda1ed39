"""Every config in configs/ (the GPU ones included, which no CPU run trains) parses strictly,
has the filters its name promises, builds its model, and traces a training step and every
render path (one evaluation, Monte Carlo, exposure and aperture parts) on a scene of its data
format; and the README lists every config file.

Tracing (jax.eval_shape) checks every binding, shape and filter path without compiling the
full-size networks. Only the run's sizes are shrunk (`SHRUNK`: batch, image downsampling, render
chunk), so the configs' own batch sizes and 360.gin's `factor = 4` are not exercised here.
"""

import glob
import os

import jax
import numpy as np
import pytest

from internal import cli
from internal import configs
from internal import filters
from internal import train_utils

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = sorted(os.path.relpath(p, REPO)
                 for p in glob.glob(os.path.join(REPO, 'configs', '*.gin')))
FRAGMENTS = sorted(os.path.relpath(p, REPO)
                   for p in glob.glob(os.path.join(REPO, 'configs', 'filters', '*.gin')))
SHRUNK = ('Config.batch_size = 64', 'Config.factor = 1', 'Config.render_chunk_size = 64')


def expected_filters(config_file: str) -> set[type]:
  """The filters a config's name promises: dof -> a lens, motion -> camera motion."""
  name = os.path.basename(config_file)
  return ({filters.LensFilter} if 'dof' in name else set()) | (
      {filters.MotionFilter} if 'motion' in name else set())


def test_the_readme_names_every_config_file():
  readme = open(os.path.join(REPO, 'README.md')).read()
  missing = [path for path in SHIPPED if os.path.basename(path) not in readme] + [
      path for path in FRAGMENTS if os.path.relpath(path, 'configs') not in readme]
  assert SHIPPED and FRAGMENTS and not missing


@pytest.mark.parametrize('config_file', SHIPPED)
def test_shipped_config_traces_a_training_step_and_its_renders(config_file, make_blender_scene,
                                                               make_colmap_scene):
  dataset_format = configs.load_config([config_file], ["Config.data_dir = '-'"]).dataset_format
  scene = make_colmap_scene() if dataset_format == 'colmap' else make_blender_scene()
  config = configs.load_config([config_file], [f"Config.data_dir = '{scene}'", *SHRUNK])
  split = cli.load_split(config, 'train')
  model = train_utils.construct_model(config, split)
  assert {type(f) for f in model.filters} == expected_filters(config_file)
  mesh = train_utils.make_mesh()
  state = jax.eval_shape(lambda: train_utils.create_train_state(model, config, mesh))
  batch = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)(0)
  new_state, stats = jax.eval_shape(train_utils.TrainStep(model, config, mesh), state,
                                    batch)
  assert stats['loss'].shape == ()
  assert jax.tree_util.tree_structure(new_state) == jax.tree_util.tree_structure(state)

  # Blurred renders: every filter the model has, with parameters drawn from its prior.
  rays = jax.tree_util.tree_map(lambda x: x[:8], batch.rays)
  for index, kernel in enumerate(model.filters):
    rays = kernel.sample_params(jax.random.PRNGKey(index), rays)
  render_fns = {'one evaluation': lambda p: train_utils.make_render_fn(model, p)}
  if model.filters:
    render_fns['monte carlo'] = lambda p: train_utils.make_monte_carlo_render_fn(
        model, p, model.filters, 2)
  if filters.MotionFilter in expected_filters(config_file):
    render_fns['exposure parts'] = lambda p: train_utils.make_exposure_parts_render_fn(
        model, p, 2)
  if any(isinstance(f, filters.LensFilter) and f.aperture_shape == 'gaussian'
         for f in model.filters):
    render_fns['aperture parts'] = lambda p: train_utils.make_aperture_parts_render_fn(
        model, p, 4)
  for name, make_fn in render_fns.items():
    rendered = jax.eval_shape(lambda p, r: make_fn(p)(r), state.params, rays)
    assert rendered['rgb'].shape == (8, 3), name
    assert np.dtype(rendered['rgb'].dtype) == np.float32, name
