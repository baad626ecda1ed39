"""Writes a COLMAP copy of a Blender scene, to train the same scene from COLMAP poses.

    python -m scripts.blender_to_colmap --data_dir data/lego --out data/lego_colmap

Output layout (what `datasets.load_split(..., dataset_format='colmap')` reads):
- `images/{name}`: every frame of every Blender split, `name` being its Blender file path
  relative to the data directory (e.g. `train/r_0.png`). Images are 8-bit sRGB RGB PNGs,
  composited over WHITE in linear RGB (`linear * alpha + 1 * (1 - alpha)`) and re-encoded: a
  transparent Blender scene loaded with background (1, 1, 1) gives the same pixels to 1/255.
- `sparse/0/{cameras,images,points3D,rigs,frames}.bin`, written by pycolmap: one PINHOLE camera
  per distinct (size, intrinsics), poses converted with `opengl_to_opencv_world_to_camera`
  (COLMAP world-to-camera, OpenCV axes), no 3D points.
- `split_{split}.txt`: the image names of each Blender split, in the Blender order.
- `scene.json`, copied when the Blender scene has one (near/far in dataset units stay valid,
  since the copy keeps the Blender frame: load it with normalize_poses=False).
"""

import argparse
import os
import shutil
import sys

import cv2
import numpy as np
import pycolmap

from internal import camera_utils
from internal import datasets
from internal import image as image_lib
from internal.errors import FilteredNerfError

BLENDER_SPLITS = ('train', 'val', 'test')


def blender_to_colmap(data_dir: str, out_dir: str) -> None:
  """Converts the Blender scene in `data_dir` to a COLMAP scene in `out_dir` (module docstring).

  Raises:
    FilteredNerfError: when the Blender scene is invalid or has no split at all.
  """
  splits = [s for s in BLENDER_SPLITS
            if os.path.isfile(os.path.join(data_dir, f'transforms_{s}.json'))]
  if not splits:
    raise FilteredNerfError(
        f'{os.path.abspath(data_dir)}: no transforms_{{train,val,test}}.json to convert')
  model = pycolmap.Reconstruction()
  camera_ids = {}
  for split in splits:
    # Near/far do not matter here; the poses stay in the Blender frame.
    scene = datasets.load_split(data_dir, split, 'blender', background=(1.0, 1.0, 1.0),
                                near=0.0, far=1.0, normalize_poses=False)
    for name, linear, camtoworld, intrinsics in zip(
        scene.names, scene.images, scene.camtoworlds, scene.intrinsics):
      path = os.path.join(out_dir, 'images', name)
      os.makedirs(os.path.dirname(path), exist_ok=True)
      cv2.imwrite(path, image_lib.quantize_srgb(linear)[..., ::-1])
      key = (scene.width, scene.height) + tuple(float(x) for x in intrinsics)
      if key not in camera_ids:
        camera_ids[key] = len(camera_ids) + 1
        model.add_camera_with_trivial_rig(pycolmap.Camera(
            model='PINHOLE', width=scene.width, height=scene.height,
            params=np.asarray(intrinsics, np.float64), camera_id=camera_ids[key]))
      world_to_camera = camera_utils.opengl_to_opencv_world_to_camera(camtoworld)
      model.add_image_with_trivial_frame(
          pycolmap.Image(name=name, camera_id=camera_ids[key], image_id=model.num_images() + 1),
          pycolmap.Rigid3d(world_to_camera))
    with open(os.path.join(out_dir, f'split_{split}.txt'), 'w') as f:
      f.writelines(name + '\n' for name in scene.names)
  sparse_dir = os.path.join(out_dir, 'sparse', '0')
  os.makedirs(sparse_dir, exist_ok=True)
  model.write(sparse_dir)
  scene_json = os.path.join(data_dir, datasets.SCENE_FILE)
  if os.path.isfile(scene_json):
    shutil.copyfile(scene_json, os.path.join(out_dir, datasets.SCENE_FILE))


def main(argv: list[str] | None = None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument('--data_dir', required=True, help='Blender scene directory.')
  parser.add_argument('--out', required=True, help='COLMAP scene directory to write.')
  args = parser.parse_args(argv)
  try:
    blender_to_colmap(args.data_dir, args.out)
  except FilteredNerfError as e:
    print(f'error: {e}', file=sys.stderr)
    return 1
  return 0


if __name__ == '__main__':
  sys.exit(main())
