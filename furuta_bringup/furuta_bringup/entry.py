"""The console scripts of furuta_bringup: quiet from the first instant
(furuta_ros.entry). ``furuta`` exits 128 + the signal, as it documents; the nodes 0."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def _launcher_code(signum: int) -> int:
    return 128 + signum


def furuta() -> int:
    """The ``furuta`` command."""
    return run_quietly('furuta_bringup.cli', _launcher_code)


def recorder() -> int:
    """The ``recorder`` executable."""
    return run_quietly('furuta_bringup.recorder_node')


def composed() -> int:
    """The ``composed`` executable."""
    return run_quietly('furuta_bringup.composed')


def viewer() -> int:
    """The ``viewer`` executable."""
    return run_quietly('furuta_bringup.viewer_node')
