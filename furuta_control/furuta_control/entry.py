"""The ``theta_filter`` and ``controller`` console scripts: quiet from the first instant
(furuta_ros.entry)."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def theta_filter() -> int:
    """The ``theta_filter`` executable."""
    return run_quietly('furuta_control.theta_filter_node')


def controller() -> int:
    """The ``controller`` executable."""
    return run_quietly('furuta_control.controller_node')
