"""The console script of furuta_bench: quiet from the first instant (furuta_ros.entry)."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def relay_chain() -> int:
    """The ``relay_chain`` executable."""
    return run_quietly('furuta_bench.relay_chain')
