"""node_overrides: the one expansion of parameter files into what each node gets."""

from __future__ import annotations

from pathlib import Path

import pytest

from furuta_core.errors import ParameterError
from furuta_core.params import NODE_SPECS, node_overrides


def _file(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _declaring(name: str) -> set[str]:
    return {node for node, specs in NODE_SPECS.items() if any(s.name == name for s in specs)}


def test_an_all_nodes_entry_reaches_exactly_the_nodes_that_declare_it(tmp_path: Path) -> None:
    f = _file(tmp_path, 'a.yaml', '/**:\n  ros__parameters:\n    period: 0.002\n')
    got = node_overrides([f])
    assert {n for n, v in got.items() if 'period' in v} == _declaring('period')
    assert len(_declaring('period')) >= 4 and _declaring('period') != set(NODE_SPECS)


def test_a_node_section_beats_all_nodes_and_a_later_file_beats_both(tmp_path: Path) -> None:
    first = _file(tmp_path, 'a.yaml', '/**:\n  ros__parameters:\n    period: 0.002\n'
                                      'controller:\n  ros__parameters:\n    period: 0.003\n')
    second = _file(tmp_path, 'b.yaml', '/**:\n  ros__parameters:\n    period: 0.004\n')
    assert node_overrides([first])['controller']['period'] == 0.003
    assert node_overrides([first])['theta_filter']['period'] == 0.002
    assert node_overrides([first, second])['controller']['period'] == 0.004


def test_a_file_is_checked_before_it_is_expanded(tmp_path: Path) -> None:
    bad = _file(tmp_path, 'bad.yaml', 'controller:\n  ros__parameters:\n    arm_hold: soon\n')
    with pytest.raises(ParameterError, match='arm_hold'):
        node_overrides([bad])
