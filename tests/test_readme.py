"""The README is the user's door: its set-up commands and generated tables stay true."""

from __future__ import annotations

from pathlib import Path

from furuta_bringup.cli import README_BEGIN, README_END
from furuta_core.params import params_markdown

README = Path(__file__).resolve().parents[1] / 'README.md'


def test_readme_starts_with_the_two_setup_commands() -> None:
    text = README.read_text()
    first_block = text.split('```bash', 1)[1].split('```', 1)[0]
    assert first_block.split()[:2] == ['make', 'demo']
    assert 'make test' in first_block


def test_parameter_tables_are_generated_from_the_descriptors() -> None:
    text = README.read_text()
    block = text.split(README_BEGIN, 1)[1].split(README_END, 1)[0]
    assert block.strip() == params_markdown().strip(), (
        'README parameter tables are stale: run `furuta params --update README.md`')
