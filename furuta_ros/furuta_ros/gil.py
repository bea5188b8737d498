"""The GIL between a node's executor thread and a thread of its own that is on the loop's
path (the driver's serial reader).
"""

from __future__ import annotations

import sys

#: A second busy thread and the executor share the GIL: hand it over within this (s), not
#: CPython's 5 ms, or a 1 kHz sample waits behind the other thread's work (process-wide).
SWITCH_INTERVAL = 0.0005


def prefer_short_switch_interval() -> None:
    """Shorten the interpreter's thread switch interval to SWITCH_INTERVAL (never lengthen)."""
    sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL))
