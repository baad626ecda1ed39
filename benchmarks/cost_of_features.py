"""What a filter costs when a scene does not use it, side by side in one run; and scaling.

  python benchmarks/cost_of_features.py --quick --rounds 15   # CPU, 14 minutes with 3 builds
  python benchmarks/cost_of_features.py --gin_bindings="Config.data_dir='...'"   # another scene

Variants (every one with the L2 loss, so only the filters differ; the filtered MLE loss is
timed as a row of its own):
  plain            configs/cpu.gin
  lens_not_enabled configs/dof.gin with Model.filters = (): the lens code exists, the config
                   does not enable it (must be the same graph as plain)
  lens             configs/dof.gin, rendered at A = 0, trained with every ray sharp
  motion           configs/motion.gin, zero twist, every training ray sharp
  lens_and_motion  configs/dof_motion.gin, both at their identity
  filtered_mle     configs/cpu.gin with the filtered MLE loss instead of L2
Each is compiled `--builds` times (separate executables and buffers: on the 2-core CPU separate
compilations of one graph ran up to 8% apart (medians over 15 rounds), so one build per variant
would mistake that for a cost) and each build is timed rendering a test view (one evaluation per
pixel; the fastest of `RENDER_REPEATS` renders in a row) and taking training steps, in rounds
over all builds in a new random order each round (per build, the median of its per-round ratios
to the plain builds' mean; per variant, the mean over its builds), so machine noise and a
build's place in the round hit all alike; FLOPs come from XLA's cost analysis of the compiled
render and step. Parameters are freshly initialised:
cost does not depend on what was learnt. Then render time against image size and step time
against batch size for the plain model. Writes benchmarks/results/<name>.{json,md,png}.
"""

import argparse
import dataclasses
import hashlib
import time

import jax
import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import render as render_command
from internal import camera_utils
from internal import cli
from internal import configs
from internal import models
from internal import train_utils

RENDER_REPEATS = 3  # Renders per variant and round; the fastest counts.
L2 = "Config.data_loss = 'mse'"
VARIANTS = {
    'plain': (['configs/cpu.gin'], [L2]),
    'lens_not_enabled': (['configs/dof.gin'], [L2, 'Model.filters = ()']),
    'lens': (['configs/dof.gin'], [L2, 'LensFilter.sharp_fraction = 1.0']),
    'motion': (['configs/motion.gin'], [L2, 'MotionFilter.sharp_fraction = 1.0']),
    'lens_and_motion': (['configs/dof_motion.gin'], [L2, 'LensFilter.sharp_fraction = 1.0',
                                                     'MotionFilter.sharp_fraction = 1.0']),
    'filtered_mle': (['configs/cpu.gin'], ["Config.data_loss = 'filtered_mle'"]),
}


@dataclasses.dataclass
class Variant:
  """One model's compiled render and train step, and its timings."""
  name: str
  config: configs.Config
  model: models.Model
  render_fn: object
  step_fn: object
  state: object
  batcher: train_utils.RayBatcher
  view: camera_utils.Rays
  render_seconds: list = dataclasses.field(default_factory=list)
  step_seconds: list = dataclasses.field(default_factory=list)
  costs: dict = dataclasses.field(default_factory=dict)  # 'render' / 'step' -> costs_of(...)


COSTS = {'flops': 'flops', 'bytes': 'bytes accessed'}  # Our key -> XLA's cost_analysis key.


def costs_of(jitted, *args) -> dict[str, float | str | None]:
  """XLA's FLOP count and bytes accessed of a jitted function's compiled graph for `args`
  (None where unreported): machine-independent measures of the work, free of timing noise; and
  'graph', a digest of the lowered program's text: equal digests are the same computation."""
  lowered = jitted.lower(*args)
  analysis = lowered.compile().cost_analysis()
  if isinstance(analysis, list):  # Older JAX: one dict per device program.
    analysis = analysis[0] if analysis else {}
  analysis = analysis or {}
  costs = {ours: float(analysis[xla]) if xla in analysis else None for ours, xla in COSTS.items()}
  costs['graph'] = hashlib.sha256(lowered.as_text().encode()).hexdigest()
  return costs


def step_costs(step_fn: train_utils.TrainStep, state: train_utils.TrainState,
               batch: train_utils.Batch) -> dict[str, float | str | None]:
  """costs_of a train step's two programs (its rays drawn, its update) added; 'graph' digests
  both graphs. XLA leaves out a cost a program has none of (a plain model's draw program, which
  moves no ray, reports no FLOPs), so a cost is None only where neither program reports it."""
  draw = costs_of(step_fn.draw, state.step, batch.rays)
  update = costs_of(step_fn.update, state, batch, step_fn.draw(state.step, batch.rays))
  reported = lambda cost: [p[cost] for p in (draw, update) if p[cost] is not None]
  costs = {cost: sum(reported(cost)) if reported(cost) else None for cost in COSTS}
  costs['graph'] = hashlib.sha256((draw['graph'] + update['graph']).encode()).hexdigest()
  return costs


def build(name: str, gin_configs: list[str], bindings: list[str], batch_size: int | None = None,
          with_costs: bool = True) -> Variant:
  config = configs.load_config(gin_configs, bindings)
  if batch_size is not None:
    config = dataclasses.replace(config, batch_size=batch_size)
  mesh = train_utils.make_mesh()
  train = cli.load_split(config, 'train')
  test = cli.load_split(config, 'test')
  model = train_utils.construct_model(config, train)
  state = train_utils.create_train_state(model, config, mesh)
  train_utils.clear_compiled_renders()  # Each build its own executable, as its step has.
  render_fn = train_utils.make_render_fn(model, state.params)
  step_fn = train_utils.TrainStep(model, config, mesh)
  batcher = train_utils.RayBatcher(train, config.batch_size, config.seed, mesh)
  variant = Variant(name, config, model, render_fn, step_fn, state, batcher, test.rays(0))
  first_chunk = jax.tree_util.tree_map(
      lambda x: np.asarray(x).reshape((-1,) + x.shape[2:])[:config.render_chunk_size],
      variant.view)
  if with_costs:
    variant.costs = {'render': costs_of(train_utils.compiled_render(model), state.params,
                                        first_chunk),
                     'step': step_costs(step_fn, state, batcher(0))}
  render_seconds(variant)  # Compile both before any timing.
  step_n(variant, 1)
  return variant


def render_seconds(variant: Variant, repeats: int = 1) -> float:
  """The fastest of `repeats` renders of the variant's view: the least disturbed by the machine."""
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    models.render_image(variant.render_fn, variant.view, variant.config.render_chunk_size)
    times.append(time.perf_counter() - start)
  return min(times)


def step_n(variant: Variant, num_steps: int) -> float:
  """Seconds per step over `num_steps` steps (batches prepared outside the timing)."""
  batches = [variant.batcher(int(variant.state.step) + i) for i in range(num_steps)]
  jax.block_until_ready(batches)
  start = time.perf_counter()
  for batch in batches:
    variant.state, _ = variant.step_fn(variant.state, batch)
  jax.block_until_ready(variant.state)
  return (time.perf_counter() - start) / num_steps


def overheads(variants: dict[str, list[Variant]]) -> dict:
  """Per variant: median times; per build, the median over rounds of the ratio of its time to
  the plain builds' mean time in the same round (minus 1); the overhead, the mean of those over
  the variant's builds (robust to a slow round, and each build's place in memory averaged)."""
  plain_mean = {what: np.mean([getattr(v, f'{what}_seconds') for v in variants['plain']], axis=0)
                for what in ('render', 'step')}  # [rounds] each.
  median = lambda xs: float(np.median(xs))
  base = variants['plain'][0]
  out = {}
  for name, builds in variants.items():
    first = builds[0]
    entry = {'render_seconds': median([v.render_seconds for v in builds]),
             'step_seconds': median([v.step_seconds for v in builds]),
             'builds': len(builds)}
    for what in ('render', 'step'):
      for cost in COSTS:
        entry[f'{what}_{cost}'] = first.costs[what][cost]
      entry[f'{what}_same_graph_as_plain'] = first.costs[what]['graph'] == base.costs[what]['graph']
      entry[f'{what}_build_ratios'] = [
          median(np.array(getattr(v, f'{what}_seconds')) / plain_mean[what]) - 1 for v in builds]
      if name != 'plain':
        entry[f'{what}_overhead'] = float(np.mean(entry[f'{what}_build_ratios']))
        for cost in COSTS:
          if first.costs[what][cost] and base.costs[what][cost]:
            entry[f'{what}_{cost}_overhead'] = (first.costs[what][cost] / base.costs[what][cost]
                                                - 1)
    out[name] = entry
  return out


def scaling(sizes: list[int], batches: list[int], rounds: int) -> dict:
  """Plain-model render time against image size and step time against batch size."""
  gin_configs, bindings = VARIANTS['plain']
  base = build('plain', gin_configs, bindings)
  fx, fy, cx, cy = cli.load_split(base.config, 'test').intrinsics[0]
  pose = cli.load_split(base.config, 'test').camtoworlds[0]
  width = base.view.origins.shape[1]
  render_rows = []
  for size in sizes:
    s = size / width
    base.view = camera_utils.pixel_rays(pose, fx * s, fy * s, cx * s, cy * s, size, size,
                                        float(base.view.near.flat[0]), float(base.view.far.flat[0]))
    render_seconds(base)  # Compilation (the chunk shape is fixed, so only the first size).
    seconds = float(np.median([render_seconds(base) for _ in range(rounds)]))
    render_rows.append({'image_size': size, 'seconds_per_image': seconds,
                        'rays_per_second': size * size / seconds})
  step_rows = []
  for batch_size in batches:
    v = build(f'batch{batch_size}', gin_configs, bindings, batch_size)
    seconds = float(np.median([step_n(v, 10) for _ in range(rounds)]))
    step_rows.append({'batch_size': batch_size, 'seconds_per_step': seconds,
                      'rays_per_second': batch_size / seconds})
  return {'render': render_rows, 'step': step_rows}


LABELS = {'lens_not_enabled': 'lens code present, not enabled (dof.gin, Model.filters = ())',
          'lens': 'lens model at A = 0 (every training ray sharp)',
          'motion': 'motion model at zero twist (every training ray sharp)',
          'lens_and_motion': 'lens + motion model at identity',
          'filtered_mle': 'filtered MLE loss instead of L2 (plain model)'}


def write_table(path: str, summary: dict) -> None:
  results, scale = summary['features'], summary['scaling']
  plain = results['plain']
  pct = lambda x: 'n/a' if x is None else f'{100 * x:+.1f}%'
  spread = lambda ratios: ' / '.join(pct(r) for r in ratios)
  lines = [f'# Cost of features a scene does not use ({summary["machine"]})', '',
           f'Plain model: {plain["render_seconds"]:.3f} s per {summary["image_size"]} image, '
           f'{1000 * plain["step_seconds"]:.1f} ms per step (batch {summary["batch_size"]}). '
           f'Each variant is compiled {summary["builds"]} times (separate executables and '
           f'buffers) and timed in {summary["rounds"]} rounds, every build in a new random order '
           f'each round (a render time is the fastest of {RENDER_REPEATS} in a row); a build\'s '
           f'overhead is the median over rounds of its time over the plain builds\' mean time in '
           f'the round, minus 1, and a variant\'s is the mean of its builds\'. The two variants '
           f'that compile to the plain render graph (code present, not enabled; the loss) show '
           f'the noise, and so does the spread between builds of the '
           f'plain model itself: render {spread(plain["render_build_ratios"])}, step '
           f'{spread(plain["step_build_ratios"])} (each build against their mean).', '',
           '| variant | render overhead (per build) | step overhead (per build) | render FLOPs '
           '| step FLOPs | render bytes | step bytes | same program as plain (render / step) |',
           '|---|---:|---:|---:|---:|---:|---:|---|']
  yes_no = lambda r: ' / '.join('yes' if r[f'{what}_same_graph_as_plain'] else 'no'
                                for what in ('render', 'step'))
  with_builds = lambda r, what: (f'{pct(r[f"{what}_overhead"])} '
                                 f'({spread(r[f"{what}_build_ratios"])})')
  for name, label in LABELS.items():
    r = results[name]
    lines.append(f'| {label} | {with_builds(r, "render")} | {with_builds(r, "step")} | '
                 + ' | '.join(pct(r.get(f'{what}_{cost}_overhead'))
                              for cost in COSTS for what in ('render', 'step'))
                 + f' | {yes_no(r)} |')
  lines += ['', 'A variant whose lowered program is the plain model\'s (the same text, digested) '
                'does the same work: its time overhead is zero, and the measured one is noise.',
            '', f'At most 2% of render and step for every filter at its identity: in time, '
                f'**{summary["all_within_2_percent"]}**; in FLOPs and bytes accessed (XLA\'s count '
                f'of the compiled graphs), **{summary["all_costs_within_2_percent"]}**.', '',
            '| image size | seconds / image | rays / s |', '|---:|---:|---:|']
  lines += [f'| {r["image_size"]} | {r["seconds_per_image"]:.3f} | {r["rays_per_second"]:.0f} |'
            for r in scale['render']]
  lines += ['', '| batch size | ms / step | rays / s |', '|---:|---:|---:|']
  lines += [f'| {r["batch_size"]} | {1000 * r["seconds_per_step"]:.1f} | '
            f'{r["rays_per_second"]:.0f} |' for r in scale['step']]
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')
  print('\n'.join(lines))


def write_plot(path: str, summary: dict) -> None:
  names = list(LABELS)
  results = summary['features']
  fig, ax = plt.subplots(figsize=(7, 3.6), dpi=120)
  x = np.arange(len(names))
  ax.bar(x - 0.2, [100 * results[n]['render_overhead'] for n in names], 0.4, label='render')
  ax.bar(x + 0.2, [100 * results[n]['step_overhead'] for n in names], 0.4, label='train step')
  for offset, what in ((-0.2, 'render'), (0.2, 'step')):  # Each build against the plain builds.
    for i, n in enumerate(names):
      ratios = results[n][f'{what}_build_ratios']
      ax.plot([i + offset] * len(ratios), [100 * r for r in ratios], 'k.', markersize=3,
              label='single builds' if (i, what) == (0, 'render') else None)
  ax.axhline(2, color='k', lw=0.6, ls='--')
  ax.axhline(-2, color='k', lw=0.6, ls='--')
  ax.set_xticks(x, [n.replace('_', '\n') for n in names], fontsize=7)
  ax.set_ylabel('time overhead vs plain model (%)')
  ax.set_title(f'cost of unused features ({summary["machine"]})', fontsize=8)
  ax.legend(fontsize=7)
  ax.grid(alpha=0.3, axis='y')
  cli.save_figure_atomic(fig, path)


def within_2_percent(overheads: list[float | None]) -> bool | None:
  """Whether every overhead (a fraction) costs at most 2% (<= +0.02; a variant faster than the
  plain model costs nothing); None (unknown) if any is None (a cost XLA did not report)."""
  if any(o is None for o in overheads):
    return None
  return all(o <= 0.02 for o in overheads)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--quick', action='store_true', help='fewer rounds and sizes')
  parser.add_argument('--rounds', type=int, default=None)
  parser.add_argument('--steps_per_round', type=int, default=20)
  parser.add_argument('--builds', type=int, default=3,
                      help='separately compiled copies of each variant, whose times are averaged')
  parser.add_argument('--name', default='cost_of_features')
  parser.add_argument('--gin_bindings', action='append', default=[],
                      help='extra bindings for every variant (e.g. another scene)')
  args = parser.parse_args()
  rounds = args.rounds or (5 if args.quick else 15)
  # Builds in turn (plain, lens, ..., plain, lens, ...), so no variant owns the first buffers.
  builds = [build(name, gin_configs, bindings + args.gin_bindings, with_costs=copy == 0)
            for copy in range(args.builds) for name, (gin_configs, bindings) in VARIANTS.items()]
  order_rng = np.random.default_rng(0)
  for _ in range(rounds):
    for index in order_rng.permutation(len(builds)):
      v = builds[index]
      v.render_seconds.append(render_seconds(v, RENDER_REPEATS))
      v.step_seconds.append(step_n(v, args.steps_per_round))
  variants = {name: [v for v in builds if v.name == name] for name in VARIANTS}
  features = overheads(variants)
  checked = ('lens_not_enabled', 'lens', 'motion', 'lens_and_motion')
  plain = variants['plain'][0]
  summary = {
      'name': args.name, 'machine': render_command.machine_name(), 'rounds': rounds,
      'builds': args.builds,
      'steps_per_round': args.steps_per_round, 'batch_size': plain.config.batch_size,
      'image_size': 'x'.join(str(n) for n in plain.view.origins.shape[:2]),
      'features': features,
      'all_within_2_percent': within_2_percent(
          [features[n][f'{what}_overhead'] for n in checked for what in ('render', 'step')]),
      'all_costs_within_2_percent': within_2_percent(
          [features[n].get(f'{what}_{cost}_overhead')
           for n in checked for what in ('render', 'step') for cost in COSTS]),
      'scaling': scaling([32, 64, 128] if args.quick else [32, 64, 128, 256],
                         [128, 256, 512, 1024] if not args.quick else [128, 256, 1024],
                         max(3, rounds // 3)),
  }
  benchmark_io.write_results(args.name, summary, write_table, write_plot)


if __name__ == '__main__':
  main()
