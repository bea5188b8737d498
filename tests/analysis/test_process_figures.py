"""The per-process CPU and memory figures of furuta run's summary and furuta bench."""

from __future__ import annotations

import math
import os
import resource
import subprocess
import sys
import time

from furuta_bringup.graph import process_cpu_seconds, process_rss_mb


def test_cpu_seconds_follow_the_process_and_its_reaped_children() -> None:
    before = process_cpu_seconds(os.getpid())
    subprocess.run([sys.executable, '-c', 'sum(i * i for i in range(3_000_000))'], check=True)
    end = time.process_time() + 0.2
    while time.process_time() < end:
        pass
    after = process_cpu_seconds(os.getpid())
    child = resource.getrusage(resource.RUSAGE_CHILDREN)
    assert after - before >= 0.2
    assert after >= child.ru_utime            # the reaped child is included


def test_resident_memory_is_in_mib() -> None:
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rss = process_rss_mb(os.getpid())
    assert 1.0 < rss <= peak_mib * 1.01


def test_a_process_that_is_gone_gives_nan() -> None:
    proc = subprocess.Popen([sys.executable, '-c', 'pass'])
    proc.wait()
    assert math.isnan(process_cpu_seconds(proc.pid))
    assert math.isnan(process_rss_mb(proc.pid))
