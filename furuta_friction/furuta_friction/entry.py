"""The ``friction_compensator`` console script: quiet from the first instant
(furuta_ros.entry)."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def friction_compensator() -> int:
    """The ``friction_compensator`` executable."""
    return run_quietly('furuta_friction.compensator_node')
