"""The ``simulator`` console script: quiet from the first instant (furuta_control.entry)."""

from __future__ import annotations

from furuta_control.entry import run_quietly


def simulator() -> int:
    """The ``simulator`` executable."""
    return run_quietly('furuta_sim.simulator_node')
