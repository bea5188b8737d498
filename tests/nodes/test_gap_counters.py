"""Every gap counter of the stack counts a lost sample the same way (furuta_core.contract)."""

from __future__ import annotations

import struct

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from furuta_bringup.recorder_node import TopicTally
from furuta_core.analysis import stamp_gaps
from furuta_core.timing import StampCounter

PERIOD = 1_000_000


def _cdr_with_stamp(stamp_ns: int) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<iI', stamp_ns // 10**9, stamp_ns % 10**9)


@given(st.lists(st.integers(1, 6), min_size=1, max_size=40),
       st.sampled_from([0, PERIOD // 2, PERIOD // 4, -PERIOD // 4]))
def test_node_recorder_and_bag_statistics_agree_on_losses(steps: list[int], jitter: int) -> None:
    """Increasing stamps k * period, some shifted by exactly half a period (the rounding edge)."""
    ks = np.cumsum([0, *steps])
    stamps = [int(k) * PERIOD + (jitter if i % 3 == 1 else 0) for i, k in enumerate(ks)]
    node = StampCounter(PERIOD)
    tally = TopicTally(PERIOD)
    for s in stamps:
        node.add(s)
        tally.add(_cdr_with_stamp(s))
    bag = stamp_gaps(np.array(stamps, dtype=np.int64), PERIOD)
    assert node.dropped == tally.gaps, stamps
    if jitter in (0, PERIOD // 4, -PERIOD // 4):     # on or near the grid: all three exact
        assert node.dropped == bag.dropped == int(ks[-1]) + 1 - len(stamps)
