"""The ``simulator`` console script: quiet from the first instant (furuta_ros.entry)."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def simulator() -> int:
    """The ``simulator`` executable."""
    return run_quietly('furuta_sim.simulator_node')
