"""Every config in configs/ (the GPU ones included, which no CPU run trains) parses strictly,
builds its model, and traces a training step and a render on a scene of its data format.

Tracing (jax.eval_shape) checks every binding, shape and filter path without compiling the
full-size networks; only the scene and the batch are shrunk.
"""

import glob
import os

import jax
import numpy as np
import pytest

from internal import cli
from internal import configs
from internal import train_utils

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHIPPED = sorted(os.path.relpath(p, REPO) for p in glob.glob(os.path.join(REPO, 'configs', '*.gin')))
# Options of the training run itself, not of the model: shrunk so the test takes seconds.
SHRUNK = ('Config.batch_size = 64', 'Config.factor = 1', 'Config.render_chunk_size = 64')


def test_every_config_is_covered():
  assert len(SHIPPED) >= 17 and {'configs/360.gin', 'configs/dof_360.gin'} <= set(SHIPPED)


@pytest.mark.parametrize('config_file', SHIPPED)
def test_shipped_config_traces_a_training_step_and_a_render(config_file, make_blender_scene,
                                                            make_colmap_scene):
  dataset_format = configs.load_config([config_file], ["Config.data_dir = '-'"]).dataset_format
  scene = make_colmap_scene() if dataset_format == 'colmap' else make_blender_scene()
  config = configs.load_config([config_file], [f"Config.data_dir = '{scene}'", *SHRUNK])
  split = cli.load_split(config, 'train')
  model = train_utils.construct_model(config, split)
  mesh = train_utils.make_mesh()
  state = jax.eval_shape(lambda: train_utils.create_train_state(model, config, mesh))
  batch = train_utils.RayBatcher(split, config.batch_size, config.seed, mesh)(0)
  new_state, stats = jax.eval_shape(train_utils.make_train_step(model, config, mesh), state,
                                    batch)
  assert stats['loss'].shape == ()
  assert jax.tree_util.tree_structure(new_state) == jax.tree_util.tree_structure(state)

  # A blurred render: every filter the model has, with parameters drawn from its prior.
  rays = jax.tree_util.tree_map(lambda x: x[:8], batch.rays)
  for index, kernel in enumerate(model.filters):
    rays = kernel.sample_params(jax.random.PRNGKey(index), rays)
  rendered = jax.eval_shape(lambda p, r: train_utils.make_render_fn(model, p)(r),
                            state.params, rays)
  assert rendered['rgb'].shape == (8, 3) and np.dtype(rendered['rgb'].dtype) == np.float32
