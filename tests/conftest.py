"""Fixtures that build tiny synthetic scenes (8x6 pixels) in pytest's tmp_path."""

import json
import os

# The suite runs in two processes (pytest.ini): where JAX sees a GPU, neither may take most of its
# memory up front. Set before anything imports JAX.
os.environ.setdefault('XLA_PYTHON_CLIENT_PREALLOCATE', 'false')

import cv2
import gin
import numpy as np
import pycolmap
import pytest

from internal import camera_utils

WIDTH, HEIGHT = 8, 6
CAMERA_ANGLE_X = 0.9  # Radians.
SPLIT_SIZES = {'train': 5, 'val': 2, 'test': 3}
SCENE_NEAR, SCENE_FAR = 2.0, 6.0


def random_camtoworlds(rng: np.random.Generator, n: int, radius: float = 4.0) -> np.ndarray:
  """[n, 3, 4] OpenGL poses on a sphere of `radius`, above the equator, looking at the origin."""
  azimuth = rng.uniform(0, 2 * np.pi, n)
  elevation = rng.uniform(0.2, 1.2, n)
  positions = radius * np.stack([np.cos(elevation) * np.cos(azimuth),
                                 np.cos(elevation) * np.sin(azimuth), np.sin(elevation)], -1)
  return np.stack([camera_utils.look_at(p, np.zeros(3), [0, 0, 1]) for p in positions])


def write_png(path: str, rgb_or_rgba: np.ndarray) -> None:
  """Writes an [H, W, 3|4] uint8/uint16 RGB(A) array as PNG (OpenCV wants BGR(A))."""
  os.makedirs(os.path.dirname(path), exist_ok=True)
  channels = rgb_or_rgba.shape[-1]
  order = [2, 1, 0, 3][:channels]
  assert cv2.imwrite(path, rgb_or_rgba[..., order])


# Edits of a scene folder, shared by the loader's and the command-line entry points' bad-input
# tables: each returns a function of the scene's root folder.


def read_json(path):
  with open(path) as f:
    return json.load(f)


def write_json(path, value):
  with open(path, 'w') as f:
    json.dump(value, f)


def edit_json(split, edit):
  """Applies `edit` to the parsed transforms_{split}.json and writes it back."""
  def apply(root):
    path = os.path.join(root, f'transforms_{split}.json')
    meta = read_json(path)
    edit(meta)
    write_json(path, meta)
  return apply


def write_text(relative, text):
  """Overwrites a file of the scene with `text`."""
  def apply(root):
    with open(os.path.join(root, relative), 'w') as f:
      f.write(text)
  return apply


def resize_image(relative):
  """Replaces an image by one two pixels wider than the others."""
  def apply(root):
    write_png(os.path.join(root, relative), np.zeros((HEIGHT, WIDTH + 2, 4), np.uint8))
  return apply


@pytest.fixture
def make_blender_scene(tmp_path):
  """Factory: a Blender scene with random RGBA images and poses; returns its directory.

  Frames use NeRF-synthetic file paths without extension (`./train/r_0`); `scene.json` holds
  near/far unless `scene=None`.
  """

  def make(name: str = 'blender', seed: int = 0, scene: dict | None = None,
           with_scene: bool = True) -> str:
    rng = np.random.default_rng(seed)
    root = os.path.join(tmp_path, name)
    os.makedirs(root)
    for split, n in SPLIT_SIZES.items():
      frames = []
      for i, camtoworld in enumerate(random_camtoworlds(rng, n)):
        rgba = rng.integers(0, 256, (HEIGHT, WIDTH, 4), dtype=np.uint8)
        rgba[0, 0, 3], rgba[0, 1, 3] = 0, 255  # Fully transparent and fully opaque pixels.
        write_png(os.path.join(root, split, f'r_{i}.png'), rgba)
        matrix = np.concatenate([camtoworld, [[0, 0, 0, 1]]]).tolist()
        frames.append({'file_path': f'./{split}/r_{i}', 'transform_matrix': matrix})
      with open(os.path.join(root, f'transforms_{split}.json'), 'w') as f:
        json.dump({'camera_angle_x': CAMERA_ANGLE_X, 'frames': frames}, f, indent=1)
    if with_scene:
      with open(os.path.join(root, 'scene.json'), 'w') as f:
        json.dump(scene or {'near': SCENE_NEAR, 'far': SCENE_FAR}, f)
    return root

  return make


@pytest.fixture
def blender_scene(make_blender_scene) -> str:
  return make_blender_scene()


@pytest.fixture
def make_colmap_scene(tmp_path):
  """Factory: a COLMAP scene with one camera of the given model and `n` random RGB images."""

  def make(name: str = 'colmap', model: str = 'PINHOLE', params=None, n: int = 10,
           seed: int = 0) -> str:
    rng = np.random.default_rng(seed)
    root = os.path.join(tmp_path, name)
    if params is None:
      params = [7.0, 7.5, 4.2, 2.9]
    reconstruction = pycolmap.Reconstruction()
    reconstruction.add_camera_with_trivial_rig(pycolmap.Camera(
        model=model, width=WIDTH, height=HEIGHT, params=np.asarray(params, np.float64),
        camera_id=1))
    for i, camtoworld in enumerate(random_camtoworlds(rng, n)):
      name_i = f'img_{i:03d}.png'
      write_png(os.path.join(root, 'images', name_i),
                rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8))
      reconstruction.add_image_with_trivial_frame(
          pycolmap.Image(name=name_i, camera_id=1, image_id=i + 1),
          pycolmap.Rigid3d(camera_utils.opengl_to_opencv_world_to_camera(camtoworld)))
    sparse_dir = os.path.join(root, 'sparse', '0')
    os.makedirs(sparse_dir)
    reconstruction.write(sparse_dir)
    return root

  return make


@pytest.fixture
def small_mlps():
  """Binds tiny NeRF and proposal MLPs for the duration of a test (model tests compile fast)."""
  gin.clear_config()
  gin.parse_config("""
    PropMLP.net_depth = 1
    PropMLP.net_width = 16
    NerfMLP.net_depth = 2
    NerfMLP.net_width = 32
    NerfMLP.bottleneck_width = 16
    NerfMLP.net_width_viewdirs = 16
  """)
  yield
  gin.clear_config()


def synthetic_rays(n: int, seed: int = 0) -> camera_utils.Rays:
  """n random rays from (0, 0, 4) looking down -z (camera axes = world axes), depth 2 to 6."""
  rng = np.random.default_rng(seed)
  d = rng.normal(size=(n, 3)).astype(np.float32) * 0.3
  d[:, 2] = -1
  return camera_utils.Rays(
      origins=np.tile(np.array([[0, 0, 4.0]], np.float32), (n, 1)), directions=d,
      viewdirs=d / np.linalg.norm(d, axis=-1, keepdims=True),
      radii=np.full((n, 1), 1e-2, np.float32), near=np.full((n, 1), 2.0, np.float32),
      far=np.full((n, 1), 6.0, np.float32),
      cam_rotation=np.tile(np.eye(3, dtype=np.float32), (n, 1, 1)))
