"""The run's ROS_DOMAIN_ID: explicit wins, else random from the OS (not the pid), never 0."""

from __future__ import annotations

import pytest
from conftest import worker_domain_id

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



def test_workers_get_distinct_domains_apart_from_the_run() -> None:
    # make test's first phase runs on pytest-xdist workers, each on a domain of its own
    for run in (RANDOM_DOMAINS[0], 50, RANDOM_DOMAINS[-1], 0, 200):
        ids = [worker_domain_id(run, f'gw{k}') for k in range(8)]
        assert len(set(ids)) == len(ids), (run, ids)
        assert run not in ids
        assert all(i in RANDOM_DOMAINS for i in ids), (run, ids)
    # the last id wraps around to the first
    assert worker_domain_id(RANDOM_DOMAINS[-1], 'gw0') == RANDOM_DOMAINS[0]

