"""Time one Plant.step() (10 sub-steps) for the stiction and LuGre plant laws.

A plain script, not a test: ``PYTHONPATH=src python benchmarks/bench_plant.py``.
The plant runs in closed loop with the paper's state feedback (5) plus a small dither, so
the stiction law goes through stick, break-away and slip as on the rig; only step() is
timed (time.perf_counter_ns around each call). Target: < 200 us per step in CPython.
"""

from __future__ import annotations

import argparse
import gc
import math
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'src'))

from furuta_core.friction import (  # noqa: E402
    NO_FRICTION,
    Directional,
    FrictionLaw,
    LuGreFriction,
    StaticFriction,
)
from furuta_core.model import FurutaConstants, LinearModel  # noqa: E402
from furuta_core.plant import Plant, PlantState  # noqa: E402


def feedback_gain(lin: LinearModel) -> list[float]:
    """L of (4)-(5) for the paper's omega/zeta (pole placement, computed once, numpy)."""
    import numpy as np
    from scipy.signal import place_poles

    poles: list[complex] = []
    for w, z in ((7.0, 0.7), (5.0, 0.7)):
        poles += [complex(-z * w, w * math.sqrt(1 - z * z)),
                  complex(-z * w, -w * math.sqrt(1 - z * z))]
    res = place_poles(lin.A, lin.B, np.array(poles))
    return [float(v) for v in res.gain_matrix[0]]


def run(name: str, law: FrictionLaw, steps: int, gain: list[float]) -> list[int]:
    consts = FurutaConstants.from_linear(LinearModel())
    plant = Plant(consts, law, period=1e-3, substeps=10,
                  initial=PlantState(0.0, 0.0, 0.02, 0.0))
    l1, l2, l3, l4 = gain
    times: list[int] = []
    clock = time.perf_counter_ns
    s = plant.state
    stuck = 0
    gc.disable()
    try:
        for k in range(steps):
            u = -(l1 * s.phi + l2 * s.phi_dot + l3 * s.theta + l4 * s.theta_dot)
            u += 0.05 * math.sin(0.01 * k)
            u = max(-10.0, min(10.0, u))
            t0 = clock()
            s = plant.step(u)
            times.append(clock() - t0)
            stuck += s.stuck
    finally:
        gc.enable()
    print(f'  [{name}: final theta {s.theta:+.4f} rad, stuck {100.0 * stuck / steps:.0f} % '
          'of samples]')
    return times


def report(name: str, times_ns: list[int]) -> None:
    us = sorted(t / 1000.0 for t in times_ns)
    p50 = us[len(us) // 2]
    p99 = us[min(len(us) - 1, int(0.99 * len(us)))]
    print(f'{name:10s} mean {statistics.fmean(us):7.1f} us   p50 {p50:7.1f} us   '
          f'p99 {p99:7.1f} us   max {us[-1]:7.1f} us   (n = {len(us)})')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--steps', type=int, default=20000, help='timed steps per law')
    args = parser.parse_args()
    gain = feedback_gain(LinearModel())
    laws: dict[str, FrictionLaw] = {
        'none': NO_FRICTION,
        'stiction': StaticFriction.stiction(0.21, 0.25),
        'lugre': LuGreFriction(Directional(0.21, 0.21), Directional(0.04, 0.04), 80.0, 1.5),
    }
    print(f'Plant.step() with 10 sub-steps, Python {sys.version.split()[0]}')
    results = {name: run(name, law, args.steps, gain) for name, law in laws.items()}
    for name, times in results.items():
        report(name, times)


if __name__ == '__main__':
    main()
