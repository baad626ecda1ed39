"""Tests for internal/datasets.py and scripts/blender_to_colmap.py on tiny synthetic scenes."""

import os
import shutil

import cv2
import jax
import numpy as np
import pycolmap
import pytest

from conftest import CAMERA_ANGLE_X, HEIGHT, SCENE_FAR, SCENE_NEAR, SPLIT_SIZES, WIDTH
from conftest import edit_json, read_json, resize_image, write_json, write_png, write_text
from internal import camera_utils
from internal import datasets
from internal import image
from internal.errors import FilteredNerfError
from scripts.blender_to_colmap import blender_to_colmap


def test_blender_split_has_documented_shapes_poses_and_intrinsics(blender_scene):
  scene = datasets.load_split(blender_scene, 'train')
  n = SPLIT_SIZES['train']
  assert scene.images.shape == (n, HEIGHT, WIDTH, 3) and scene.images.dtype == np.float32
  assert (scene.width, scene.height) == (WIDTH, HEIGHT)
  assert scene.names == tuple(f'train/r_{i}.png' for i in range(n))
  assert scene.distortion is None and scene.world_scale == 1.0
  assert (scene.near, scene.far) == (SCENE_NEAR, SCENE_FAR)  # From scene.json.
  meta = read_json(os.path.join(blender_scene, 'transforms_train.json'))
  expected = np.array([frame['transform_matrix'] for frame in meta['frames']])[:, :3]
  np.testing.assert_allclose(scene.camtoworlds, expected, atol=1e-6)
  focal = 0.5 * WIDTH / np.tan(0.5 * CAMERA_ANGLE_X)
  np.testing.assert_allclose(scene.intrinsics, [[focal, focal, WIDTH / 2, HEIGHT / 2]] * n,
                             rtol=1e-6)
  rays = scene.all_rays()
  assert rays.directions.shape == (n, HEIGHT, WIDTH, 3)
  np.testing.assert_array_equal(rays.directions[2], scene.rays(2).directions)


def test_blender_instant_ngp_intrinsics_override_camera_angle(blender_scene):
  path = os.path.join(blender_scene, 'transforms_val.json')
  meta = read_json(path)
  meta.update(fl_x=9.0, fl_y=9.5, cx=4.25, cy=2.75)
  write_json(path, meta)
  scene = datasets.load_split(blender_scene, 'val')
  np.testing.assert_allclose(scene.intrinsics[0], [9.0, 9.5, 4.25, 2.75])


def test_rgba_is_composited_over_background_in_linear_space(tmp_path):
  rgba = np.array([[[200, 100, 30, 128], [10, 20, 30, 0]]], np.uint8)  # [1, 2, 4]
  write_png(os.path.join(tmp_path, 'a.png'), rgba)
  write_json(os.path.join(tmp_path, 'transforms_train.json'), {
      'camera_angle_x': 1.0, 'frames': [{'file_path': 'a.png',
                                         'transform_matrix': np.eye(4).tolist()}]})
  background = (0.5, 0.2, 0.0)
  scene = datasets.load_split(str(tmp_path), 'train', background=background, near=1, far=2)
  alpha = 128 / 255
  background_linear = image.srgb_to_linear(np.array(background))
  expected = image.srgb_to_linear(rgba[0, 0, :3] / 255) * alpha + background_linear * (1 - alpha)
  np.testing.assert_allclose(scene.images[0, 0, 0], expected, rtol=1e-5)
  np.testing.assert_allclose(scene.images[0, 0, 1], background_linear, rtol=1e-5)
  # 0.5 sRGB is ~0.214 linear: compositing must not happen on encoded values.
  assert scene.images[0, 0, 1, 0] == pytest.approx(0.21404, abs=1e-4)


def test_16_bit_and_rgb_images_are_decoded_from_srgb(tmp_path):
  rgb16 = np.array([[[65535, 32768, 0]]], np.uint16)
  write_png(os.path.join(tmp_path, 'a.png'), rgb16)
  write_png(os.path.join(tmp_path, 'b.png'), np.array([[[255, 128, 0]]], np.uint8))
  frames = [{'file_path': name, 'transform_matrix': np.eye(4).tolist()} for name in 'ab']
  write_json(os.path.join(tmp_path, 'transforms_train.json'),
             {'camera_angle_x': 1.0, 'frames': frames})
  scene = datasets.load_split(str(tmp_path), 'train', near=1, far=2)
  np.testing.assert_allclose(scene.images[0, 0, 0], image.srgb_to_linear(rgb16[0, 0] / 65535),
                             rtol=1e-6)
  np.testing.assert_allclose(scene.images[1, 0, 0], image.srgb_to_linear(
      np.array([255, 128, 0]) / 255), rtol=1e-6)


def test_factor_averages_linear_blocks_and_scales_intrinsics(blender_scene):
  full = datasets.load_split(blender_scene, 'test')
  half = datasets.load_split(blender_scene, 'test', factor=2)
  blocks = full.images.reshape(-1, HEIGHT // 2, 2, WIDTH // 2, 2, 3).mean(axis=(2, 4))
  np.testing.assert_allclose(half.images, blocks, atol=1e-6)
  np.testing.assert_allclose(half.intrinsics, full.intrinsics / 2, rtol=1e-6)
  # A pixel's ray of the small image is the ray through the same image point of the big one.
  small = half.rays(0).directions[1, 2]
  x, y = 2.5 * 2, 1.5 * 2
  fx, fy, cx, cy = full.intrinsics[0]
  camera = np.array([(x - cx) / fx, -(y - cy) / fy, -1.0])
  np.testing.assert_allclose(small, full.camtoworlds[0, :, :3] @ camera, atol=1e-5)


def test_blender_and_colmap_loaders_agree(blender_scene, tmp_path):
  colmap_dir = os.path.join(tmp_path, 'colmap')
  blender_to_colmap(blender_scene, colmap_dir)
  for split in SPLIT_SIZES:
    blender = datasets.load_split(blender_scene, split)
    colmap = datasets.load_split(colmap_dir, split, 'colmap', normalize_poses=False)
    assert colmap.names == blender.names
    assert (colmap.near, colmap.far, colmap.world_scale) == (blender.near, blender.far, 1.0)
    assert colmap.distortion is None
    np.testing.assert_allclose(colmap.camtoworlds, blender.camtoworlds, atol=1e-5)
    np.testing.assert_allclose(colmap.intrinsics, blender.intrinsics, atol=1e-5)
    for ours, theirs in zip(jax.tree_util.tree_leaves(colmap.all_rays()),
                            jax.tree_util.tree_leaves(blender.all_rays())):
      np.testing.assert_allclose(ours, theirs, atol=1e-5)
    # Compared as stored: 8-bit sRGB.
    np.testing.assert_allclose(image.linear_to_srgb(colmap.images),
                               image.linear_to_srgb(blender.images), atol=1 / 255)


def test_normalised_colmap_is_a_similarity_of_the_original(blender_scene, tmp_path):
  colmap_dir = os.path.join(tmp_path, 'colmap')
  blender_to_colmap(blender_scene, colmap_dir)
  original = datasets.load_split(colmap_dir, 'train', 'colmap', normalize_poses=False)
  normalized = datasets.load_split(colmap_dir, 'train', 'colmap')
  everything = np.concatenate([
      datasets.load_split(colmap_dir, s, 'colmap', normalize_poses=False).camtoworlds
      for s in SPLIT_SIZES])
  _, transform, scale = camera_utils.normalize_360_poses(everything)
  assert normalized.world_scale == pytest.approx(scale, rel=1e-6)
  assert normalized.near == pytest.approx(SCENE_NEAR * scale, rel=1e-6)  # scene.json, scaled.
  explicit = datasets.load_split(colmap_dir, 'train', 'colmap', near=0.5, far=9.0)
  assert (explicit.near, explicit.far) == pytest.approx((0.5 * scale, 9.0 * scale), rel=1e-6)
  np.testing.assert_allclose(
      normalized.camtoworlds, camera_utils.transform_poses(transform, original.camtoworlds),
      atol=1e-5)
  # The same pixel at depth t in dataset units is at depth scale * t in the scene frame.
  rays, rays_n = original.rays(1), normalized.rays(1)
  points = rays.origins + 3.0 * rays.directions
  points_n = rays_n.origins + 3.0 * scale * rays_n.directions
  np.testing.assert_allclose(points @ transform[:3, :3].T + transform[:3, 3], points_n, atol=1e-5)
  np.testing.assert_allclose(rays_n.radii, rays.radii, rtol=1e-5)


def test_colmap_llff_holdout_splits_sorted_images(make_colmap_scene):
  root = make_colmap_scene(n=10)
  names = [f'img_{i:03d}.png' for i in range(10)]
  train = datasets.load_split(root, 'train', 'colmap', llff_hold=4)
  test = datasets.load_split(root, 'test', 'colmap', llff_hold=4)
  val = datasets.load_split(root, 'val', 'colmap', llff_hold=4)
  assert test.names == val.names == (names[0], names[4], names[8])
  assert train.names == tuple(n for i, n in enumerate(names) if i % 4)
  assert (train.near, train.far) == (datasets.DEFAULT_NEAR_360, datasets.DEFAULT_FAR_360)
  assert np.abs(np.concatenate([train.camtoworlds, test.camtoworlds])[:, :, 3]).max() \
      == pytest.approx(1.0, rel=1e-5)


@pytest.mark.parametrize('model, params, intrinsics, distortion', [
    ('SIMPLE_PINHOLE', [7.0, 4.1, 3.2], [7.0, 7.0, 4.1, 3.2], None),
    ('SIMPLE_RADIAL', [7.0, 4.1, 3.2, 0.05], [7.0, 7.0, 4.1, 3.2], [0.05, 0, 0, 0]),
    ('RADIAL', [7.0, 4.1, 3.2, 0.05, -0.01], [7.0, 7.0, 4.1, 3.2], [0.05, -0.01, 0, 0]),
    ('OPENCV', [7.0, 7.4, 4.1, 3.2, 0.05, -0.01, 0.002, -0.003], [7.0, 7.4, 4.1, 3.2],
     [0.05, -0.01, 0.002, -0.003]),
])
def test_colmap_camera_models(make_colmap_scene, model, params, intrinsics, distortion):
  root = make_colmap_scene(model=model, params=params, n=3)
  scene = datasets.load_split(root, 'train', 'colmap', near=0.1, far=5.0)
  np.testing.assert_allclose(scene.intrinsics, [intrinsics] * 2, rtol=1e-6)
  if distortion is None:
    assert scene.distortion is None
  else:
    np.testing.assert_allclose(scene.distortion, [distortion] * 2, rtol=1e-6)
    expected = camera_utils.pixel_directions_camera(WIDTH, HEIGHT, *intrinsics, distortion)
    directions = scene.rays(0).directions @ scene.camtoworlds[0, :, :3]  # Back to camera frame.
    np.testing.assert_allclose(directions, expected, atol=1e-5)


def test_colmap_uses_images_factor_dir_and_rescales_intrinsics(make_colmap_scene):
  root = make_colmap_scene(n=3)
  os.makedirs(os.path.join(root, 'images_2'))
  for name in os.listdir(os.path.join(root, 'images')):
    write_png(os.path.join(root, 'images_2', name), np.full((3, 4, 3), 255, np.uint8))
  scene = datasets.load_split(root, 'test', 'colmap', factor=2, llff_hold=2)
  np.testing.assert_allclose(scene.images, 1.0)  # The white images_2 files, not images/.
  np.testing.assert_allclose(scene.intrinsics[0], np.array([7.0, 7.5, 4.2, 2.9]) / 2, rtol=1e-6)


def test_explicit_near_far_override_scene_json(blender_scene):
  scene = datasets.load_split(blender_scene, 'val', near=0.5, far=3.0)
  assert (scene.near, scene.far) == (0.5, 3.0)


def test_blender_normalize_poses_uses_train_cameras_for_every_split(blender_scene):
  train = datasets.load_split(blender_scene, 'train', normalize_poses=True)
  test = datasets.load_split(blender_scene, 'test', normalize_poses=True)
  assert train.world_scale == test.world_scale != 1.0
  assert np.abs(train.camtoworlds[:, :, 3]).max() == pytest.approx(1.0, rel=1e-5)


# Each case edits a valid scene (Blender unless it says COLMAP) and names the text the one-line
# error message must contain.


def _set_camera_model(model, params):
  def apply(root):
    sparse_dir = os.path.join(root, 'sparse', '0')
    reconstruction = pycolmap.Reconstruction(sparse_dir)
    camera = reconstruction.cameras[1]
    camera.model = model
    camera.params = params
    reconstruction.write(sparse_dir)
  return apply


VALIDATION_CASES = {
    'missing data dir': (
        lambda root: shutil.rmtree(root), {}, ['{root}', 'does not exist']),
    'unknown dataset format': (None, {'dataset_format': 'llff'}, ['dataset_format', 'llff']),
    'missing transforms file': (
        lambda root: os.remove(os.path.join(root, 'transforms_test.json')), {'split': 'test'},
        ['{root}/transforms_test.json', 'does not exist']),
    'malformed json': (
        write_text('transforms_train.json', '{"frames": [\n  {"file_path": }]}'), {},
        ['{root}/transforms_train.json', 'line 2 column']),
    'missing camera_angle_x': (
        edit_json('train', lambda m: m.pop('camera_angle_x')), {},
        ['transforms_train.json', 'camera_angle_x']),
    'missing frames': (
        edit_json('train', lambda m: m.pop('frames')), {}, ['transforms_train.json', 'frames']),
    'zero frames': (
        edit_json('val', lambda m: m.update(frames=[])), {'split': 'val'},
        ['transforms_val.json', 'zero frames']),
    'missing file_path': (
        edit_json('train', lambda m: m['frames'][0].pop('file_path')), {},
        ['transforms_train.json', 'frames[0].file_path']),
    'missing transform_matrix': (
        edit_json('train', lambda m: m['frames'][1].pop('transform_matrix')), {},
        ['transforms_train.json', 'frames[1].transform_matrix', 'missing']),
    'transform_matrix not 4x4': (
        edit_json('train', lambda m: m['frames'][2].update(
            transform_matrix=m['frames'][2]['transform_matrix'][:3])), {},
        ['transforms_train.json', 'frames[2].transform_matrix', '4x4']),
    'transform_matrix non-finite': (
        edit_json('train', lambda m: m['frames'][2]['transform_matrix'][0].__setitem__(
            3, float('nan'))), {},
        ['transforms_train.json', 'frames[2].transform_matrix', 'non-finite']),
    'missing image file': (
        lambda root: os.remove(os.path.join(root, 'train', 'r_3.png')), {},
        ['{root}/train/r_3.png', 'does not exist']),
    'unreadable image file': (
        write_text('train/r_1.png', 'not a png'), {}, ['{root}/train/r_1.png', 'cannot be read']),
    'mixed image sizes': (
        resize_image('train/r_2.png'), {},
        ['{root}/train/r_2.png', '10x6', '{root}/train/r_0.png', '8x6']),
    'missing near/far': (
        lambda root: os.remove(os.path.join(root, 'scene.json')), {},
        ['{root}/scene.json', 'near']),
    'malformed scene.json': (
        write_text('scene.json', '{"near": 2,'), {}, ['{root}/scene.json', 'malformed JSON']),
    'COLMAP without sparse/0': (
        lambda root: shutil.rmtree(os.path.join(root, 'sparse')), {'dataset_format': 'colmap'},
        ['{root}/sparse/0', 'does not exist']),
    'COLMAP unsupported camera model': (
        _set_camera_model('FULL_OPENCV', [7.0, 7.5, 4.2, 2.9] + [0.0] * 8),
        {'dataset_format': 'colmap'}, ['{root}/sparse/0/cameras.bin', 'FULL_OPENCV']),
    'COLMAP image missing on disk': (
        lambda root: os.remove(os.path.join(root, 'images', 'img_003.png')),
        {'dataset_format': 'colmap'}, ['{root}/images/img_003.png', 'images.bin', 'missing']),
    'COLMAP split with zero frames': (
        None, {'dataset_format': 'colmap', 'llff_hold': 1}, ['{root}', 'zero frames']),
    'COLMAP split list names an unknown image': (
        write_text('split_train.txt', 'img_000.png\nnope.png\n'), {'dataset_format': 'colmap'},
        ['{root}/split_train.txt', 'nope.png']),
}


@pytest.mark.parametrize('case', VALIDATION_CASES)
def test_invalid_scene_raises_one_line_error_naming_the_problem(
    case, make_blender_scene, make_colmap_scene):
  edit, kwargs, expected = VALIDATION_CASES[case]
  kwargs = dict(kwargs)
  root = (make_colmap_scene() if kwargs.get('dataset_format') == 'colmap'
          else make_blender_scene())
  if edit is not None:
    edit(root)
  split = kwargs.pop('split', 'train')
  with pytest.raises(FilteredNerfError) as info:
    datasets.load_split(root, split, **kwargs)
  message = str(info.value)
  assert '\n' not in message
  for text in expected:
    assert text.format(root=root) in message, (text, message)


def test_blender_to_colmap_writes_documented_layout(blender_scene, tmp_path):
  out = os.path.join(tmp_path, 'out')
  blender_to_colmap(blender_scene, out)
  for name in ('cameras.bin', 'images.bin', 'points3D.bin'):
    assert os.path.isfile(os.path.join(out, 'sparse', '0', name))
  assert os.path.isfile(os.path.join(out, 'scene.json'))
  stored = cv2.imread(os.path.join(out, 'images', 'train', 'r_0.png'), cv2.IMREAD_UNCHANGED)
  assert stored.shape == (HEIGHT, WIDTH, 3) and stored.dtype == np.uint8
  assert tuple(stored[0, 0]) == (255, 255, 255)  # The transparent pixel, over white.
  reconstruction = pycolmap.Reconstruction(os.path.join(out, 'sparse', '0'))
  assert reconstruction.num_cameras() == 1
  assert reconstruction.num_images() == sum(SPLIT_SIZES.values())
