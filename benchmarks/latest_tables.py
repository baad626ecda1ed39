"""Copies the latest benchmark tables into benchmarks/README.md, so that it never drifts from them.

  python benchmarks/latest_tables.py           # rewrite the README's tables section
  python benchmarks/latest_tables.py --check   # exit 1 if the README's section is out of date

The section lies between the two marker lines below; each table is `results/<name>.md` under a
`### <name>.md` heading, its own headings below that one (so the README has a single title).
"""

import argparse
import os
import sys

import benchmark_io
from internal import cli
from internal import errors

README = os.path.join(benchmark_io.REPO, 'benchmarks', 'README.md')
TABLES = ('time_vs_error', 'cost_of_features')
BEGIN = '<!-- latest tables: written by benchmarks/latest_tables.py, do not edit by hand -->'
END = '<!-- end of latest tables -->'


def demote_headings(markdown: str, levels: int) -> str:
  """Every markdown heading `levels` levels down ('# T' -> '### T' for 2)."""
  return '\n'.join('#' * levels + line if line.startswith('#') else line
                   for line in markdown.splitlines())


def tables_section(results_dir: str = benchmark_io.RESULTS, names: tuple[str, ...] = TABLES) -> str:
  """The README's section: the marker lines around each table under its file's name."""
  parts = [BEGIN, '']
  for name in names:
    path = os.path.join(results_dir, name + '.md')
    if not os.path.isfile(path):
      raise errors.FilteredNerfError(f'{path}: no such table (run its benchmark first)')
    with open(path) as f:
      table = f.read().strip()
    parts += [f'### {name}.md', '', demote_headings(table, 3), '']
  return '\n'.join(parts + [END])


def with_tables(readme: str, section: str, path: str = README) -> str:
  """`readme` (the text of `path`) with the text from BEGIN to END (both included) replaced by
  `section`."""
  start, stop = readme.find(BEGIN), readme.find(END)
  if start < 0 or stop < start:
    raise errors.FilteredNerfError(f'{path}: needs the marker lines {BEGIN!r} and {END!r}, in '
                                   'that order')
  return readme[:start] + section + readme[stop + len(END):]


def readme_and_latest(path: str = README) -> tuple[str, str]:
  """The README's text, and that text with the latest tables."""
  with open(path) as f:
    readme = f.read()
  return readme, with_tables(readme, tables_section(), path)


def main(argv: list[str]) -> None:
  parser = argparse.ArgumentParser(description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument('--check', action='store_true',
                      help='only check that the README holds the latest tables')
  args = parser.parse_args(argv)
  readme, latest = readme_and_latest()
  if args.check:
    if latest != readme:
      sys.exit(f'{README}: its tables are not the latest results; run '
               'python benchmarks/latest_tables.py')
    return
  cli.write_text_atomic(README, latest)


if __name__ == '__main__':
  cli.run(main, sys.argv[1:])
