"""How much faster than real time the ROS-free closed loop runs (target: >= 10x for 30 s).

A plain script, not a test: ``.venv/bin/python benchmarks/bench_closed_loop.py``.
Each compensator runs 30 s of sim time with the paper-rig preset; the wall time (and the
process CPU time, which leaves out preemption by other processes) is reported with the
speed-up over real time. Runs alternate between methods in rounds so they are compared
side by side on a noisy machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

from furuta_bringup.package_files import config_file
from furuta_core.closed_loop import ClosedLoop, resolve_all
from furuta_core.params import read_params_file

METHODS = ('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback')


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument('--duration', type=float, default=30.0)
    parser.add_argument('--rounds', type=int, default=2)
    args = parser.parse_args()
    preset = read_params_file(config_file('paper_rig.yaml'))
    speed: dict[str, list[float]] = {m: [] for m in METHODS}
    cpu_speed: dict[str, list[float]] = {m: [] for m in METHODS}
    for _ in range(args.rounds):
        for method in METHODS:
            params = resolve_all({'simulator': preset['simulator'],
                                  'friction_compensator': {'method': method}})
            loop = ClosedLoop(params)
            wall, cpu = time.perf_counter(), time.process_time()
            loop.run(args.duration)
            speed[method].append(args.duration / (time.perf_counter() - wall))
            cpu_speed[method].append(args.duration / (time.process_time() - cpu))
    print(f'{args.duration:g} s of sim time per run, {args.rounds} rounds')
    print(f'{"method":<16}{"x real time (wall, median)":>28}{"x real time (CPU)":>20}')
    for m in METHODS:
        print(f'{m:<16}{statistics.median(speed[m]):>28.1f}'
              f'{statistics.median(cpu_speed[m]):>20.1f}')


if __name__ == '__main__':
    main()
