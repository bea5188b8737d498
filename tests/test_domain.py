"""The run's ROS_DOMAIN_ID: explicit wins, else random from the OS (not the pid), never 0."""

from __future__ import annotations

import pytest

from furuta_bringup.launcher import RANDOM_DOMAINS, choose_domain
from furuta_core.errors import ParameterError


def test_without_an_explicit_id_the_domain_is_random_and_never_0(
        monkeypatch: pytest.MonkeyPatch) -> None:
    drawn = set()
    for _ in range(300):
        monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
        drawn.add(choose_domain(None))
    assert drawn <= set(RANDOM_DOMAINS) and 0 not in drawn
    # one process, one pid: a pid-derived id would be the same every time
    assert len(drawn) > 50


def test_an_explicit_domain_id_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_DOMAIN_ID', '201')
    assert choose_domain(None) == 201
    assert choose_domain(7) == 7
    with pytest.raises(ParameterError, match='outside 0..232'):
        choose_domain(233)
