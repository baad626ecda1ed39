"""Scores a trained model on a split: python eval.py --gin_configs=configs/cpu.gin [--split test].

Renders each view once (deterministic samples), computes PSNR and SSIM on 8-bit sRGB against the
split's images, and writes them (per view and mean) to a JSON, by default
<checkpoint_dir>/eval_<split>.json.
"""

import argparse
import json
import os
import platform
import sys

from internal import cli
from internal import configs
from internal import evaluation
from internal import train_utils


def main(argv: list[str]) -> None:
  parser = argparse.ArgumentParser(description=__doc__)
  cli.add_gin_flags(parser)
  parser.add_argument('--split', default='test', help='split to score (default: test)')
  parser.add_argument('--out', default=None, help='JSON path (default: in the checkpoint dir)')
  args = parser.parse_args(argv)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, args.split)
  model, params, step = cli.load_trained_model(config, split)
  render_fn = train_utils.make_render_fn(model, params)
  result = evaluation.evaluate_split(render_fn, split, config.render_chunk_size,
                                     desc=f'eval {args.split}')
  result.update(split=args.split, step=step, checkpoint_dir=config.checkpoint_dir,
                machine=platform.processor() or platform.machine())
  out = args.out or os.path.join(config.checkpoint_dir, f'eval_{args.split}.json')
  cli.write_text_atomic(out, json.dumps(result, indent=2) + '\n')
  print(f'{args.split}: PSNR {result["mean"]["psnr"]:.2f} dB, SSIM {result["mean"]["ssim"]:.4f} '
        f'over {len(result["views"])} views (step {step}) -> {out}')


if __name__ == '__main__':
  cli.run(main, sys.argv[1:])
