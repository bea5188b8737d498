"""The driver node whose launcher has gone: 0 V with the amplifier off on the wire, then the
process leaves at once (furuta_ros.launcher_tie.on_launcher_death). Real processes: the board
emulator and the driver node; this test process is the launcher (it holds the pipe)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

from furuta_ros.launcher_tie import LAUNCHER_FD_ENV

from .test_driver import (
    PAPER,
    REPO,
    U_STILL,
    emulator_events,
    observer,
    processes,
    start_emulator,
    write_overrides,
)


def test_the_driver_zeroes_the_board_before_it_leaves(tmp_path: Path) -> None:
    read_fd, write_fd = os.pipe()
    with processes() as procs, observer(fake_controller=True, u=U_STILL) as obs:
        link = start_emulator(procs, tmp_path, '--initial-theta', '0.0')
        # the board watchdog at its longest: only the driver can zero it sooner
        overrides = write_overrides(tmp_path, {'driver': {
            'port': str(link), 'board_watchdog_ms': 1000, 'command_timeout': 0.5}})
        log = tmp_path / 'driver.log'
        with log.open('wb') as sink:
            driver = subprocess.Popen(
                [sys.executable, '-m', 'furuta_hw.driver_node', '--ros-args', '--params-file',
                 str(PAPER), '--params-file', str(overrides)],
                env={**os.environ, LAUNCHER_FD_ENV: str(read_fd)}, pass_fds=(read_fd,),
                stdout=sink, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
        os.close(read_fd)
        try:
            obs.spin_until(lambda: obs.samples > 300, 60.0, 'samples', procs)
            obs.mode = 'balancing'
            obs.auto_rearm = True
            obs.spin_until(lambda: obs.last('/driver').get('amp_enabled') == 'True', 30.0,
                           'the output to be on', procs)
            obs.auto_rearm = False
            before = [e for _, e in emulator_events(tmp_path)]
            assert [e for e in before if e.startswith('amplifier')][-1:] == [
                'amplifier enabled'], before[-5:]
            t0 = time.monotonic()
            os.close(write_fd)               # the launcher has gone
            write_fd = -1
            code = driver.wait(timeout=10.0)
            gone_s = time.monotonic() - t0
        finally:
            if write_fd >= 0:
                os.close(write_fd)
            if driver.poll() is None:
                driver.kill()
                driver.wait()
        deadline = time.monotonic() + 5.0
        while len(emulator_events(tmp_path)) == len(before) and time.monotonic() < deadline:
            time.sleep(0.01)
    after = [e for _, e in emulator_events(tmp_path)][len(before):]
    print(f'\nlauncher pipe closed -> driver gone after {gone_s * 1e3:.0f} ms (load '
          f'{os.getloadavg()[0]:.1f}); board events after: {after[:3]}')
    output = log.read_text(errors='replace')
    assert code == 0, output
    assert 'Traceback' not in output
    # the driver's 0 V, not the board watchdog (1 s), switched the amplifier off
    amp = [e for e in after if 'amplifier' in e or 'WATCHDOG' in e]
    assert amp and amp[0] == 'amplifier disabled, output 0', after
