"""Loading posed images: Blender (NeRF-synthetic) and COLMAP scenes (DESIGN.md section 6).

A split is returned as a `SceneSplit`: linear-RGB images, OpenGL camera-to-world poses,
pixel intrinsics and optional OpenCV distortion, in the *scene frame*, which is the dataset's own
frame or, for normalised 360-degree captures, the frame of `camera_utils.normalize_360_poses`.
Scene-frame length = `world_scale` * dataset length.

Colour: 8- and 16-bit PNG/JPEG files are sRGB-encoded; they are decoded with the exact sRGB curve
and an alpha channel (straight, not premultiplied) is composited in linear space:
`linear * alpha + srgb_to_linear(background) * (1 - alpha)`. Downsampling by `factor` averages
factor x factor blocks of linear values (`cv2.INTER_AREA`), cropping the right and bottom
remainders, and divides the intrinsics by `factor`.

Near and far planes: `SceneSplit.near/far` are depths in the scene frame. Each is taken from the
first of:
1. the `near` / `far` arguments, in dataset units (times `world_scale`);
2. `scene.json` in the data directory, keys "near" / "far", in dataset units (times `world_scale`);
3. for normalised poses only, `DEFAULT_NEAR_360` / `DEFAULT_FAR_360`, in the scene frame
   (MultiNeRF's 360 values: camera centres lie in [-1, 1]^3 around the scene centre, and a far
   plane this distant reaches the background; meant for contracted, 1/t-spaced sampling);
otherwise loading fails: a bounded scene's depth range must be stated.

Blender layout: `transforms_{split}.json` with `camera_angle_x` (or instant-ngp `fl_x`, `fl_y`,
`cx`, `cy`) and `frames` holding `file_path` (relative to the data directory, ".png" appended when
it has no extension) and a 4x4 OpenGL camera-to-world `transform_matrix`. Poses are used as they
are unless `normalize_poses=True`, which normalises with the train split's cameras.

COLMAP layout: `images/` (or `images_{factor}/` when it exists) and `sparse/0`, read with
`pycolmap.Reconstruction`; images are sorted by name. A split is the list of image names in
`split_{split}.txt` (one per line, in that order) when that file exists, otherwise LLFF hold-out:
test = val = every `llff_hold`-th image, train = the rest. Poses are normalised by default, with
all registered images (so every split shares one frame).
"""

import dataclasses
import json
import os
from typing import TYPE_CHECKING, Any

import cv2
import jax
import numpy as np

if TYPE_CHECKING:
  import pycolmap  # For annotations; `_load_colmap` imports it: Blender scenes do not need it.

from internal import camera_utils
from internal import image as image_lib
from internal.errors import FilteredNerfError

DATASET_FORMATS = ('blender', 'colmap')
DEFAULT_NEAR_360 = 0.2
DEFAULT_FAR_360 = 1e6
SCENE_FILE = 'scene.json'
_IMAGE_DTYPE_MAX = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}
# COLMAP models and how their parameters map to (fx, fy, cx, cy) and OpenCV (k1, k2, p1, p2).
_COLMAP_MODELS = {
    'SIMPLE_PINHOLE': lambda f, cx, cy: ((f, f, cx, cy), (0, 0, 0, 0)),
    'PINHOLE': lambda fx, fy, cx, cy: ((fx, fy, cx, cy), (0, 0, 0, 0)),
    'SIMPLE_RADIAL': lambda f, cx, cy, k: ((f, f, cx, cy), (k, 0, 0, 0)),
    'RADIAL': lambda f, cx, cy, k1, k2: ((f, f, cx, cy), (k1, k2, 0, 0)),
    'OPENCV': lambda fx, fy, cx, cy, k1, k2, p1, p2: ((fx, fy, cx, cy), (k1, k2, p1, p2)),
}


@dataclasses.dataclass(frozen=True)
class SceneSplit:
  """The posed images of one split, in the scene frame.

  Attributes:
    images: [N, H, W, 3] float32 linear RGB (alpha composited over the background).
    camtoworlds: [N, 3, 4] OpenGL camera-to-world poses.
    intrinsics: [N, 4] fx, fy, cx, cy in pixels of `images`.
    distortion: [N, 4] OpenCV k1, k2, p1, p2, or None when every camera is a pinhole.
    names: image names, in order (relative paths for Blender, COLMAP image names).
    near, far: depth range of the rays, scene-frame units.
    world_scale: scene-frame length per dataset length (1.0 when poses are not normalised).
  """
  images: np.ndarray
  camtoworlds: np.ndarray
  intrinsics: np.ndarray
  distortion: np.ndarray | None
  names: tuple[str, ...]
  near: float
  far: float
  world_scale: float

  @property
  def width(self) -> int:
    return self.images.shape[2]

  @property
  def height(self) -> int:
    return self.images.shape[1]

  def rays(self, index: int) -> camera_utils.Rays:
    """The chief rays of view `index`, leaves [H, W, ...]."""
    fx, fy, cx, cy = self.intrinsics[index]
    return camera_utils.pixel_rays(
        self.camtoworlds[index], fx, fy, cx, cy, self.width, self.height, self.near, self.far,
        None if self.distortion is None else self.distortion[index])

  def all_rays(self) -> camera_utils.Rays:
    """The chief rays of every view, leaves [N, H, W, ...]."""
    per_view = [self.rays(i) for i in range(len(self.names))]
    return jax.tree_util.tree_map(lambda *leaves: np.stack(leaves), *per_view)


@dataclasses.dataclass(frozen=True)
class _Views:
  """A split in the dataset frame, before normalisation and near/far resolution."""
  images: np.ndarray
  camtoworlds: np.ndarray
  intrinsics: np.ndarray
  distortion: np.ndarray | None
  names: tuple[str, ...]
  all_camtoworlds: np.ndarray  # [M, 3, 4] the cameras that define the normalisation.


def load_split(
    data_dir: str, split: str, dataset_format: str = 'blender',
    background: tuple[float, float, float] = (1.0, 1.0, 1.0), factor: int = 1,
    near: float | None = None, far: float | None = None, normalize_poses: bool | None = None,
    llff_hold: int = 8) -> SceneSplit:
  """Loads one split of a scene (see the module docstring for layouts and conventions).

  Args:
    data_dir: the scene directory.
    split: 'train', 'val' or 'test' (Blender: any name with a `transforms_{split}.json`).
    dataset_format: 'blender' or 'colmap'.
    background: sRGB colour in [0, 1] that transparent pixels are composited over.
    factor: integer downsampling factor (1 = full resolution).
    near, far: depth range in dataset units; None takes it from scene.json or the defaults.
    normalize_poses: normalise with `normalize_360_poses`; None = True for COLMAP, False for
      Blender.
    llff_hold: COLMAP without split files: every llff_hold-th image is held out for test/val.

  Returns:
    The split, in the scene frame.

  Raises:
    FilteredNerfError: on any problem with the files or arguments, naming the file and field.
  """
  if dataset_format not in DATASET_FORMATS:
    raise FilteredNerfError(
        f'dataset_format: unknown format {dataset_format!r} (expected one of {DATASET_FORMATS})')
  if not os.path.isdir(data_dir):
    raise FilteredNerfError(f'{os.path.abspath(data_dir)}: data directory does not exist')
  if not isinstance(factor, int) or factor < 1:
    raise FilteredNerfError(f'factor: must be a positive integer, got {factor!r}')
  data_dir = os.path.abspath(data_dir)
  background_linear = image_lib.srgb_to_linear(np.asarray(background, np.float32))
  if dataset_format == 'blender':
    views = _load_blender(data_dir, split, factor, background_linear)
    normalize_poses = bool(normalize_poses)
  else:
    views = _load_colmap(data_dir, split, factor, background_linear, llff_hold)
    normalize_poses = True if normalize_poses is None else normalize_poses

  camtoworlds, world_scale = views.camtoworlds, 1.0
  if normalize_poses:
    _, transform, world_scale = camera_utils.normalize_360_poses(views.all_camtoworlds)
    camtoworlds = camera_utils.transform_poses(transform, views.camtoworlds)
  near, far = _near_far(data_dir, near, far, world_scale, normalize_poses)
  return SceneSplit(
      images=views.images, camtoworlds=camtoworlds.astype(np.float32),
      intrinsics=views.intrinsics.astype(np.float32),
      distortion=None if views.distortion is None else views.distortion.astype(np.float32),
      names=views.names, near=near, far=far, world_scale=world_scale)


# ----------------------------------------------------------------------------------------------
# Files shared by both formats.


def _read_json(path: str) -> Any:
  """Parses a JSON file, raising FilteredNerfError when it is missing or malformed."""
  if not os.path.isfile(path):
    raise FilteredNerfError(f'{path}: file does not exist')
  with open(path) as f:
    text = f.read()
  try:
    return json.loads(text)
  except json.JSONDecodeError as e:
    raise FilteredNerfError(
        f'{path}: malformed JSON at line {e.lineno} column {e.colno}: {e.msg}') from None


def _number(value: Any, path: str, field: str, positive: bool = False) -> float:
  """`value` as a finite float (positive if asked), else FilteredNerfError naming the field."""
  if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
    raise FilteredNerfError(f'{path}: {field}: expected a finite number, got {value!r}')
  if positive and value <= 0:
    raise FilteredNerfError(f'{path}: {field}: expected a positive number, got {value!r}')
  return float(value)


def _near_far(
    data_dir: str, near: float | None, far: float | None, world_scale: float,
    normalized: bool) -> tuple[float, float]:
  """Near and far in the scene frame, from the arguments, scene.json or the 360 defaults."""
  scene_path = os.path.join(data_dir, SCENE_FILE)
  scene = _read_json(scene_path) if os.path.isfile(scene_path) else {}
  if not isinstance(scene, dict):
    raise FilteredNerfError(f'{scene_path}: expected a JSON object')
  resolved = []
  for name, value, default in (('near', near, DEFAULT_NEAR_360), ('far', far, DEFAULT_FAR_360)):
    if value is not None:
      value = world_scale * _number(value, 'load_split', name)
    elif name in scene:
      value = world_scale * _number(scene[name], scene_path, name)
    elif normalized:
      value = default
    else:
      raise FilteredNerfError(
          f'{scene_path}: {name}: missing; a scene with unnormalised poses needs it here '
          f'or as the {name} argument (Config.{name}), in dataset units')
    resolved.append(value)
  near, far = resolved
  if not 0 <= near < far:
    raise FilteredNerfError(f'{scene_path}: near/far: need 0 <= near < far, got {near}, {far}')
  return near, far


def read_image(path: str, background_linear: np.ndarray) -> np.ndarray:
  """Reads an sRGB image file as linear RGB [H, W, 3] float32, alpha composited."""
  if not os.path.isfile(path):
    raise FilteredNerfError(f'{path}: image file does not exist')
  raw = cv2.imread(path, cv2.IMREAD_UNCHANGED)
  if raw is None:
    raise FilteredNerfError(f'{path}: image file cannot be read')
  if raw.dtype not in _IMAGE_DTYPE_MAX:
    raise FilteredNerfError(f'{path}: unsupported pixel type {raw.dtype} (expected 8 or 16 bit)')
  values = raw.astype(np.float32) / _IMAGE_DTYPE_MAX[raw.dtype]
  if values.ndim == 2:
    values = values[..., None]
  channels = values.shape[-1]
  if channels in (1, 2):  # Grey, grey + alpha.
    colour, alpha = np.repeat(values[..., :1], 3, axis=-1), values[..., 1:]
  elif channels in (3, 4):  # OpenCV's BGR, BGRA.
    colour, alpha = values[..., 2::-1], values[..., 3:]
  else:
    raise FilteredNerfError(f'{path}: unsupported image with {channels} channels')
  linear = image_lib.srgb_to_linear(colour)
  if alpha.shape[-1]:
    linear = linear * alpha + background_linear * (1.0 - alpha)
  return np.ascontiguousarray(linear, dtype=np.float32)


def read_images(paths: list[str], split: str, background_linear: np.ndarray) -> np.ndarray:
  """Reads same-sized images into [N, H, W, 3], naming both files when two sizes differ."""
  images = [read_image(path, background_linear) for path in paths]
  for path, image in zip(paths, images):
    if image.shape != images[0].shape:
      (h0, w0), (h, w) = images[0].shape[:2], image.shape[:2]
      raise FilteredNerfError(
          f'{path}: image size {w}x{h} differs from {paths[0]} ({w0}x{h0}); all images of '
          f'split {split!r} must have the same size')
  return np.stack(images)


def _downsample(
    images: np.ndarray, intrinsics: np.ndarray, factor: int,
    path: str) -> tuple[np.ndarray, np.ndarray]:
  """Area-averages images [N, H, W, 3] by `factor` and divides intrinsics [N, 4] by it."""
  if factor == 1:
    return images, intrinsics
  height, width = images.shape[1] // factor, images.shape[2] // factor
  if height == 0 or width == 0:
    raise FilteredNerfError(f'{path}: factor: {factor} is larger than the image')
  cropped = images[:, :height * factor, :width * factor]
  small = np.stack([
      cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA) for image in cropped])
  return small, intrinsics / factor


# ----------------------------------------------------------------------------------------------
# Blender.


def _blender_frames(data_dir: str, split: str) -> tuple[dict, str, list[str], np.ndarray]:
  """Parses `transforms_{split}.json`: (metadata, its path, image names, poses [N, 3, 4])."""
  path = os.path.join(data_dir, f'transforms_{split}.json')
  meta = _read_json(path)
  if not isinstance(meta, dict):
    raise FilteredNerfError(f'{path}: expected a JSON object')
  frames = meta.get('frames')
  if frames is None:
    raise FilteredNerfError(f'{path}: frames: missing field')
  if not isinstance(frames, list):
    raise FilteredNerfError(f'{path}: frames: expected a list')
  if not frames:
    raise FilteredNerfError(f'{path}: frames: split {split!r} has zero frames')
  names, camtoworlds = [], []
  for i, frame in enumerate(frames):
    if not isinstance(frame, dict):
      raise FilteredNerfError(f'{path}: frames[{i}]: expected a JSON object')
    file_path = frame.get('file_path')
    if not isinstance(file_path, str) or not file_path:
      raise FilteredNerfError(f'{path}: frames[{i}].file_path: missing or not a string')
    if not os.path.splitext(file_path)[1]:
      file_path += '.png'
    names.append(os.path.normpath(file_path))
    camtoworlds.append(_blender_pose(frame.get('transform_matrix'), path, i))
  return meta, path, names, np.stack(camtoworlds)


def _blender_pose(matrix: Any, path: str, index: int) -> np.ndarray:
  """Validates a frame's `transform_matrix` and returns its [3, 4] part."""
  field = f'frames[{index}].transform_matrix'
  if matrix is None:
    raise FilteredNerfError(f'{path}: {field}: missing field')
  try:
    matrix = np.asarray(matrix, dtype=np.float64)
  except (TypeError, ValueError):
    raise FilteredNerfError(f'{path}: {field}: expected a 4x4 matrix of numbers') from None
  if matrix.shape != (4, 4):
    raise FilteredNerfError(f'{path}: {field}: expected a 4x4 matrix, got shape {matrix.shape}')
  if not np.all(np.isfinite(matrix)):
    raise FilteredNerfError(f'{path}: {field}: contains non-finite values')
  rotation = matrix[:3, :3]
  if np.abs(rotation.T @ rotation - np.eye(3)).max() > 1e-3 or np.linalg.det(rotation) < 0:
    raise FilteredNerfError(f'{path}: {field}: the 3x3 part is not a rotation')
  return matrix[:3]


def _blender_intrinsics(meta: dict, path: str, width: int, height: int) -> np.ndarray:
  """fx, fy, cx, cy [4] from `camera_angle_x` or instant-ngp's `fl_x`, `fl_y`, `cx`, `cy`."""
  if 'fl_x' in meta:
    fx = _number(meta['fl_x'], path, 'fl_x', positive=True)
  elif 'camera_angle_x' in meta:
    angle = _number(meta['camera_angle_x'], path, 'camera_angle_x', positive=True)
    if angle >= np.pi:
      raise FilteredNerfError(f'{path}: camera_angle_x: must be below pi radians, got {angle}')
    fx = 0.5 * width / np.tan(0.5 * angle)
  else:
    raise FilteredNerfError(f'{path}: camera_angle_x: missing field')
  fy = _number(meta['fl_y'], path, 'fl_y', positive=True) if 'fl_y' in meta else fx
  cx = _number(meta['cx'], path, 'cx') if 'cx' in meta else width / 2
  cy = _number(meta['cy'], path, 'cy') if 'cy' in meta else height / 2
  return np.array([fx, fy, cx, cy])


def _load_blender(
    data_dir: str, split: str, factor: int, background_linear: np.ndarray) -> _Views:
  meta, path, names, camtoworlds = _blender_frames(data_dir, split)
  images = read_images(
      [os.path.join(data_dir, name) for name in names], split, background_linear)
  intrinsics = np.tile(_blender_intrinsics(meta, path, images.shape[2], images.shape[1]),
                       (len(names), 1))
  images, intrinsics = _downsample(images, intrinsics, factor, path)
  all_camtoworlds = camtoworlds if split == 'train' else _blender_frames(data_dir, 'train')[3]
  return _Views(images, camtoworlds, intrinsics, None, tuple(names), all_camtoworlds)


# ----------------------------------------------------------------------------------------------
# COLMAP.


def _colmap_camera(camera: 'pycolmap.Camera', path: str) -> tuple[np.ndarray, np.ndarray]:
  """(fx, fy, cx, cy) [4] and OpenCV (k1, k2, p1, p2) [4] of a COLMAP camera."""
  model = camera.model.name
  if model not in _COLMAP_MODELS:
    raise FilteredNerfError(
        f'{path}: camera {camera.camera_id}: unsupported camera model {model} '
        f'(supported: {", ".join(_COLMAP_MODELS)})')
  intrinsics, distortion = _COLMAP_MODELS[model](*np.asarray(camera.params, np.float64))
  return np.array(intrinsics), np.array(distortion, np.float64)


def _colmap_split(
    data_dir: str, split: str, names: list[str], llff_hold: int) -> list[str]:
  """The image names of `split`: from `split_{split}.txt` or by LLFF hold-out."""
  list_path = os.path.join(data_dir, f'split_{split}.txt')
  if os.path.isfile(list_path):
    with open(list_path) as f:
      chosen = [line.strip() for line in f if line.strip()]
    known = set(names)
    for name in chosen:
      if name not in known:
        raise FilteredNerfError(
            f'{list_path}: image {name!r} is not a registered image of the COLMAP model')
    if not chosen:
      raise FilteredNerfError(f'{list_path}: split {split!r} has zero frames')
    return chosen
  if split not in ('train', 'val', 'test'):
    raise FilteredNerfError(
        f'{data_dir}: split: unknown split {split!r} (expected train, val or test, or a '
        f'split_{split}.txt file)')
  if not isinstance(llff_hold, int) or llff_hold < 1:
    raise FilteredNerfError(f'llff_hold: must be a positive integer, got {llff_hold!r}')
  held_out = split != 'train'
  chosen = [name for i, name in enumerate(names) if (i % llff_hold == 0) == held_out]
  if not chosen:
    raise FilteredNerfError(
        f'{data_dir}: split {split!r} has zero frames ({len(names)} images, '
        f'llff_hold={llff_hold})')
  return chosen


def _load_colmap(
    data_dir: str, split: str, factor: int, background_linear: np.ndarray,
    llff_hold: int) -> _Views:
  sparse_dir = os.path.join(data_dir, 'sparse', '0')
  if not os.path.isdir(sparse_dir):
    raise FilteredNerfError(
        f'{sparse_dir}: COLMAP model directory does not exist (expected sparse/0 with '
        f'cameras.bin, images.bin, points3D.bin)')
  import pycolmap  # Here, not above: only COLMAP scenes need it.
  try:
    model = pycolmap.Reconstruction(sparse_dir)
  except ValueError as e:
    message = ' '.join(str(e).split())
    raise FilteredNerfError(f'{sparse_dir}: cannot read the COLMAP model: {message}') from None
  images_by_name = {image.name: image for image in model.images.values() if image.has_pose}
  names = sorted(images_by_name)
  if not names:
    raise FilteredNerfError(f'{sparse_dir}: images: the model has zero registered images')
  cameras_path = os.path.join(sparse_dir, 'cameras.bin')
  camtoworlds, intrinsics, distortion, sizes = {}, {}, {}, {}
  for name in names:
    image = images_by_name[name]
    camera = model.camera(image.camera_id)
    intrinsics[name], distortion[name] = _colmap_camera(camera, cameras_path)
    sizes[name] = (camera.width, camera.height)
    camtoworlds[name] = camera_utils.opencv_to_opengl_camtoworld(image.cam_from_world().matrix())
  chosen = _colmap_split(data_dir, split, names, llff_hold)

  downsampled_dir = os.path.join(data_dir, f'images_{factor}')
  use_downsampled = factor > 1 and os.path.isdir(downsampled_dir)
  image_dir = downsampled_dir if use_downsampled else os.path.join(data_dir, 'images')
  paths = [os.path.join(image_dir, name) for name in chosen]
  for name, path in zip(chosen, paths):
    if not os.path.isfile(path):
      raise FilteredNerfError(
          f'{path}: image {name!r} of {os.path.join(sparse_dir, "images.bin")} is missing on disk')
  images = read_images(paths, split, background_linear)
  split_intrinsics = np.stack([intrinsics[name] for name in chosen])
  height, width = images.shape[1:3]
  camera_sizes = np.array([sizes[name] for name in chosen], np.float64)  # [N, 2] (W, H).
  if use_downsampled:
    ratios = np.array([width, height]) / camera_sizes  # Pre-downsampled: the sizes tell.
    split_intrinsics = split_intrinsics * np.concatenate([ratios, ratios], axis=1)
  else:
    for name, path, size in zip(chosen, paths, camera_sizes):
      if tuple(size) != (width, height):
        raise FilteredNerfError(
            f'{path}: image size {width}x{height} differs from the width/height '
            f'{int(size[0])}x{int(size[1])} of its camera in {cameras_path}')
    images, split_intrinsics = _downsample(images, split_intrinsics, factor, sparse_dir)
  split_distortion = np.stack([distortion[name] for name in chosen])
  return _Views(
      images=images, camtoworlds=np.stack([camtoworlds[name] for name in chosen]),
      intrinsics=split_intrinsics,
      distortion=split_distortion if np.any(split_distortion) else None,
      names=tuple(chosen), all_camtoworlds=np.stack([camtoworlds[name] for name in names]))


GROUND_TRUTH_FILE = os.path.join('gt', 'settings.json')


def ground_truth_settings(data_dir: str) -> list[dict]:
  """The filtered ground-truth settings of a synthetic scene (gt/settings.json), in file order.

  Each is a dict with at least 'name', 'kind' ('thinlens_disk', 'gaussian_aperture', 'motion' or
  'gaussian_aperture_motion', depth of field in the moving camera), 'image_dir' and the kind's
  parameters ('F', 'A' in dataset units for the lens kinds; 'xi' for the motion kinds), as
  scripts/make_synthetic_scene.py writes them. Any kind is returned (and `load_ground_truth`
  reads any), so callers choose the kinds they can score.
  """
  path = os.path.join(data_dir, GROUND_TRUTH_FILE)
  meta = _read_json(path)
  settings = meta.get('settings') if isinstance(meta, dict) else None
  if not isinstance(settings, list):
    raise FilteredNerfError(f'{path}: missing list field "settings"')
  for i, setting in enumerate(settings):
    for field in ('name', 'kind', 'image_dir'):
      if not isinstance(setting, dict) or field not in setting:
        raise FilteredNerfError(f'{path}: settings[{i}] has no field "{field}"')
  return settings


def load_ground_truth(data_dir: str, setting: dict, num_views: int,
                      background: tuple[float, float, float]) -> np.ndarray:
  """The ground-truth images [N, H, W, 3] (linear RGB, composited) of a setting's test views."""
  paths = [os.path.join(data_dir, setting['image_dir'], f'r_{i:03d}.png') for i in range(num_views)]
  background_linear = image_lib.srgb_to_linear(np.asarray(background, np.float32))
  return read_images(paths, setting['name'], background_linear)
