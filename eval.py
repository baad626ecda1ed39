"""Scores renders: PSNR and SSIM on 8-bit sRGB, per view and mean, written to a JSON.

  python eval.py --gin_configs=configs/cpu.gin [--split test]
      renders each view of the split once (sharp) and scores it against the split's images;
      default output <checkpoint_dir>/eval_<split>.json.
  python eval.py --gin_configs=configs/dof.gin --renders renders/dof --setting dof_gauss_s3 ...
      scores a render.py output folder (DIR/{index:03d}.png, test views in order) against the
      scene's ground truth for each named setting of gt/settings.json (repeat --renders and
      --setting in pairs); default output DIR/eval_<setting>.json.
"""

import argparse
import json
import os
import platform
import sys

import numpy as np

from internal import cli
from internal import configs
from internal import datasets
from internal import evaluation
from internal import image
from internal import train_utils


def main(argv: list[str]) -> None:
  parser = cli.ArgumentParser(description=__doc__)
  cli.add_gin_flags(parser)
  parser.add_argument('--split', default='test', help='split to score (default: test)')
  parser.add_argument('--out', default=None, help='JSON path (default: in the checkpoint dir)')
  parser.add_argument('--renders', action='append', default=[],
                      help='a render.py output folder to score against ground truth (repeatable)')
  parser.add_argument('--setting', action='append', default=[],
                      help='the ground-truth setting each --renders folder shows (repeatable)')
  args = parser.parse_args(argv)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, args.split)
  if args.renders or args.setting:
    score_render_folders(config, split, args)
    return
  model, params, step = cli.load_trained_model(config, split)
  render_fn = train_utils.make_render_fn(model, params)
  result = evaluation.evaluate_split(render_fn, split, config.render_chunk_size,
                                     desc=f'eval {args.split}')
  result.update(split=args.split, step=step, checkpoint_dir=config.checkpoint_dir,
                machine=platform.processor() or platform.machine())
  # A chosen older checkpoint's scores do not overwrite the newest one's.
  suffix = '' if config.checkpoint_step is None else f'_step{step}'
  out = args.out or os.path.join(config.checkpoint_dir, f'eval_{args.split}{suffix}.json')
  cli.write_text_atomic(out, json.dumps(result, indent=2) + '\n')
  print(f'{args.split}: PSNR {result["mean"]["psnr"]:.2f} dB, SSIM {result["mean"]["ssim"]:.4f} '
        f'over {len(result["views"])} views (step {step}) -> {out}')


def score_render_folders(config: configs.Config, split: datasets.SceneSplit,
                         args: argparse.Namespace) -> None:
  """Scores each --renders folder against the ground truth of its --setting."""
  if len(args.renders) != len(args.setting):
    raise cli.flag_error('--setting', f'give one per --renders folder ({len(args.renders)} '
                         f'folders, {len(args.setting)} settings)')
  if args.out and len(args.renders) > 1:
    raise cli.flag_error('--out', 'one --out for several --renders folders would overwrite')
  settings = {s['name']: s for s in datasets.ground_truth_settings(config.data_dir)}
  background = np.asarray(image.srgb_to_linear(np.asarray(config.background, np.float32)))
  for folder, name in zip(args.renders, args.setting):
    if name not in settings:
      raise cli.flag_error('--setting', f'{name!r} is not in {config.data_dir}/gt/settings.json '
                           f'(known: {", ".join(settings)})')
    ground_truth = datasets.load_ground_truth(config.data_dir, settings[name], len(split.names),
                                              config.background)
    paths = [os.path.join(folder, f'{i:03d}.png') for i in range(len(split.names))]
    renders = datasets.read_images(paths, folder, background)
    result = dict(evaluation.score_images(split.names, renders, ground_truth),
                  setting=settings[name], renders=folder)
    means = result['mean']
    out = args.out or os.path.join(folder, f'eval_{name}.json')
    cli.write_text_atomic(out, json.dumps(result, indent=2) + '\n')
    print(f'{name}: PSNR {means["psnr"]:.2f} dB, SSIM {means["ssim"]:.4f} ({folder}) -> {out}')


if __name__ == '__main__':
  cli.run(main, sys.argv[1:])
