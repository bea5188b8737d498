"""The timer floor of ``furuta bench``: the wake-up lateness of a bare 1 kHz loop.

A bare Python loop (absolute deadlines, ``time.sleep``) in its own process, run while
each configuration runs or right before it; every latency figure of the graph is also
given as a ratio to this floor's p99. The other floor, the bare relay chain, is
:mod:`furuta_bench.relay_chain`.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from collections.abc import Sequence

PERIOD_S = 1e-3                      # s, the loop's sample period


def floor_loop(seconds: float, period: float = PERIOD_S) -> dict[str, float]:
    """Wake-up lateness (us) of a bare periodic loop: absolute deadlines and time.sleep.

    Like an rcl timer, a wake-up more than one period late skips the deadlines it slept
    through (counted in ``skipped``) instead of firing a burst of catch-up wake-ups.
    """
    period_ns = round(period * 1e9)
    n = max(1, round(seconds / period))
    late: list[float] = []
    skipped = 0
    clock = time.monotonic_ns
    deadline = clock() + period_ns
    for _ in range(n):
        delay = deadline - clock()
        if delay > 0:
            time.sleep(delay * 1e-9)
        now = clock()
        late.append((now - deadline) * 1e-3)
        deadline += period_ns
        if now > deadline:
            missed = (now - deadline) // period_ns + 1
            skipped += missed
            deadline += missed * period_ns
    late.sort()
    return {'floor_p50_us': _rank(late, 50.0), 'floor_p99_us': _rank(late, 99.0),
            'floor_p999_us': _rank(late, 99.9), 'floor_max_us': late[-1],
            'floor_wakeups': len(late), 'floor_skipped': skipped,
            # deadlines slept through, as the simulator's overruns / samples
            'floor_overrun_fraction': skipped / (len(late) + skipped)}


def _rank(ordered: Sequence[float], p: float) -> float:
    """Nearest-rank percentile of sorted values."""
    return ordered[max(0, math.ceil(p / 100.0 * len(ordered)) - 1)]


def _floor_main() -> None:
    """Entry of the floor subprocess: ``python -c ... SECONDS`` prints one JSON object."""
    print(json.dumps(floor_loop(float(sys.argv[1]))), flush=True)


class Floor:
    """The floor loop in its own process (own interpreter, no ROS, nothing else to do)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.proc = subprocess.Popen(
            [sys.executable, '-c', 'from furuta_bench.floors import _floor_main; _floor_main()',
             f'{seconds:g}'], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def result(self) -> dict[str, float]:
        """Wait for it and return its figures (NaN if it failed)."""
        try:
            out, err = self.proc.communicate(timeout=self.seconds + 60.0)
            return dict(json.loads(out))
        except (subprocess.TimeoutExpired, json.JSONDecodeError, ValueError):
            self.stop()
            return {'floor_p50_us': math.nan, 'floor_p99_us': math.nan,
                    'floor_p999_us': math.nan, 'floor_max_us': math.nan}

    def stop(self) -> None:
        """Kill it if it still runs."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()



def floor_seconds(args: argparse.Namespace) -> float:
    """How long the floor loop runs: --floor-seconds, else 3 s before / the run concurrently."""
    if args.floor_seconds is not None:
        seconds = float(args.floor_seconds)
    else:
        seconds = 3.0 if args.floor == 'before' else args.duration - 2.0
    if args.floor == 'concurrent':     # it starts with the first report, ~1 s in
        seconds = min(seconds, args.duration - 2.0)
    return max(1.0, seconds)

