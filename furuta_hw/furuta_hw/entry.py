"""The ``driver`` and ``board_emulator`` console scripts: quiet from the first instant
(furuta_ros.entry)."""

from __future__ import annotations

from furuta_ros.entry import run_quietly


def driver() -> int:
    """The ``driver`` executable."""
    return run_quietly('furuta_hw.driver_node')


def board_emulator() -> int:
    """The ``board_emulator`` executable."""
    return run_quietly('furuta_hw.board_emulator')
