"""The machine's own stalls: a sleeper on every CPU at the highest SCHED_FIFO priority.

A plain script, not a test: ``python benchmarks/machine_stalls.py --duration 60``, beside
a run (``furuta run``, ``furuta bench``) or alone. Each CPU gets one process, pinned to it,
that sleeps 1 ms at a time at SCHED_FIFO 99 (or at normal priority, with a line saying why
when the OS refuses) and notes every wake-up later than ``--threshold-ms`` with its wall
time. No task in the machine at a lower priority can hold such a sleeper back, and it
uses almost no CPU, so a late wake-up is a stall of the CPU itself: the kernel, or the
hypervisor that did not run the virtual CPU. Wake-ups late on every CPU within
``--together-ms`` of each other are reported as one stall of the whole machine.

The wall times go beside the loop's: a controller fault ``state stale: newest state is
31 ms old`` at 02:12:50.615 next to a whole-machine stall of 12-21 ms ending at
02:12:50.608 is the machine's, not the loop's (docs/performance.md, the hardware path).
The system-wide major page faults since the previous late wake-up are given with each, to
tell a stall from paging (a page fault stalls only its own process).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time

SLEEP_S = 0.001


def major_faults() -> int:
    """The system's major page faults so far (/proc/vmstat pgmajfault; 0 elsewhere)."""
    try:
        with open('/proc/vmstat') as f:
            for line in f:
                if line.startswith('pgmajfault '):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def sleeper(cpu: int, duration_s: float, threshold_ns: int, priority: int,
            out: mp.Queue) -> None:  # type: ignore[type-arg]
    """Sleep 1 ms at a time on ``cpu``; put (cpu, policy, wakes, late list) on ``out``."""
    os.sched_setaffinity(0, {cpu})
    policy = f'SCHED_FIFO {priority}'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        policy = f'normal priority (SCHED_FIFO {priority} refused: {exc.strerror})'
    late: list[tuple[float, float, int]] = []   # (wall time at wake-up, stall ms, majflt)
    faults = major_faults()
    now = time.monotonic_ns
    end = now() + int(duration_s * 1e9)
    last = now()
    wakes = 0
    while last < end:
        time.sleep(SLEEP_S)
        t = now()
        wakes += 1
        if t - last > threshold_ns:
            current = major_faults()
            late.append((time.time(), (t - last) * 1e-6, current - faults))
            faults = current
        last = t
    out.put((cpu, policy, wakes, late))


def whole_machine(late_by_cpu: dict[int, list[tuple[float, float, int]]],
                  together_s: float) -> list[dict[str, object]]:
    """Late wake-ups of every CPU within ``together_s`` of one another: one entry each."""
    if not late_by_cpu or any(not v for v in late_by_cpu.values()):
        return []
    events = sorted((t, ms, cpu) for cpu, v in late_by_cpu.items() for t, ms, _ in v)
    stalls: list[dict[str, object]] = []
    i = 0
    while i < len(events):
        j = i
        while j + 1 < len(events) and events[j + 1][0] - events[i][0] <= together_s:
            j += 1
        group = events[i:j + 1]
        if {cpu for _, _, cpu in group} == set(late_by_cpu):
            stalls.append({'wall_time': group[-1][0],
                           'stall_ms': [round(ms, 1) for _, ms, _ in group]})
            i = j + 1
        else:
            i += 1
    return stalls


def clock_text(t: float) -> str:
    return time.strftime('%H:%M:%S', time.localtime(t)) + f'.{int(t % 1 * 1000):03d}'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='s (default 30)')
    parser.add_argument('--threshold-ms', type=float, default=5.0,
                        help='a wake-up later than this is a stall (default 5 ms)')
    parser.add_argument('--together-ms', type=float, default=10.0,
                        help='late on every CPU within this: the whole machine (default 10)')
    parser.add_argument('--priority', type=int, default=99, help='SCHED_FIFO 1..99')
    parser.add_argument('--json', action='store_true', help='one JSON object on stdout')
    args = parser.parse_args(argv)
    if not 1 <= args.priority <= 99 or args.duration <= 0 or args.threshold_ms <= 0:
        parser.error('--priority must be 1..99, --duration and --threshold-ms above 0')
    cpus = sorted(os.sched_getaffinity(0))
    out: mp.Queue = mp.Queue()  # type: ignore[type-arg]
    procs = [mp.Process(target=sleeper, daemon=True,
                        args=(cpu, args.duration, int(args.threshold_ms * 1e6),
                              args.priority, out)) for cpu in cpus]
    for p in procs:
        p.start()
    try:
        results = [out.get(timeout=args.duration + 30) for _ in procs]
    finally:
        for p in procs:
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
    late_by_cpu = {cpu: late for cpu, _, _, late in results}
    stalls = whole_machine(late_by_cpu, args.together_ms * 1e-3)
    per_cpu = [{'cpu': cpu, 'policy': policy, 'wakes': wakes, 'late': len(late),
                'max_ms': round(max((ms for _, ms, _ in late), default=0.0), 1),
                'over_20_ms': sum(ms > 20 for _, ms, _ in late)}
               for cpu, policy, wakes, late in sorted(results)]
    if args.json:
        print(json.dumps({'duration_s': args.duration, 'threshold_ms': args.threshold_ms,
                   'cpus': per_cpu, 'whole_machine_stalls': stalls,
                   'late': {str(c): [{'wall_time': t, 'stall_ms': round(ms, 2),
                                      'major_faults_since_last': m} for t, ms, m in v]
                            for c, v in late_by_cpu.items()}}))
        return 0
    for row in per_cpu:
        print(f"CPU {row['cpu']} ({row['policy']}): {row['wakes']} wake-ups, {row['late']} "
              f"later than {args.threshold_ms:g} ms, {row['over_20_ms']} over 20 ms, "
              f"longest {row['max_ms']} ms")
    for cpu, late in sorted(late_by_cpu.items()):
        for t, ms, m in late:
            print(f'  CPU {cpu} {clock_text(t)} {ms:6.1f} ms  (major faults since: {m})')
    print(f'{len(stalls)} whole-machine stalls (every CPU late within {args.together_ms:g} '
          'ms):')
    for s in stalls:
        print(f"  {clock_text(float(s['wall_time']))}  {s['stall_ms']} ms")  # type: ignore[arg-type]
    return 0


if __name__ == '__main__':
    sys.exit(main())
