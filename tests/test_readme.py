"""The README is the user's door: its set-up commands, links and generated tables stay true."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from furuta_bringup.cli import README_BEGIN, README_END
from furuta_core.params import params_markdown

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / 'README.md'
PARAMETERS = ROOT / 'docs' / 'parameters.md'
DOC_PAGES = sorted([README, *ROOT.glob('docs/*.md'), *ROOT.glob('furuta_hw/*.md')])


def test_readme_starts_with_the_two_setup_commands() -> None:
    text = README.read_text()
    first_block = text.split('```bash', 1)[1].split('```', 1)[0]
    assert first_block.split()[:2] == ['make', 'demo']
    assert 'make test' in first_block


def test_parameter_tables_are_generated_from_the_descriptors() -> None:
    text = PARAMETERS.read_text()
    block = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    assert block.strip() == params_markdown().strip(), (
        'docs/parameters.md is stale: run `furuta params --update docs/parameters.md`')


def test_readme_stays_a_door_not_a_manual() -> None:
    lines = README.read_text().splitlines()
    assert len(lines) <= 300, f'README.md has {len(lines)} lines: move reference text to docs/'


_LINK = re.compile(r'\]\(([^)\s]+)\)')


def _anchors(markdown: str) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces as hyphens."""
    anchors = set()
    for line in markdown.splitlines():
        if line.startswith('#'):
            title = line.lstrip('#').strip().lower()
            title = re.sub(r'[^\w\- ]', '', title)
            anchors.add(title.replace(' ', '-'))
    return anchors


@pytest.mark.parametrize('page', DOC_PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_resolves(page: Path) -> None:
    broken = []
    for target in _LINK.findall(page.read_text()):
        if re.match(r'[a-z]+://', target) or target.startswith('mailto:'):
            continue
        path_part, _, anchor = target.partition('#')
        resolved = (page.parent / path_part).resolve() if path_part else page
        if not resolved.exists():
            broken.append(f'{target}: no such file')
        elif anchor and resolved.suffix == '.md' and anchor not in _anchors(resolved.read_text()):
            broken.append(f'{target}: no heading with that anchor')
    assert not broken, f'{page.relative_to(ROOT)}: ' + '; '.join(broken)


def test_paper_yaml_restates_the_declared_defaults() -> None:
    """furuta_bringup/config/paper.yaml is generated from the specs: it never disagrees."""
    from furuta_core.params import params_yaml

    paper = ROOT / 'furuta_bringup' / 'config' / 'paper.yaml'
    assert paper.read_text() == params_yaml(), (
        'paper.yaml is stale: run `furuta params --yaml > furuta_bringup/config/paper.yaml`')
