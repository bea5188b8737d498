"""Real-time settings for the process that samples the rig (driver or simulator).

SCHED_FIFO priority, CPU affinity, timer slack and memory locking, applied to every
thread the process has (threads created later inherit them from their creator). All are
off by default; each one that is asked for and not permitted (no CAP_SYS_NICE /
CAP_IPC_LOCK, no rtprio or memlock limit, a CPU that does not exist, not Linux) is
skipped with a warning that says why, and the process runs on as before. ROS-free, so
the driver and the simulator share it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from .errors import ParameterError

PR_SET_TIMERSLACK = 29
MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4     # lock pages as they are touched: no pre-faulting of reserved memory


def parse_cpu_list(text: str) -> frozenset[int]:
    """'1', '0,2-3' (the taskset/cpuset syntax) -> CPU numbers; '' -> empty (off)."""
    cpus: set[int] = set()
    for part in (p.strip() for p in text.split(',')):
        if not part:
            continue
        lo, dash, hi = part.partition('-')
        try:
            first = int(lo)
            last = int(hi) if dash else first
        except ValueError:
            raise ParameterError(f'cpu_affinity {text!r}: {part!r} is not a CPU number or '
                                 'range (e.g. 1 or 0,2-3)') from None
        if first < 0 or last < first:
            raise ParameterError(f'cpu_affinity {text!r}: bad range {part!r}')
        cpus.update(range(first, last + 1))
    return frozenset(cpus)


@dataclass(frozen=True)
class RealtimeSettings:
    """What to apply; the defaults change nothing."""

    sched_priority: int = 0                         # SCHED_FIFO 1..99; 0: normal scheduler
    cpu_affinity: frozenset[int] = frozenset()      # CPU numbers; empty: all
    timer_slack_ns: int = 0                         # ns; 0: the kernel's default (50 us)
    lock_memory: bool = False                       # mlockall

    @property
    def enabled(self) -> bool:
        """Whether anything is asked for."""
        return bool(self.sched_priority or self.cpu_affinity or self.timer_slack_ns
                    or self.lock_memory)

    @classmethod
    def from_params(cls, values: Mapping[str, object], prefix: str = 'realtime.'
                    ) -> RealtimeSettings:
        """From a node's ``realtime.*`` parameter values (ParameterError if malformed)."""
        def number(name: str) -> int:
            v = values.get(prefix + name, 0)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParameterError(f'parameter {prefix + name!r} must be an integer')
            return int(v)

        affinity = values.get(prefix + 'cpu_affinity', '')
        lock = values.get(prefix + 'lock_memory', False)
        if not isinstance(affinity, str) or not isinstance(lock, bool):
            raise ParameterError(f'parameters {prefix}cpu_affinity (string) / '
                                 f'{prefix}lock_memory (bool) have the wrong type')
        priority = number('sched_priority')
        if not 0 <= priority <= 99:
            raise ParameterError(f'{prefix}sched_priority={priority} is outside 0..99')
        slack = number('timer_slack_ns')
        if slack < 0:
            raise ParameterError(f'{prefix}timer_slack_ns={slack} must be >= 0')
        return cls(priority, parse_cpu_list(affinity), slack, lock)


@dataclass
class RealtimeReport:
    """What was applied (for /diagnostics) and what was refused, with the reason."""

    applied: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def applied_text(self) -> str:
        """The applied settings as one line: ``setting=value, ...``."""
        return ', '.join(f'{k}={v}' for k, v in self.applied.items())

    def diagnostics(self) -> dict[str, str]:
        """``realtime_<setting>`` per applied setting, ``realtime_warnings`` if any."""
        out = {f'realtime_{k}': v for k, v in self.applied.items()}
        if self.warnings:
            out['realtime_warnings'] = '; '.join(self.warnings)
        return out


def thread_ids() -> list[int]:
    """The ids of every thread of this process (Linux), else just this one."""
    try:
        return sorted(int(t) for t in os.listdir('/proc/self/task'))
    except OSError:
        return [os.getpid()]


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)


def _err(exc: OSError) -> str:
    return exc.strerror or str(exc)


def apply_realtime(settings: RealtimeSettings, threads: Sequence[int] | None = None
                   ) -> RealtimeReport:
    """Apply ``settings`` to every thread of this process (``threads``: to those thread ids
    only; memory locking is the process's either way); never raises for a refusal."""
    report = RealtimeReport()
    if not settings.enabled:
        return report
    tids = thread_ids() if threads is None else list(threads)
    if settings.cpu_affinity:
        _affinity(settings.cpu_affinity, tids, report)
    if settings.sched_priority:
        _fifo(settings.sched_priority, tids, report)
    if settings.timer_slack_ns:
        _slack(settings.timer_slack_ns, tids, report)
    if settings.lock_memory:
        _lock(report)
    return report


def _affinity(cpus: frozenset[int], tids: list[int], report: RealtimeReport) -> None:
    text = ','.join(str(c) for c in sorted(cpus))
    try:
        for tid in tids:
            os.sched_setaffinity(tid, cpus)
    except (OSError, AttributeError) as exc:
        why = _err(exc) if isinstance(exc, OSError) else 'not supported on this OS'
        report.warnings.append(f'CPU affinity {text} not applied ({why}; '
                               f'available CPUs: {sorted(os.sched_getaffinity(0))})'
                               if hasattr(os, 'sched_getaffinity') else
                               f'CPU affinity {text} not applied ({why})')
        return
    report.applied['cpu_affinity'] = text


def _fifo(priority: int, tids: list[int], report: RealtimeReport) -> None:
    try:
        param = os.sched_param(priority)
        for tid in tids:
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)
    except (OSError, AttributeError) as exc:
        why = _err(exc) if isinstance(exc, OSError) else 'not supported on this OS'
        report.warnings.append(
            f'SCHED_FIFO priority {priority} not applied ({why}): needs CAP_SYS_NICE or an '
            "'rtprio' limit (/etc/security/limits.conf); running on the normal scheduler")
        return
    report.applied['sched'] = f'SCHED_FIFO {priority}'


def _slack(slack_ns: int, tids: list[int], report: RealtimeReport) -> None:
    failed: list[str] = []
    own_ok = False
    me = threading.get_native_id()
    try:
        if me in tids:
            own_ok = _libc().prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0
            if not own_ok:
                failed.append(f'prctl: {os.strerror(ctypes.get_errno())}')
    except (OSError, AttributeError) as exc:
        failed.append(f'prctl: {exc}')
    others = 0
    for tid in tids:
        if tid == me:
            continue
        try:
            # /proc/<tid>, not /proc/self/task/<tid>: the task directories have no
            # timerslack_ns, and writing there reached no thread but the caller
            Path(f'/proc/{tid}/timerslack_ns').write_text(str(slack_ns))
            others += 1
        except FileNotFoundError:
            continue                    # a short-lived thread that has exited meanwhile
        except OSError as exc:
            failed.append(f'thread {tid}: {_err(exc)}')
            break
    if failed:
        report.warnings.append(f'timer slack {slack_ns} ns not applied to every thread '
                               f'({"; ".join(failed)})')
    if own_ok or others:
        report.applied['timer_slack_ns'] = str(slack_ns) + (' (partly)' if failed else '')


def _lock(report: RealtimeReport) -> None:
    try:
        libc = _libc()
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0:
            errno = ctypes.get_errno()
            hint = (' (RLIMIT_MEMLOCK too small: ulimit -l, or CAP_IPC_LOCK)'
                    if errno in (1, 12) else '')
            report.warnings.append(f'memory locking (mlockall) not applied: '
                                   f'{os.strerror(errno)}{hint}')
            return
    except (OSError, AttributeError) as exc:
        report.warnings.append(f'memory locking (mlockall) not applied: {exc}')
        return
    report.applied['memory_locked'] = 'mlockall(CURRENT|FUTURE|ONFAULT)'


#: ``--realtime``: SCHED_FIFO priorities ordered along the loop (a sample wakes each next
#: node at a priority below the one that sent it; the command wakes the source above all),
#: the recorder below every loop node, so recording can only use time the loop leaves.
PRESET_PRIORITY = {'simulator': 80, 'driver': 80, 'theta_filter': 79, 'controller': 78,
                   'friction_compensator': 77, 'recorder': 50}
PRESET_TIMER_SLACK_NS = 1000


def preset(node: str, deploy: str, cpus: int | None = None) -> RealtimeSettings:
    """The documented ``--realtime`` settings of ``node`` in a ``deploy`` deployment.

    One process per node, on a machine with two or more CPUs: the loop nodes share the
    last CPU (the chain is sequential: one sample is in one node at a time) and the
    recorder runs on the others. Composed, one process holds them all: no affinity.
    Every node locks its memory and asks for 1 us timer slack. ValueError for a node the
    preset does not know.
    """
    if node not in PRESET_PRIORITY:
        raise ValueError(f'no realtime preset for node {node!r}: one of '
                         f'{", ".join(PRESET_PRIORITY)}')
    n = os.cpu_count() if cpus is None else cpus
    affinity: frozenset[int] = frozenset()
    if deploy == 'processes' and n is not None and n >= 2:
        last = n - 1
        affinity = frozenset(range(last)) if node == 'recorder' else frozenset((last,))
    return RealtimeSettings(PRESET_PRIORITY[node], affinity, PRESET_TIMER_SLACK_NS, True)


def as_params(settings: RealtimeSettings) -> dict[str, int | str | bool]:
    """The ``realtime.*`` parameter values that stand for ``settings``."""
    return {'realtime.sched_priority': settings.sched_priority,
            'realtime.cpu_affinity': ','.join(str(c) for c in sorted(settings.cpu_affinity)),
            'realtime.timer_slack_ns': settings.timer_slack_ns,
            'realtime.lock_memory': settings.lock_memory}
