"""Time one Plant.step() (10 sub-steps) for the stiction and LuGre plant laws.

A plain script, not a test: ``PYTHONPATH=src python benchmarks/bench_plant.py``.
The plant runs in closed loop with the paper's state feedback (5) plus a small dither, so
the stiction law goes through stick, break-away and slip as on the rig; only step() is
timed, by wall clock (time.perf_counter_ns) and by thread CPU time (time.thread_time_ns,
which leaves out preemption by other processes). The laws take turns in rounds so they
are compared side by side, next to a floor timed the same way. Target: < 200 us per
step in CPython.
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


class Loop:
    """One law's plant in closed loop; ``run`` times ``steps`` more samples of it."""

    def __init__(self, law: FrictionLaw, gain: list[float]) -> None:
        consts = FurutaConstants.from_linear(LinearModel())
        self.plant = Plant(consts, law, period=1e-3, substeps=10,
                           initial=PlantState(0.0, 0.0, 0.02, 0.0))
        self.gain = gain
        self.k = 0
        self.stuck = 0
        self.times: list[int] = []
        self.cpu: list[int] = []

    def run(self, steps: int) -> None:
        l1, l2, l3, l4 = self.gain
        clock = time.perf_counter_ns
        cpu = time.thread_time_ns
        step = self.plant.step
        s = self.plant.state
        for _ in range(steps):
            u = -(l1 * s.phi + l2 * s.phi_dot + l3 * s.theta + l4 * s.theta_dot)
            u += 0.05 * math.sin(0.01 * self.k)
            u = max(-10.0, min(10.0, u))
            c0 = cpu()
            t0 = clock()
            s = step(u)
            t1 = clock()
            self.cpu.append(cpu() - c0)
            self.times.append(t1 - t0)
            self.stuck += s.stuck
            self.k += 1


def floor(steps: int) -> tuple[list[int], list[int]]:
    """Timing floor: a call returning a new dataclass, timed the same way (wall, CPU)."""
    probe = PlantState(0.0, 0.0, 0.0, 0.0)

    def call(u: float) -> PlantState:
        return PlantState(probe.phi, u, probe.theta, probe.theta_dot)

    clock = time.perf_counter_ns
    cpu = time.thread_time_ns
    times, cpu_times = [], []
    for k in range(steps):
        c0 = cpu()
        t0 = clock()
        call(float(k))
        t1 = clock()
        cpu_times.append(cpu() - c0)
        times.append(t1 - t0)
    return times, cpu_times


def report(name: str, times_ns: list[int]) -> None:
    us = sorted(t / 1000.0 for t in times_ns)
    p50 = us[len(us) // 2]
    p99 = us[min(len(us) - 1, int(0.99 * len(us)))]
    print(f'{name:10s} mean {statistics.fmean(us):7.1f} us   p50 {p50:7.1f} us   '
          f'p99 {p99:7.1f} us   max {us[-1]:8.1f} us   (n = {len(us)})')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--steps', type=int, default=20000, help='timed steps per law')
    parser.add_argument('--rounds', type=int, default=10,
                        help='the laws take turns in this many rounds (side by side)')
    args = parser.parse_args()
    gain = feedback_gain(LinearModel())
    laws: dict[str, FrictionLaw] = {
        'none': NO_FRICTION,
        'stiction': StaticFriction.stiction(0.21, 0.25),
        'lugre': LuGreFriction(Directional(0.21, 0.21), Directional(0.022, 0.022), 80.0, 1.5),
    }
    loops = {name: Loop(law, gain) for name, law in laws.items()}
    floor_times: list[int] = []
    floor_cpu: list[int] = []
    per_round = max(1, args.steps // args.rounds)
    gc.disable()
    try:
        for _ in range(args.rounds):
            wall, cpu = floor(per_round)
            floor_times += wall
            floor_cpu += cpu
            for loop in loops.values():
                loop.run(per_round)
    finally:
        gc.enable()
    print(f'Plant.step() with 10 sub-steps, Python {sys.version.split()[0]}, '
          f'{args.rounds} interleaved rounds')
    for name, loop in loops.items():
        s = loop.plant.state
        print(f'  [{name}: final theta {s.theta:+.4f} rad, stuck in '
              f'{100.0 * loop.stuck / loop.k:.0f} % of samples]')
    print('wall clock (perf_counter; includes preemption by other processes):')
    report('floor', floor_times)
    for name, loop in loops.items():
        report(name, loop.times)
    print('thread CPU time (thread_time; what the step itself costs):')
    report('floor', floor_cpu)
    for name, loop in loops.items():
        report(name, loop.cpu)


if __name__ == '__main__':
    main()
