"""The README and the notes in docs/ hold together: every relative link and image resolves to a
file of the repository, and the README links every note in docs/ (the measurements it quotes
live there, so a note it does not link is lost to its readers)."""

import glob
import os
import re

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MARKDOWN = sorted(
    [os.path.join(REPO, 'README.md'), os.path.join(REPO, 'benchmarks', 'README.md')] +
    glob.glob(os.path.join(REPO, 'docs', '*.md')))
# [text](target) and ![alt](target), either with an optional "title" after the target.
LINK = re.compile(r'!?\[[^\]]*\]\(([^)\s]+)(?:\s+"[^"]*")?\)')


def relative_links(markdown: str) -> list[str]:
  """The link targets of a markdown text that name files: no URLs, no in-page anchors, and
  without any '#fragment'."""
  targets = (m.group(1) for m in LINK.finditer(markdown))
  return [t.split('#')[0] for t in targets
          if not re.match(r'[a-z]+:', t) and not t.startswith('#')]


def test_relative_links_finds_files_and_skips_urls_and_anchors():
  text = ('see [a](docs/a.md), ![b](../images/b.png "t") [c](https://x.org/c.md) [d](#top) '
          '[e](e.md#part)')
  assert relative_links(text) == ['docs/a.md', '../images/b.png', 'e.md']


@pytest.mark.parametrize('path', MARKDOWN, ids=lambda p: os.path.relpath(p, REPO))
def test_every_relative_link_resolves(path):
  with open(path) as f:
    links = relative_links(f.read())
  missing = [link for link in links
             if not os.path.exists(os.path.join(os.path.dirname(path), link))]
  assert not missing, f'{os.path.relpath(path, REPO)} links to missing files: {missing}'


def test_the_readme_links_every_note_in_docs():
  with open(os.path.join(REPO, 'README.md')) as f:
    linked = {os.path.normpath(link) for link in relative_links(f.read())}
  notes = {os.path.relpath(p, REPO) for p in glob.glob(os.path.join(REPO, 'docs', '*.md'))}
  assert notes and not notes - linked, f'README.md does not link {sorted(notes - linked)}'
