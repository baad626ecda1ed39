"""Strict gin parsing: unknown or misspelled bindings are errors that name them."""

import dataclasses

import pytest

from internal import configs
from internal import errors
from internal import filters
from internal import models  # Also registers Model, NerfMLP and PropMLP with gin.


def test_cpu_config_parses_and_binds_config_fields():
  config = configs.load_config(['configs/cpu.gin'], ['Config.max_steps = 7'])
  assert config.max_steps == 7 and config.batch_size == 256
  assert config.data_dir == 'data/stilllife'


@pytest.mark.parametrize('binding,named', [
    ('Config.max_stepz = 3', 'max_stepz'),
    ('Modle.num_levels = 2', 'Modle'),
    ('NerfMLP.net_widht = 3', 'net_widht'),
    ('Config.max_steps = ', 'Config.max_steps'),
])
def test_bad_binding_is_an_error_naming_it(binding, named):
  with pytest.raises(errors.FilteredNerfError) as info:
    configs.load_config(['configs/cpu.gin'], [binding])
  message = str(info.value)
  assert named in message and '\n' not in message


def test_missing_config_file_is_named(tmp_path):
  missing = str(tmp_path / 'nope.gin')
  with pytest.raises(errors.FilteredNerfError, match='nope.gin'):
    configs.load_config([missing], [])


def test_bad_line_in_a_config_file_names_the_file(tmp_path):
  path = tmp_path / 'bad.gin'
  path.write_text('Config.max_steps = 3\nConfig.unknown_field = 1\n')
  with pytest.raises(errors.FilteredNerfError, match='bad.gin'):
    configs.load_config([str(path)], [])


def test_nonsense_values_are_rejected():
  with pytest.raises(errors.FilteredNerfError, match='Config.batch_size'):
    configs.load_config(['configs/cpu.gin'], ['Config.batch_size = 0'])
  with pytest.raises(errors.FilteredNerfError, match='Config.distortion_loss_rays'):
    configs.load_config(['configs/cpu.gin'], ["Config.distortion_loss_rays = 'blurred'"])
  with pytest.raises(errors.FilteredNerfError, match='Config.view_sampling'):
    configs.load_config(['configs/cpu.gin'], ["Config.view_sampling = 'even'"])


# The bindings of Config and the filters that change what a trained model renders; the others
# are sorted into configs.TRAINING_ONLY or configs.RUN_BOOKKEEPING.
SHAPES_THE_RENDER = {
    'Config.dataset_format', 'Config.data_dir', 'Config.background', 'Config.factor',
    'Config.near', 'Config.far', 'Config.normalize_poses', 'LensFilter.aperture_shape',
    'LensFilter.min_angle', 'MotionFilter.rotation_scale', 'MotionFilter.translation_scale'}


def test_every_config_and_filter_binding_is_sorted_once_and_every_listed_one_exists():
  """TRAINING_ONLY and RUN_BOOKKEEPING are kept by hand (a checkpoint renders under any value of
  them without a config-change warning): a new Config or filter field must be sorted on purpose,
  and a misspelt entry would silently ignore nothing."""
  classes = {c.__name__: c for c in (configs.Config, filters.LensFilter, filters.MotionFilter,
                                     models.Model)}
  # A filter's scene (near, far, world_scale) is set from the dataset, never bound.
  scene_bound = {f.name for f in dataclasses.fields(filters._SceneBoundFilter)}
  fields = {f'{name}.{f.name}' for name in ('Config', 'LensFilter', 'MotionFilter')
            for f in dataclasses.fields(classes[name])
            if name == 'Config' or f.name not in scene_bound}
  lists = (SHAPES_THE_RENDER, set(configs.TRAINING_ONLY), set(configs.RUN_BOOKKEEPING))
  assert sum(len(s) for s in lists) == len(set().union(*lists)), 'a binding sorted twice'
  sorted_fields = {b for b in set().union(*lists) if not b.startswith('Model.')}
  assert fields == sorted_fields
  for binding in set().union(*lists):
    name, field = binding.split('.')
    assert field in {f.name for f in dataclasses.fields(classes[name])}, binding
