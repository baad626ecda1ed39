"""Where, in spatial frequency, one evaluation's error against its own model's blur lies, and
whether one evaluation is under- or over-blurred.

  python benchmarks/error_spectrum.py --gin_configs=configs/dof_grid.gin \
      --settings dof_gauss_s2,dof_gauss_s5 --views 1 --name dof_grid_spectrum

For each chosen ground-truth setting and each of the first --views test views, renders one
evaluation O and two Monte Carlo renders M, M' (--mc kernel samples each, other samples)
through the checkpoint's sharp mode, and reads the ground truth G; all in float sRGB (linear
RGB clipped to [0, 1], not quantised). With the errors uncorrelated (error_budget.py's
assumption), the power spectra of the differences split as

    P[O - M] = P[O - B] + P[M - B],   P[M - M'] = 2 P[M - B],   P[M - G] = P[B - G] + P[M - B],

with B the model's exact blur (what M tends to as --mc grows). So, per band of spatial frequency
(radial, cycles per pixel), the script gives one evaluation's own error against B
(`ours_vs_blur`, P[O - M] - P[M - M'] / 2), Monte Carlo's noise (`mc_noise`), the blur's error
against the truth (`blur_vs_truth`) and the blur's own content (`blur_signal`, P[M - mean M]
less the noise), and one evaluation's gain on the blur's content (`band_gains`: its
cross-power with M over the blur's power; under 1: attenuated, more blurred than the blur).
With a gain near 1, `ours_vs_blur` is error independent of the blur's content, and in bands
where the blur has little content it is content the blur does not have (fine detail or noise
that a 4.5 px blur would have removed). Spectra are radial sums of the Hann-windowed images'
|FFT|^2 (mean over the views and channels), scaled so that a stationary difference's bands sum
to its mean squared error (Parseval); the totals are the pixels' own mean squared errors. And,
as a direct test over the whole image, one evaluation blurred once more by a Gaussian of
--post_blur pixels (standard deviation) against G and against M: a gain at some width means one
evaluation carries detail its blur should not (under-blurred); a loss says little where part of
the image is in focus, which any blur degrades.
With --renders FILE.npz the four renders of each setting are kept there (each written once
rendered, read instead of rendering when the file holds it; use it with the same checkpoint and
settings), so the analysis can be rerun; --copies N reads the NeRF grid at N pattern copies
for one evaluation only (`pattern_copies.py`), which such a file then keeps apart.
Writes results/<name>.json, .md and .png (the spectra), <name>_maps.png (the first view of
each setting: one evaluation, Monte Carlo and the magnitude of their difference and of the
noise, magnified alike) and <name>_spectra2d.png (the 2-D spectra of one evaluation's error
against the blur and of the blur, which show the directions: along a motion streak the blur
has no fine content, so error there is content the blur does not have).
"""

import argparse
import io
import json
import os

import cv2
import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt
import numpy as np

import benchmark_io
import blur_quality
import pattern_copies
import render as render_command
from internal import cli
from internal import configs
from internal import datasets
from internal import image
from internal import train_utils

# Band edges in cycles per pixel: finer at low frequency, where a blur's content lies; the last
# band holds the corners of the spectrum beyond the Nyquist radius 0.5.
BAND_EDGES = (0.0, 0.02, 0.04, 0.07, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.75)
# The spectra the table and plot show, from the four renders (see the module docstring).
PARTS = ('ours_vs_mc', 'mc_noise', 'ours_vs_blur', 'blur_vs_truth', 'blur_signal')
# The renders of each setting, in the order `setting_row` takes them.
RENDERS = ('ours', 'mc', 'mc_other', 'truth')
# How much the error maps are magnified (sRGB difference x this, clipped to [0, 1]).
MAP_GAIN = 8.0


def hann_window(height: int, width: int) -> np.ndarray:
  """[H, W, 1] a separable Hann window scaled to a mean square of 1, so that a stationary
  signal keeps its power: the FFT wraps an image's borders, and without it their jumps would
  leak into every band."""
  window = np.outer(np.hanning(height), np.hanning(width))
  return (window / np.sqrt(np.mean(window**2)))[..., None]


def radial_power(images: np.ndarray, edges: tuple = BAND_EDGES) -> np.ndarray:
  """Power per radial band [B] of images [..., H, W, C] (each a difference of renders): the
  |FFT|^2 of each channel of each image under `hann_window`, summed over the frequencies whose
  radius (cycles per pixel) lies in [edges[b], edges[b + 1]), averaged over the leading
  dimensions and channels. Scaled so that the bands of the full range sum to the windowed
  images' mean square (Parseval): for a stationary signal, its mean square."""
  return radial_cross_power(images, images, edges)


def radial_cross_power(a: np.ndarray, b: np.ndarray, edges: tuple = BAND_EDGES) -> np.ndarray:
  """Cross-power per radial band [B] of images a, b [..., H, W, C]: `radial_power` with
  Re(FFT(a) conj FFT(b)) for |FFT|^2 (the band's share of mean(a * b)). Noise in b that is
  independent of a averages out of it."""
  power = cross_spectrum(a, b)
  height, width = power.shape
  return np.bincount(band_of_frequencies(height, width, edges).ravel(), weights=power.ravel(),
                     minlength=len(edges) - 1)


def cross_spectrum(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """[H, W] Re(FFT(a) conj FFT(b)) of images a, b [..., H, W, C] under `hann_window`, averaged
  over the leading dimensions and channels, in numpy's frequency order, scaled so that it sums
  to the windowed images' mean(a * b)."""
  height, width = np.shape(a)[-3:-1]
  window = hann_window(height, width)
  transform = lambda x: np.fft.fft2(np.asarray(x, np.float64) * window, axes=(-3, -2))
  fa = transform(a)
  fb = fa if b is a else transform(b)  # A power spectrum: one transform.
  spectrum = np.real(fa * np.conj(fb)) / (height * width)**2
  return spectrum.reshape((-1, height, width, fa.shape[-1])).mean(axis=(0, 3))


def power_map(images: np.ndarray) -> np.ndarray:
  """[H, W] the windowed power spectrum of images [..., H, W, C] (each a difference of renders;
  `cross_spectrum` with itself), zero frequency at the centre: the 2-D spectrum that
  `radial_power` sums by radius (its direction shows, e.g., along or across a motion streak)."""
  return np.fft.fftshift(cross_spectrum(images, images))


def centred(images: np.ndarray) -> np.ndarray:
  """Images [..., H, W, C] less each one's mean colour: their content, without its mean."""
  return images - images.mean(axis=(-3, -2), keepdims=True)


def band_of_frequencies(height: int, width: int, edges: tuple = BAND_EDGES) -> np.ndarray:
  """[H, W] the band of each frequency of an H x W FFT (numpy's order), by its radius in cycles
  per pixel: b where edges[b] <= radius < edges[b + 1]."""
  radius = np.hypot(np.fft.fftfreq(height)[:, None], np.fft.fftfreq(width)[None, :])
  if radius.max() >= edges[-1]:
    raise ValueError(f'band edges end at {edges[-1]}, under the largest radius {radius.max()}')
  return np.digitize(radius, edges) - 1


def band_shares(height: int, width: int, edges: tuple = BAND_EDGES) -> np.ndarray:
  """[B] the share of an H x W image's FFT frequencies in each band: white noise's band powers
  are its mean squared error times these."""
  counts = np.bincount(band_of_frequencies(height, width, edges).ravel(),
                       minlength=len(edges) - 1)
  return counts / counts.sum()


def split_errors(power, ours: np.ndarray, mc: np.ndarray, mc_other: np.ndarray,
                 truth: np.ndarray) -> dict:
  """`PARTS` (module docstring) measured by `power` (a difference of renders -> its power: a
  mean square, band powers or a 2-D spectrum) from float sRGB renders [V, H, W, 3]: one
  evaluation, two Monte Carlo renders with other samples, the ground truth. Monte Carlo's noise
  is half the power of M - M' and comes out of each part that holds one Monte Carlo render."""
  noise = power(mc - mc_other) / 2
  ours_vs_mc = power(ours - mc)
  return {'ours_vs_mc': ours_vs_mc, 'mc_noise': noise, 'ours_vs_blur': ours_vs_mc - noise,
          'blur_vs_truth': power(mc - truth) - noise, 'blur_signal': power(centred(mc)) - noise}


def spectra(ours: np.ndarray, mc: np.ndarray, mc_other: np.ndarray, truth: np.ndarray) -> dict:
  """The band powers [B] of `PARTS` (`split_errors`) and one evaluation's cross-power with
  Monte Carlo (`ours_with_blur`, for `band_gains`)."""
  return {**split_errors(radial_power, ours, mc, mc_other, truth),
          'ours_with_blur': radial_cross_power(centred(ours), centred(mc))}


def band_gains(bands: dict) -> np.ndarray:
  """[B] one evaluation's gain on the blur's content per band: its cross-power with Monte Carlo
  (whose noise averages out) over the blur's own power. 1: the blur's content at its amplitude;
  under 1: attenuated (more blurred than the blur, or out of phase); over 1: amplified. Where
  one evaluation is the blur times g plus an error independent of it, the gain is g."""
  return np.asarray(bands['ours_with_blur']) / np.asarray(bands['blur_signal'])


def gaussian_blur(images: np.ndarray, sigma_px: float) -> np.ndarray:
  """Images [V, H, W, 3] blurred by a Gaussian of `sigma_px` pixels (standard deviation; edges
  reflected); 0 returns them unchanged."""
  if sigma_px == 0:
    return images
  return np.stack([cv2.GaussianBlur(v, (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
                   for v in np.asarray(images, np.float64)])


def psnr_of_mse(mse: float) -> float:
  """PSNR (dB) of a mean squared error of signals in [0, 1]; inf for none (nan below zero, an
  estimate that noise took under zero)."""
  if mse <= 0:
    return float('inf') if mse == 0 else float('nan')
  return float(image.mse_to_psnr(mse))


def setting_row(name: str, blur: float, ours: np.ndarray, mc: np.ndarray, mc_other: np.ndarray,
                truth: np.ndarray, post_blur: list[float]) -> dict:
  """A setting's spectra, their totals as PSNRs (from the pixels' mean squared errors, split as
  the spectra are), and the post-blur scores, from float sRGB renders [V, H, W, 3]."""
  bands = spectra(ours, mc, mc_other, truth)
  mean_square = lambda x: float(np.mean(x**2))
  totals = split_errors(mean_square, ours, mc, mc_other, truth)
  post_blurred = {s: gaussian_blur(ours, s) for s in post_blur}
  return {'setting': name, 'blur_px': blur,
          'bands': {part: power.tolist() for part, power in bands.items()},
          'gain': band_gains(bands).tolist(),
          'psnr': {part: psnr_of_mse(total) for part, total in totals.items()},
          'post_blur': [{'sigma_px': s, 'vs_truth': psnr_of_mse(mean_square(blurred - truth)),
                         'vs_mc': psnr_of_mse(mean_square(blurred - mc))}
                        for s, blurred in post_blurred.items()]}


def spectrum_maps(ours: np.ndarray, mc: np.ndarray, mc_other: np.ndarray, truth: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
  """2-D spectra [H, W] (`power_map`) of one evaluation's error against the blur and of the
  blur's own content, each less Monte Carlo's noise, from float sRGB renders [V, H, W, 3]."""
  parts = split_errors(power_map, ours, mc, mc_other, truth)
  return parts['ours_vs_blur'], parts['blur_signal']


def write_spectrum_maps(path: str, title: str, maps: list[tuple[str, np.ndarray, np.ndarray]]
                        ) -> None:
  """Per setting (name, error map, blur map), the two 2-D spectra on one log colour scale,
  frequency in cycles per pixel (x: horizontal, y: vertical)."""
  fig, axes = plt.subplots(len(maps), 2, figsize=(8, 3.6 * len(maps)), dpi=120, squeeze=False)
  positive = np.concatenate([m[m > 0] for _, *pair in maps for m in pair])
  low, high = np.percentile(np.log10(positive), [5, 99.9])
  for row, (name, error, blur) in zip(axes, maps):
    for axis, power, label in zip(row, (error, blur), ('one evaluation - blur', 'blur')):
      extent = (-0.5, 0.5, 0.5, -0.5)  # fftshift puts -0.5 first; rows grow downwards.
      shown = axis.imshow(np.log10(np.maximum(power, 10.0**low)), vmin=low, vmax=high,
                          extent=extent, cmap='magma')
      axis.set_title(f'{name}: {label}', fontsize=9)
      axis.set_xlabel('cycles / pixel')
    fig.colorbar(shown, ax=row[1], label='log10 power (less MC noise)', shrink=0.8)
  fig.suptitle(title)
  cli.save_figure_atomic(fig, path)


def error_maps(ours: np.ndarray, mc: np.ndarray, mc_other: np.ndarray
               ) -> list[tuple[np.ndarray, str]]:
  """Tiles of one view (float sRGB [H, W, 3]): one evaluation, Monte Carlo, |ours - MC| and one
  Monte Carlo render's noise |M - M'| / sqrt 2, both magnified by `MAP_GAIN`."""
  magnified = lambda d: image.quantize_unit(MAP_GAIN * np.abs(d))
  return [(image.quantize_unit(ours), 'one evaluation'), (image.quantize_unit(mc), 'Monte Carlo'),
          (magnified(ours - mc), f'|ours - MC| x{MAP_GAIN:g}'),
          (magnified((mc - mc_other) / np.sqrt(2)), f'MC noise x{MAP_GAIN:g}')]


def sigmas(parser: argparse.ArgumentParser, text: str) -> list[float]:
  """The --post_blur widths (comma-separated pixels, each >= 0), with 0 first."""
  try:
    values = sorted({float(v) for v in text.split(',')} | {0.0})
  except ValueError:
    parser.error(f'--post_blur: {text!r} is not comma-separated widths in pixels')
  if values[0] < 0:
    parser.error(f'--post_blur: widths must be >= 0, got {text!r}')
  return values


def main() -> None:
  parser = blur_quality.blur_parser(__doc__)
  parser.add_argument('--mc', type=int, default=256, help='Monte Carlo samples per pixel')
  parser.add_argument('--views', type=int, default=1, help='test views scored (the first ones)')
  parser.add_argument('--post_blur', default='0.5,1,1.5,2,3',
                      help='extra Gaussian blur of one evaluation, pixels (comma-separated)')
  parser.add_argument('--renders', default='',
                      help='an .npz file that keeps the renders (read when it holds them)')
  parser.add_argument('--copies', type=int, default=1,
                      help='one evaluation with the NeRF grid read at this many pattern copies')
  args = parser.parse_args()
  if min(args.views, args.mc, args.copies) < 1:
    parser.error(f'--views, --mc, --copies: must be at least 1, got {args.views}, {args.mc}, '
                 f'{args.copies}')
  post_blur = sigmas(parser, args.post_blur)
  config = configs.load_config(args.gin_configs, args.gin_bindings)
  split = cli.load_split(config, 'test')
  views = min(args.views, len(split.names))
  model, params, step = cli.load_trained_model(config, split)
  kernels = blur_quality.filter_kernels(model, args.filter)
  settings = blur_quality.settings_of_kernels(kernels, args.settings, config.data_dir)
  if args.copies == 1:
    ours_fn = train_utils.make_render_fn(model, params)
  else:  # The NeRF grid read at more pattern copies; Monte Carlo keeps the trained pattern.
    ours_fn = pattern_copies.load_render_fn(args, args.copies, split)[0]
  mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc, seed=args.mc)
  other_mc_fn = train_utils.make_monte_carlo_render_fn(model, params, kernels, args.mc,
                                                       seed=2 * args.mc)
  base_views = [split.rays(i) for i in range(views)]
  kept = dict(np.load(args.renders)) if args.renders and os.path.exists(args.renders) else {}
  rows, tiles, spectra_2d = [], [], []
  for setting in settings:
    blurred = [blur_quality.with_setting(v, setting, split) for v in base_views]
    renderers = {
        'ours': lambda: pattern_copies.render_views(ours_fn, blurred, config),
        'mc': lambda: pattern_copies.render_views(mc_fn, blurred, config),
        'mc_other': lambda: pattern_copies.render_views(other_mc_fn, blurred, config),
        'truth': lambda: np.stack(datasets.load_ground_truth(
            config.data_dir, setting, views, config.background))}
    keys = {part: render_key(setting['name'], part, args.copies) for part in RENDERS}
    for part, key in keys.items():  # Only what the file does not hold yet.
      if key not in kept or len(kept[key]) != views:
        kept[key] = renderers[part]()
        if args.renders:
          save_renders(args.renders, kept)
    ours, mc, mc_other, truth = (image.clipped_srgb(kept[keys[part]]) for part in RENDERS)
    rows.append(setting_row(setting['name'], blur_quality.blur_px(setting), ours, mc, mc_other,
                            truth, post_blur))
    print(json.dumps({'setting': setting['name'], 'psnr': rows[-1]['psnr']}), flush=True)
    tiles.extend((t, f'{setting["name"]}: {label}')
                 for t, label in error_maps(ours[0], mc[0], mc_other[0]))
    spectra_2d.append((setting['name'], *spectrum_maps(ours, mc, mc_other, truth)))
  summary = {'name': args.name, 'configs': args.gin_configs, 'bindings': args.gin_bindings,
             'filter': args.filter, 'mc': args.mc, 'views': views, 'step': step,
             'copies': args.copies,
             'band_edges': list(BAND_EDGES),
             'band_shares': band_shares(*truth.shape[-3:-1]).tolist(),
             'machine': render_command.machine_name(),
             'rows': rows}
  stem = benchmark_io.write_results(args.name, summary, write_table, write_plot)
  frames, labels = zip(*tiles)
  render_command.write_png(stem + '_maps.png', render_command.contact_sheet(
      list(frames), list(labels), columns=4))
  write_spectrum_maps(stem + '_spectra2d.png', f'{args.name} (step {step}): 2-D spectra',
                      spectra_2d)


def render_key(setting: str, part: str, copies: int) -> str:
  """The --renders file's key of a setting's render: 'setting/part', one evaluation's with
  its pattern copies when more than the trained one ('setting/ours_copies2')."""
  return f'{setting}/{part}' if part != 'ours' or copies == 1 else f'{setting}/ours_copies{copies}'


def save_renders(path: str, renders: dict[str, np.ndarray]) -> None:
  """Writes the renders (linear RGB, by 'setting/part') to an .npz file atomically."""
  buffer = io.BytesIO()
  np.savez_compressed(buffer, **renders)
  cli.write_bytes_atomic(path, buffer.getvalue())


def copies_text(copies: int) -> str:
  """The table's note of one evaluation's pattern copies ('' for the trained pattern alone)."""
  if copies == 1:
    return ''
  return (f' One evaluation reads the NeRF grid at {copies} pattern copies (Monte Carlo at the '
          'trained one).')


def band_label(edges: list[float], b: int) -> str:
  return f'{edges[b]:g}-{edges[b + 1]:g}'


def write_table(path: str, summary: dict) -> None:
  edges = summary['band_edges']
  lines = [f'# {summary["name"]}: one evaluation\'s error against its own model\'s blur, by '
           'spatial frequency', '',
           f'{" ".join(summary["configs"] + summary["bindings"])}, step {summary["step"]}, '
           f'first {summary["views"]} test view(s), Monte Carlo {summary["mc"]} (two renders, '
           f'other samples), {summary["machine"]}. Float sRGB. Per band of radial frequency '
           '(cycles per pixel): each part\'s power in that band (Hann-windowed spectra), as a '
           'PSNR (dB) of that band alone; "all": the whole image\'s mean squared error '
           '(benchmarks/error_spectrum.py\'s docstring: `ours_vs_blur` is one evaluation '
           'against the exact blur, noise taken out; `blur_signal` is the blur\'s own content; '
           '"gain": one evaluation\'s gain on that content, 1 = its amplitude). nan: noise took '
           'the estimate under zero.' + copies_text(summary.get('copies', 1)), '']
  header = '| setting | blur px | part | all | ' + ' | '.join(
      band_label(edges, b) for b in range(len(edges) - 1)) + ' |'
  lines += [header, '|---|---:|---|---:|' + '---:|' * (len(edges) - 1)]
  for row in summary['rows']:
    for part in PARTS:
      lines.append(f'| {row["setting"]} | {row["blur_px"]:.1f} | {part} | '
                   f'{row["psnr"][part]:.2f} | ' +
                   ' | '.join(f'{psnr_of_mse(p):.1f}' for p in row['bands'][part]) + ' |')
    lines.append(f'| {row["setting"]} | {row["blur_px"]:.1f} | gain (not dB) | | ' +
                 ' | '.join(f'{g:.3f}' for g in row['gain']) + ' |')
  widths = [entry['sigma_px'] for entry in summary['rows'][0]['post_blur']]
  lines += ['', 'One evaluation blurred once more by a Gaussian of sigma px (0: as rendered), '
            'PSNR (dB) against the ground truth / against Monte Carlo:', '',
            '| setting | ' + ' | '.join(f'sigma {w:g}' for w in widths) + ' |',
            '|---|' + '---:|' * len(widths)]
  for row in summary['rows']:
    lines.append(f'| {row["setting"]} | ' + ' | '.join(
        f'{e["vs_truth"]:.2f} / {e["vs_mc"]:.2f}' for e in row['post_blur']) + ' |')
  cli.write_text_atomic(path, '\n'.join(lines) + '\n')


def write_plot(path: str, summary: dict) -> None:
  """Per setting, the band powers of one evaluation's error against the blur, Monte Carlo's noise,
  the blur's error against the truth and the blur's own content, each over the band's share of
  the frequencies (white noise: flat at its mean squared error), on a log scale."""
  edges = np.asarray(summary['band_edges'])
  centres, shares = (edges[1:] + edges[:-1]) / 2, np.asarray(summary['band_shares'])
  rows = summary['rows']
  fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4), dpi=120, squeeze=False)
  for axis, row in zip(axes[0], rows):
    for part, style in (('ours_vs_blur', 'o-'), ('mc_noise', 's--'), ('blur_signal', '^:'),
                        ('blur_vs_truth', 'd-.')):
      density = np.asarray(row['bands'][part]) / shares
      positive = density > 0
      axis.semilogy(centres[positive], density[positive], style, label=part)
    axis.set_xlabel('radial frequency (cycles / pixel)')
    axis.set_ylabel('band power / band share (white noise: its MSE)')
    axis.set_title(f'{row["setting"]} ({row["blur_px"]:.1f} px)')
    axis.grid(alpha=0.3)
    axis.legend(fontsize=8)
  fig.suptitle(f'{summary["name"]} (step {summary["step"]})')
  cli.save_figure_atomic(fig, path)


if __name__ == '__main__':
  main()
