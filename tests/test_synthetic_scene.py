"""Tests for scripts/make_synthetic_scene.py: camera conventions, lens shear, the combined
lens-and-motion kernel, committed data."""

import json
import os

import cv2
import numpy as np
import pytest

from scripts import make_synthetic_scene as mss

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENE_DIR = os.path.join(REPO, 'data', 'stilllife')

try:
  import mitsuba  # pylint: disable=unused-import
  HAVE_MITSUBA = True
except ImportError:
  HAVE_MITSUBA = False
needs_mitsuba = pytest.mark.skipif(not HAVE_MITSUBA, reason='mitsuba 3 is not importable')


def _pinhole_project(c2w, point, camera_angle_x, width, height):
  """Independent pinhole projection, OpenGL camera: continuous (column, row) pixel coords."""
  p = np.linalg.inv(c2w) @ np.r_[point, 1.0]
  f = 0.5 * width / np.tan(0.5 * camera_angle_x)
  return np.array([width / 2 + f * p[0] / -p[2], height / 2 - f * p[1] / -p[2]])


def _ray_depth_point(ray, c2w, depth):
  """Point of a Mitsuba ray at camera-frame depth `depth` (OpenGL pose c2w), world coords."""
  o, d = np.array(ray.o, np.float64), np.array(ray.d, np.float64)
  axis = -c2w[:3, 2]  # Optical axis (world).
  t = (depth - (o - c2w[:3, 3]) @ axis) / (d @ axis)
  return o + t * d


@needs_mitsuba
@pytest.mark.parametrize('point', [(0.3, -0.2, 0.4), (-0.35, 0.25, 0.1)])
def test_mitsuba_render_matches_opengl_pinhole_projection(point):
  mi = mss._mi()
  width = height = 32
  c2w = mss.look_at_opengl(np.array([2.5, 1.5, 1.8]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  scene = mi.load_dict({
      'type': 'scene', 'integrator': {'type': 'path', 'max_depth': 1},
      'dot': {'type': 'sphere', 'center': list(point), 'radius': 0.03,
              'emitter': {'type': 'area', 'radiance': {'type': 'rgb', 'value': 100.0}}}})
  sensor = mss.make_sensor(mi, c2w, width, height, spp=64)
  img = np.array(mi.render(scene, sensor=sensor, spp=64))[..., :3].sum(-1)
  assert img.max() > 0, 'the bright dot is not in the image'
  rows, cols = np.mgrid[:height, :width]
  centroid = np.array([(cols * img).sum(), (rows * img).sum()]) / img.sum() + 0.5
  expected = _pinhole_project(c2w, np.asarray(point), mss.CAMERA_ANGLE_X, width, height)
  brightest = np.unravel_index(np.argmax(img), img.shape)[::-1] + np.array([0.5, 0.5])
  assert np.linalg.norm(brightest - expected) < 1.0
  np.testing.assert_allclose(centroid, expected, atol=0.25)
  # The check can fail: a mirrored image (a wrong axis flip) would be far from the projection.
  assert np.abs(expected - np.array([width, height]) / 2).min() > 2.0
  # The script's own projection agrees with the independent one.
  uv, depth = mss.project_points(c2w, np.asarray([point]), mss.CAMERA_ANGLE_X, width, height)
  np.testing.assert_allclose(uv[0], expected, atol=1e-9)
  assert depth[0] > 0


def test_opengl_to_mitsuba_is_rotation_about_y():
  c2w = mss.look_at_opengl(np.array([1.0, -3.0, 2.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  m = mss.opengl_to_mitsuba(c2w)
  np.testing.assert_allclose(m[:3, 2], -c2w[:3, 2])  # Mitsuba looks down its +z.
  np.testing.assert_allclose(m[:3, 0], -c2w[:3, 0])
  np.testing.assert_allclose(m[:3, 1], c2w[:3, 1])
  np.testing.assert_allclose(m[:3, 3], c2w[:3, 3])
  assert np.isclose(np.linalg.det(m[:3, :3]), 1.0)


def test_gaussian_aperture_shear_keeps_focus_plane_fixed_pinhole_math():
  """A point at depth F projects to the same pixel for every lens point."""
  width, height, focus = 64, 48, 3.3
  cam_x = mss.CAMERA_ANGLE_X
  c2w = mss.look_at_opengl(np.array([3.0, 2.0, 1.5]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  f = mss.focal_px(cam_x, width)
  rng = np.random.default_rng(0)
  pixels = rng.uniform([0, 0], [width, height], (10, 2))
  # Points at depth F on the chief rays of the pixels (camera frame, then world).
  p_cam = np.stack([(pixels[:, 0] - width / 2) / f * focus, -(pixels[:, 1] - height / 2) / f
                    * focus, -focus * np.ones(10)], -1)
  p_world = p_cam @ c2w[:3, :3].T + c2w[:3, 3]
  behind = p_world + 0.7 * (p_world - c2w[:3, 3])  # Same pixels, not at depth F.
  for lens in 0.3 * mss.gaussian_lens_points(16):
    ox, oy = mss.principal_point_offset(lens, focus, cam_x, width, height)
    moved = c2w.copy()
    moved[:3, 3] += c2w[:3, :3] @ np.r_[lens, 0.0]
    uv, _ = mss.project_points(moved, p_world, cam_x, width, height)
    # Mitsuba's principal point offset moves the projection by (-ox W, -oy H).
    uv = uv - np.array([ox * width, oy * height])
    np.testing.assert_allclose(uv, pixels, atol=1e-9)
    uv_behind, _ = mss.project_points(moved, behind, cam_x, width, height)
    uv_behind = uv_behind - np.array([ox * width, oy * height])
    if np.linalg.norm(lens) > 0.05:
      assert np.abs(uv_behind - pixels).max() > 0.1  # Out of focus: the shear is not trivial.


@needs_mitsuba
def test_gaussian_aperture_shear_in_mitsuba_sensor():
  """Mitsuba rays of a moved, offset perspective sensor pass through the chief in-focus point."""
  mi = mss._mi()
  width, height, focus = 64, 48, 3.3
  cam_x = mss.CAMERA_ANGLE_X
  c2w = mss.look_at_opengl(np.array([3.0, 2.0, 1.5]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  chief = mss.make_sensor(mi, c2w, width, height, 4)
  for lens in [np.array([0.3, 0.0]), np.array([0.0, -0.25]), np.array([-0.2, 0.15])]:
    ox, oy = mss.principal_point_offset(lens, focus, cam_x, width, height)
    moved = c2w.copy()
    moved[:3, 3] += c2w[:3, :3] @ np.r_[lens, 0.0]
    sensor = mss.make_sensor(mi, moved, width, height, 4, principal_offset=(ox, oy))
    for pos in [(0.5, 0.5), (0.1, 0.2), (0.9, 0.7)]:
      ray_c, _ = chief.sample_ray(0.0, 0.5, mi.Point2f(*pos), mi.Point2f(0.5, 0.5))
      ray_m, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(*pos), mi.Point2f(0.5, 0.5))
      p_chief = _ray_depth_point(ray_c, c2w, focus)
      p_moved = _ray_depth_point(ray_m, c2w, focus)
      np.testing.assert_allclose(p_moved, p_chief, atol=2e-5)
      # And the moved ray does start at the moved centre (up to Mitsuba's near clip).
      o_cam = np.linalg.inv(moved) @ np.r_[np.array(ray_m.o), 1.0]
      np.testing.assert_allclose(o_cam[:2], 0.0, atol=0.02)


@needs_mitsuba
def test_thinlens_focus_distance_is_depth_along_axis():
  """Rays through every aperture point of a pixel meet at camera-frame depth focus_distance."""
  mi = mss._mi()
  focus = 3.7
  c2w = mss.look_at_opengl(np.array([3.0, -2.0, 2.0]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  sensor = mss.make_sensor(mi, c2w, 64, 64, 4, aperture_radius=0.3, focus_depth=focus)
  for pos in [(0.05, 0.1), (0.5, 0.5), (0.95, 0.8)]:
    meets = [_ray_depth_point(sensor.sample_ray(0.0, 0.5, mi.Point2f(*pos), mi.Point2f(*ap))[0],
                              c2w, focus) for ap in [(0.1, 0.2), (0.9, 0.5), (0.4, 0.95)]]
    np.testing.assert_allclose(meets[1], meets[0], atol=2e-5)
    np.testing.assert_allclose(meets[2], meets[0], atol=2e-5)


def test_gaussian_lens_points_are_standard_normal():
  u = mss.gaussian_lens_points(256)
  np.testing.assert_allclose(np.mean(np.sum(u**2, -1)), 2.0, rtol=1e-12)
  np.testing.assert_allclose(u.mean(0), 0.0, atol=0.02)
  np.testing.assert_allclose(np.cov(u.T, bias=True), np.eye(2), atol=0.03)
  np.testing.assert_allclose(mss.stratified_times(4), [-0.375, -0.125, 0.125, 0.375])


def test_rgba8_is_straight_alpha_srgb():
  lin = np.array([0.2, 0.5, 0.8])
  premult = np.zeros((1, 3, 4))
  premult[0, 0] = np.r_[lin * 0.5, 0.5]
  premult[0, 1] = np.r_[lin, 1.0]
  rgba8 = mss.to_rgba8(premult)
  np.testing.assert_array_equal(rgba8[0, 0, :3], rgba8[0, 1, :3])  # Un-premultiplied.
  assert rgba8[0, 0, 3] == 128 and rgba8[0, 2, 3] == 0
  np.testing.assert_allclose(mss.srgb_decode(rgba8[0, 1, :3] / 255.0), lin, atol=4e-3)


def test_write_png_atomic_round_trip(tmp_path):
  img = np.random.default_rng(0).integers(0, 256, (5, 7, 4), dtype=np.uint8)
  path = str(tmp_path / 'sub' / 'r_000.png')
  mss.write_png_atomic(path, img)
  back = cv2.imread(path, cv2.IMREAD_UNCHANGED)[..., [2, 1, 0, 3]]
  np.testing.assert_array_equal(back, img)
  assert os.listdir(tmp_path / 'sub') == ['r_000.png']


def test_bad_flags_raise_project_error():
  with pytest.raises(mss.errors.FilteredNerfError, match='--spp'):
    mss.parse_args(['--out', 'x', '--spp', '100'])
  with pytest.raises(mss.errors.FilteredNerfError, match='--gt_samples'):
    mss.parse_args(['--out', 'x', '--gt_spp', '1024', '--gt_samples', '100'])


def _check_scene_dir(scene_dir, n_expected=None):
  """Checks the files of a generated scene; returns (scene, settings, transforms)."""
  with open(os.path.join(scene_dir, 'scene.json')) as f:
    scene = json.load(f)
  for key in ['generator', 'mitsuba_version', 'image_size', 'spp', 'near', 'far', 'background',
              'noise_psnr_db', 'reference_points']:
    assert key in scene, key
  assert 0 < scene['near'] < scene['far']
  transforms = {}
  for split in ['train', 'val', 'test']:
    with open(os.path.join(scene_dir, f'transforms_{split}.json')) as f:
      meta = json.load(f)
    assert meta['camera_angle_x'] > 0
    if n_expected:
      assert len(meta['frames']) == n_expected[split]
    for frame in meta['frames']:
      assert frame['file_path'].startswith(f'./{split}/')
      assert np.asarray(frame['transform_matrix']).shape == (4, 4)
      img = cv2.imread(os.path.join(scene_dir, frame['file_path'] + '.png'),
                       cv2.IMREAD_UNCHANGED)
      assert img is not None and img.shape == (*scene['image_size'][::-1], 4)
    transforms[split] = meta
  with open(os.path.join(scene_dir, 'gt', 'settings.json')) as f:
    settings = json.load(f)['settings']
  kinds = {s['kind'] for s in settings}
  assert kinds == {'thinlens_disk', 'gaussian_aperture', 'motion', 'gaussian_aperture_motion'}
  for s in settings:
    for i in range(len(transforms['test']['frames'])):
      assert os.path.isfile(os.path.join(scene_dir, s['image_dir'], f'r_{i:03d}.png')), s['name']
    assert s['renders_averaged'] >= 1 and s['spp'] >= 1 and 'noise_psnr_db' in s
    if s['kind'] in ('motion', 'gaussian_aperture_motion'):
      assert len(s['xi']) == 6 and s['s_range'] == [-0.5, 0.5] and 'streak_px_median' in s
    if s['kind'] != 'motion':
      assert s['F'] > 0 and s['A'] > 0 and 'blur_px' in s
  leftovers = [n for _, _, files in os.walk(scene_dir) for n in files if n.startswith('.tmp_')]
  assert not leftovers
  return scene, settings, transforms


@pytest.mark.skipif(not os.path.isfile(os.path.join(SCENE_DIR, 'scene.json')),
                    reason='data/stilllife has not been generated')
def test_committed_scene_is_complete_and_reference_points_are_opaque():
  scene, settings, transforms = _check_scene_dir(
      SCENE_DIR, {'train': 100, 'val': 4, 'test': 8})
  width, height = scene['image_size']
  cam_x = transforms['train']['camera_angle_x']
  points = np.array(list(scene['reference_points'].values()))
  checked = 0
  for frame in transforms['train']['frames'][:4]:
    rgba = cv2.imread(os.path.join(SCENE_DIR, frame['file_path'] + '.png'),
                      cv2.IMREAD_UNCHANGED)
    uv, depth = mss.project_points(np.asarray(frame['transform_matrix']), points, cam_x, width,
                                   height)
    for (u, v), t in zip(uv, depth):
      if t > 0 and 0 <= u < width and 0 <= v < height:
        assert rgba[int(v), int(u), 3] / 255.0 > 0.5
        checked += 1
  assert checked >= 10
  # The corners of a view are background (transparent): the scene is bounded.
  assert rgba[0, 0, 3] == 0 and rgba[-1, -1, 3] == 0
  assert scene['noise_psnr_db'] > 42
  # Settings span the requested blur sizes.
  disk = [s['blur_px'] for s in settings if s['kind'] == 'thinlens_disk']
  streak = [s['streak_px_median'] for s in settings if s['kind'] == 'motion']
  assert min(disk) <= 0.6 and max(disk) >= 4 and min(streak) <= 0.6 and max(streak) >= 4


@needs_mitsuba
def test_quick_generation_writes_all_files(tmp_path):
  out = str(tmp_path / 'scene')
  assert mss.main(['--out', out, '--quick']) == 0
  scene, settings, _ = _check_scene_dir(out, {'train': 2, 'val': 1, 'test': 1})
  assert scene['image_size'] == [16, 16]
  assert len(settings) == 18
  # --only_gt re-renders settings into the existing scene and gives the full generation's files.
  settings_path = os.path.join(out, 'gt', 'settings.json')
  with open(settings_path, 'rb') as f:
    full_json = f.read()
  names = ['dof_motion_s0', 'dof_motion_s1']
  images = {}
  for name in names:
    path = os.path.join(out, 'gt', name, 'r_000.png')
    with open(path, 'rb') as f:
      images[path] = f.read()
    os.remove(path)
  meta = json.loads(full_json)
  meta['settings'] = [s for s in meta['settings'] if s['name'] not in names]
  mss.write_json_atomic(settings_path, meta)
  with open(os.path.join(out, 'gt', 'dof_gauss_s0', 'r_000.png'), 'rb') as f:
    untouched = f.read()
  assert mss.main(['--out', out, '--quick', '--only_gt', ','.join(names)]) == 0
  with open(settings_path, 'rb') as f:
    assert f.read() == full_json
  for path, data in images.items():
    with open(path, 'rb') as f:
      assert f.read() == data, path
  with open(os.path.join(out, 'gt', 'dof_gauss_s0', 'r_000.png'), 'rb') as f:
    assert f.read() == untouched
  _check_scene_dir(out, {'train': 2, 'val': 1, 'test': 1})
  # Flags that would change the ground truth, and unknown names, are refused.
  assert mss.main(['--out', out, '--quick', '--seed', '1', '--only_gt', names[0]]) == 1
  assert mss.main(['--out', out, '--quick', '--only_gt', 'dof_motion_s9']) == 1


def _pixel_rays(c2w, pixels, width, height, offset=(0.0, 0.0)):
  """Rays (origins, directions with camera-frame z = -1) of continuous pixel coordinates [N, 2]
  of a pinhole camera with a Mitsuba principal point offset (see `principal_point_offset`)."""
  f = mss.focal_px(mss.CAMERA_ANGLE_X, width)
  d_cam = np.stack([(pixels[:, 0] - width / 2 + offset[0] * width) / f,
                    -(pixels[:, 1] - height / 2 + offset[1] * height) / f,
                    -np.ones(len(pixels))], -1)
  return np.broadcast_to(c2w[:3, 3], d_cam.shape), d_cam @ c2w[:3, :3].T


def _combined_setting(focus, aperture, xi, n):
  return {'kind': 'gaussian_aperture_motion', 'renders_averaged': n, 'F': focus, 'A': aperture,
          'xi': list(xi)}


_C2W = mss.look_at_opengl(np.array([3.0, -2.0, 1.8]), np.zeros(3), np.array([0.0, 0.0, 1.0]))


def test_dof_motion_times_pair_lens_radius_and_time_as_hammersley():
  for n in [1, 4, 16, 256]:
    s = mss.dof_motion_times(n)
    np.testing.assert_allclose(np.sort(s), mss.stratified_times(n))  # A permutation.
    radius_stratum, time_stratum = np.arange(n), np.round((s + 0.5) * n - 0.5).astype(int)
    bits = n.bit_length() - 1
    for k in range(bits + 1):  # Every elementary box of n cells holds exactly one render.
      box = (radius_stratum >> (bits - k)) * (1 << (bits - k)) + (time_stratum >> k)
      assert len(set(box.tolist())) == n, (n, k)
  u, s = mss.gaussian_lens_points(256), mss.dof_motion_times(256)
  # Lens point and time are nearly uncorrelated.
  assert np.abs(u.T @ s / 256 / np.std(s)).max() < 0.01
  with pytest.raises(ValueError):
    mss.dof_motion_times(12)


def test_dof_motion_reduces_to_motion_at_zero_aperture_and_to_gaussian_at_zero_twist():
  width, height, n = 24, 16, 16
  xi = [0.03, -0.05, 0.04, 0.2, 0.1, -0.15]
  motion = mss.gt_render_cameras({'kind': 'motion', 'renders_averaged': n, 'xi': xi}, _C2W,
                                 mss.CAMERA_ANGLE_X, width, height)
  combined = mss.gt_render_cameras(_combined_setting(3.1, 0.0, xi, n), _C2W, mss.CAMERA_ANGLE_X,
                                   width, height)
  # A = 0: the same poses as the motion kind, in another order, and no principal point shift.
  matched = []
  for pose, offset in combined:
    assert offset == (0.0, 0.0)
    dist = [np.abs(pose - other).max() for other, _ in motion]
    matched.append(int(np.argmin(dist)))
    assert min(dist) < 1e-12
  assert sorted(matched) == list(range(n))
  # xi = 0: exactly the gaussian_aperture kind's cameras, in the same order (same seeds).
  gauss = mss.gt_render_cameras({'kind': 'gaussian_aperture', 'renders_averaged': n, 'F': 3.1,
                                 'A': 0.2}, _C2W, mss.CAMERA_ANGLE_X, width, height)
  combined = mss.gt_render_cameras(_combined_setting(3.1, 0.2, [0.0] * 6, n), _C2W,
                                   mss.CAMERA_ANGLE_X, width, height)
  for (pose, offset), (pose_g, offset_g) in zip(combined, gauss):
    np.testing.assert_array_equal(pose, pose_g)
    assert offset == offset_g
  # Both on: the cameras differ from either (the check above can fail).
  both = mss.gt_render_cameras(_combined_setting(3.1, 0.2, xi, n), _C2W, mss.CAMERA_ANGLE_X,
                               width, height)
  assert min(np.abs(p - q).max() for (p, _), (q, _) in zip(both, gauss)) > 1e-3
  assert min(np.abs(p - q[0]).max() for p, _ in both for q in motion) > 1e-3


def test_dof_motion_cameras_are_the_monte_carlo_renderers_rays():
  """A Monte Carlo ray of perturb_in_order (motion, then the lens in the moved camera) is the ray
  of the same pixel in the ground-truth camera for its exposure time and lens point."""
  import jax  # pylint: disable=g-import-not-at-top
  from internal import camera_utils, filters, se3_blur  # pylint: disable=g-import-not-at-top
  width, height, focus, aperture = 32, 24, 3.2, 0.3
  xi = np.array([0.25, -0.3, 0.2, 0.3, 0.1, -0.2])  # Large, so that the order matters.
  rng = np.random.default_rng(0)
  pixels = rng.uniform([0, 0], [width, height], (64, 2))
  origins, directions = _pixel_rays(_C2W, pixels, width, height)
  n = len(pixels)
  with jax.enable_x64(True):
    rays = camera_utils.Rays(
        origins=np.array(origins), directions=directions,
        viewdirs=directions / np.linalg.norm(directions, axis=-1, keepdims=True),
        radii=np.full((n, 1), 0.01), near=np.full((n, 1), 2.0), far=np.full((n, 1), 6.0),
        cam_rotation=np.broadcast_to(_C2W[:3, :3], (n, 3, 3)),
        lens=np.tile([focus, aperture], (n, 1)), motion=np.tile(xi, (n, 1)))
    lens_filter = filters.LensFilter(aperture_shape='gaussian').with_scene(2.0, 6.0, 1.0)
    motion_filter = filters.MotionFilter().with_scene(2.0, 6.0, 1.0)
    mc = filters.perturb_in_order((lens_filter, motion_filter), jax.random.PRNGKey(3), rays)
    mc_origins, mc_directions = np.asarray(mc.origins), np.asarray(mc.directions)
    # Each ray's exposure time, from its moved camera axes R exp(s omega).
    omega = np.asarray(se3_blur.so3_log(_C2W[:3, :3].T @ np.asarray(mc.cam_rotation)))
    s = omega @ xi[:3] / (xi[:3] @ xi[:3])
  assert np.abs(s).max() <= 0.5 and np.std(s) > 0.1
  moved = mss._moved_poses(_C2W, xi, s)
  for k in range(n):
    lens = mc_origins[k] - moved[k, :3, 3]
    lens_cam = moved[k, :3, :3].T @ lens
    # The lens point lies in the MOVED camera's lens plane (a lens applied before the motion,
    # in T0's plane, would be off it by ~|s omega| |a|).
    assert abs(lens_cam[2]) < 1e-9
    pose, offset = mss.lens_shifted_pose(moved[k], lens_cam[:2], focus, mss.CAMERA_ANGLE_X,
                                         width, height)
    gt_origin, gt_direction = _pixel_rays(pose, pixels[k:k + 1], width, height, offset)
    np.testing.assert_allclose(gt_origin[0], mc_origins[k], atol=1e-9)
    np.testing.assert_allclose(gt_direction[0], mc_directions[k], atol=1e-9)
  # gt_render_cameras builds its cameras the same way, at its own times and lens points.
  cams = mss.gt_render_cameras(_combined_setting(focus, aperture, xi, 4), _C2W,
                               mss.CAMERA_ANGLE_X, width, height)
  moved = mss._moved_poses(_C2W, xi, mss.dof_motion_times(4))
  for (pose, offset), m, u in zip(cams, moved, mss.gaussian_lens_points(4)):
    expected = mss.lens_shifted_pose(m, aperture * u, focus, mss.CAMERA_ANGLE_X, width, height)
    np.testing.assert_array_equal(pose, expected[0])
    assert offset == expected[1]


@needs_mitsuba
def test_dof_motion_renders_reduce_to_motion_and_gaussian_aperture():
  """Small renders of the real scene: the combined kind at xi = 0 is the gaussian_aperture image
  (bit for bit) and at A = 0 the motion image (up to Monte Carlo noise)."""
  mi = mss._mi()
  scenes = mss.build_scenes(mi)
  width = height = 16
  c2w = mss.look_at_opengl(np.array([2.8, -2.4, 1.9]), np.zeros(3), np.array([0.0, 0.0, 1.0]))
  xi = [0.0, 0.0, 0.0, 0.5, 0.2, 0.0]
  common = {'renders_averaged': 16, 'spp_per_render': 16, 'spp': 256}

  def render(seed=7, **setting):
    return mss.render_gt_image(mi, scenes, dict(common, **setting), c2w, mss.CAMERA_ANGLE_X,
                               width, height, seed=seed)

  gauss = render(kind='gaussian_aperture', F=3.5, A=0.2)
  np.testing.assert_array_equal(
      render(kind='gaussian_aperture_motion', F=3.5, A=0.2, xi=[0.0] * 6), gauss)
  # A = 0 renders the motion kind's poses with other sampler seeds: the two differ by about as
  # much as the motion image and itself with other seeds do, far less than motion blur does.
  motion = render(kind='motion', xi=xi)
  noise = np.abs(render(seed=8, kind='motion', xi=xi) - motion).mean()
  blur = np.abs(render(kind='motion', xi=[0.0] * 6) - motion).mean()
  assert noise < 0.2 * blur, (noise, blur)
  error = np.abs(render(kind='gaussian_aperture_motion', F=3.5, A=0.0, xi=xi) - motion).mean()
  assert error < 2 * noise, (error, noise)
