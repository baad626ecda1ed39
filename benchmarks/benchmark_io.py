"""Where benchmarks write their results, and how: results/<name>.json, .md and .png."""

import json
import os
from typing import Callable

from internal import cli

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(REPO, 'benchmarks', 'results')


def write_results(name: str, summary: dict, write_table: Callable[[str, dict], None],
                  write_plot: Callable[[str, dict], None]) -> str:
  """Writes results/<name>.json (the summary), .md (write_table) and .png (write_plot), each
  atomically; returns the common path stem."""
  os.makedirs(RESULTS, exist_ok=True)
  stem = os.path.join(RESULTS, name)
  cli.write_text_atomic(stem + '.json', json.dumps(summary, indent=2))
  write_table(stem + '.md', summary)
  write_plot(stem + '.png', summary)
  return stem
