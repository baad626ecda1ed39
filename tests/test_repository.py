"""The repository stays small enough to copy whole: a GPU check sends the tracked tree, and a
few wheels beside it, to a machine that takes 64 MiB at most. Most of the tree is the PNGs of
benchmarks/results, so the PNGs the benchmarks write are compressed (`render.write_png`)."""

import os
import shutil
import subprocess

import cv2
import numpy as np
import pytest

import render

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Room left for the wheels of a GPU check (gin-config: 0.06 MiB) and for growth.
TRACKED_BUDGET_MIB = 48


def tracked_sizes() -> dict[str, int]:
  """Bytes of every file git tracks, by path relative to the repository."""
  listing = subprocess.run(['git', 'ls-files', '-z'], cwd=REPO, capture_output=True,
                           check=True).stdout.decode()
  paths = [p for p in listing.split('\0') if p]
  return {p: os.path.getsize(os.path.join(REPO, p)) for p in paths
          if os.path.isfile(os.path.join(REPO, p))}


def in_a_git_checkout() -> bool:
  return shutil.which('git') is not None and subprocess.run(
      ['git', 'rev-parse', '--is-inside-work-tree'], cwd=REPO, capture_output=True).returncode == 0


@pytest.mark.skipif(not in_a_git_checkout(), reason='not a git checkout (an unpacked sdist)')
def test_the_tracked_tree_stays_under_its_budget():
  sizes = tracked_sizes()
  total = sum(sizes.values()) / 2**20
  largest = sorted(sizes.items(), key=lambda item: -item[1])[:5]
  assert total <= TRACKED_BUDGET_MIB, (
      f'tracked files hold {total:.1f} MiB, over {TRACKED_BUDGET_MIB}: largest '
      + ', '.join(f'{p} ({s / 2**20:.2f} MiB)' for p, s in largest))


def test_write_png_compresses_contact_sheets_and_round_trips(tmp_path):
  # Smooth 64 x 64 renders with a little noise, magnified as the benchmarks' sheets magnify them.
  rng = np.random.default_rng(0)
  ramp = np.linspace(0, 200, 64)
  frames = [np.clip(ramp[:, None, None] + ramp[None, :, None] * (i / 4)
                    + rng.normal(0, 3, (64, 64, 3)), 0, 255).astype(np.uint8) for i in range(4)]
  sheet = render.contact_sheet(frames, [f'frame {i}' for i in range(4)])
  path = os.path.join(tmp_path, 'sheet.png')
  render.write_png(path, sheet)
  ok, opencv_default = cv2.imencode('.png', sheet[..., ::-1])
  assert ok
  assert os.path.getsize(path) < 0.6 * len(opencv_default)
  np.testing.assert_array_equal(cv2.imread(path, cv2.IMREAD_UNCHANGED)[..., ::-1], sheet)
