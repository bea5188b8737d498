"""Session-wide test environment: ROS middleware settings shared by every test.

Set here (not only in the Makefile) so that a plain `.venv/bin/python -m pytest` behaves
like `make test`. Values already in the environment win, so a developer can override any
of them; subprocesses started by tests inherit them.

- RMW_IMPLEMENTATION: the one RMW the PyPI wheels ship (Fast DDS).
- ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the test graphs never leave the host.
- ROS_DOMAIN_ID: unique per test run (derived from the pid, in 1..100, never 0), so two
  runs on one machine (a developer's and CI's, or two worktrees) do not see each other.
"""

from __future__ import annotations

import os


def _domain_id_for(pid: int) -> int:
    return 1 + pid % 100


os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
os.environ.setdefault('ROS_DOMAIN_ID', str(_domain_id_for(os.getpid())))
