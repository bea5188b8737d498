"""Session-wide test environment: ROS middleware settings shared by every test.

Set here (not only in the Makefile) so that a plain `.venv/bin/python -m pytest` behaves
like `make test`. Values already in the environment win, so a developer can override any
of them; subprocesses started by tests inherit them.

- RMW_IMPLEMENTATION: the one RMW the PyPI wheels ship (Fast DDS).
- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the test graphs never leave the host.
- ROS_DOMAIN_ID: one per test run, from the OS's randomness (in 1..101, never 0; the
  same choice as `furuta run`), so two runs on one machine (a developer's and CI's, or two
  worktrees) rarely see each other and no other process can predict it. Under
  ``pytest -n N`` (make test's first phase) the workers inherit the run's id and each
  moves on to a neighbour of its own (worker k: k + 1 ids further, within 1..101), so two
  workers' node tests never see each other's nodes.
- OPENBLAS_NUM_THREADS=1: numpy's BLAS threads spin for work; beside other jobs on two
  cores they cost more than they give (the design tests: 27 s with them, 17 s without,
  beside two busy loops; the same wall time on a quiet machine, at half the CPU).
  Also set by the Makefile, before this module's numpy is loaded.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from hypothesis import settings

from furuta_bringup.launcher import RANDOM_DOMAINS, random_domain_id
from furuta_core.plugins import Registry, refresh

#: misbehaving compensator plugins, registered only by the test_plugins fixture
PLUGIN_SITE = Path(__file__).resolve().parent / 'plugin_site'

os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(random_domain_id()))


def worker_domain_id(run_domain: int, worker: str) -> int:
    """The domain of pytest-xdist worker ``worker`` ('gw0', 'gw1', ...) of a run on
    ``run_domain``: the (k + 1)-th id after it in RANDOM_DOMAINS, wrapping around."""
    k = int(worker.removeprefix('gw'))
    start = RANDOM_DOMAINS.index(run_domain) if run_domain in RANDOM_DOMAINS else 0
    return RANDOM_DOMAINS[(start + k + 1) % len(RANDOM_DOMAINS)]


if 'PYTEST_XDIST_WORKER' in os.environ:
    os.environ['ROS_DOMAIN_ID'] = str(worker_domain_id(int(os.environ['ROS_DOMAIN_ID']),
                                                       os.environ['PYTEST_XDIST_WORKER']))

# Hypothesis' per-example deadline (200 ms) is a wall-clock assertion: on a machine whose
# cores are busy with other jobs a cheap example can take longer. Behaviour, not speed.
settings.register_profile('furuta', deadline=None)
settings.load_profile('furuta')


@pytest.fixture
def test_plugins(monkeypatch: pytest.MonkeyPatch) -> Iterator[Registry]:
    """The misbehaving plugins of tests/plugin_site registered for this test only."""
    monkeypatch.syspath_prepend(str(PLUGIN_SITE))
    try:
        yield refresh()
    finally:
        monkeypatch.undo()
        refresh()
