"""Sample stamps from the board's sequence numbers (no ROS import).

A SAMPLE frame reaches the PC some time after the board took it: the USB/serial latency
has a floor plus jitter, and a late read delivers several samples at once. The board's
timer, however, is regular, so sample k was taken at ``t_k = t_0 + k h``. The estimate of
``t_0`` is the minimum of ``arrival_k - k h`` over the last ``window`` samples: the
least-delayed arrival in the window. A late read only raises ``arrival - k h`` and so does
not move the stamps; slow clock drift between board and PC is followed within one window.
"""

from __future__ import annotations

from collections import deque

from .protocol import seq_delta


class SampleClock:
    """Unwraps u32 ``seq`` into a session index and stamps samples ``t_0 + index * h`` (ns)."""

    def __init__(self, period_ns: int, window: int = 1000) -> None:
        if period_ns <= 0 or window < 1:
            raise ValueError(f'period_ns={period_ns} and window={window} must be > 0')
        self.period_ns = period_ns
        self.window = window
        #: newest stamp given (ns); stamps never go backwards, across sessions too
        self.last_stamp_ns: int | None = None
        #: samples missing from the sequence (seq gaps), all sessions
        self.lost = 0
        #: samples whose seq was not newer than the previous one (dropped), all sessions
        self.out_of_order = 0
        self.reset()

    def reset(self) -> None:
        """Forget the session (call at every HELLO_ACK: seq restarts at 0)."""
        self._mins: deque[tuple[int, int]] = deque()   # (index, offset), offsets increasing
        self._last_seq: int | None = None
        self.index = -1

    def advance(self, seq: int) -> int | None:
        """Session index of sample ``seq``, or None for a repeated/older seq (counted)."""
        if self._last_seq is None:
            self._last_seq = seq
            self.index = seq
            return self.index
        d = seq_delta(seq, self._last_seq)
        if d <= 0:
            self.out_of_order += 1
            return None
        self.lost += d - 1
        self._last_seq = seq
        self.index += d
        return self.index

    def stamp(self, index: int, arrival_ns: int) -> int:
        """Stamp (ns) of the sample with session ``index`` that arrived at ``arrival_ns``."""
        offset = arrival_ns - index * self.period_ns
        mins = self._mins
        while mins and mins[-1][1] >= offset:
            mins.pop()
        mins.append((index, offset))
        while mins[0][0] <= index - self.window:
            mins.popleft()
        stamp = mins[0][1] + index * self.period_ns
        last = self.last_stamp_ns
        if last is not None and stamp <= last:
            stamp = last + 1     # never backwards, even when t_0 is re-estimated lower
        self.last_stamp_ns = stamp
        return stamp

    @property
    def t0_ns(self) -> int | None:
        """The current estimate of t_0 (ns), None before the first sample."""
        return self._mins[0][1] if self._mins else None
