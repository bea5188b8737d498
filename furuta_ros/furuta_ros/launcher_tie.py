"""A node dies with its launcher: the pipe and PR_SET_PDEATHSIG ties, the safety actions on its
death, a fast exit, the Fast DDS segments it leaves in /dev/shm.
"""

from __future__ import annotations

import atexit
import inspect
import os
import re
import select
import signal
import sys
import threading
import weakref
from collections.abc import Callable, Iterable
from pathlib import Path

import rclpy
import rclpy.exceptions

#: A launcher sets this to the number of an inherited file descriptor: the read end of a
#: pipe whose write end only the launcher holds. EOF on it means the launcher has gone,
#: however it died (SIGKILL too).
LAUNCHER_FD_ENV = 'FURUTA_LAUNCHER_FD'


#: After EOF on the launcher pipe the main thread has this long (s) to leave by itself
#: (it is woken by the SIGTERM the watcher sends); then the watcher leaves in its place.
MAIN_THREAD_GRACE_S = 0.1


#: Fast DDS's shared-memory segment of one participant: a random name, and a lock file
#: ``<name>_el`` its owner holds locked (flock) while it lives. Port segments
#: (``fastrtps_port<N>``) are shared by every participant that uses the port and kept
#: by Fast DDS across participants, also after a clean exit: never touched here.
_PARTICIPANT_SEGMENT = re.compile(r'/dev/shm/(fastrtps_[0-9a-f]{16})_el')


def dds_segments(pid: int | str = 'self') -> list[str]:
    """The Fast DDS participant segments (paths in /dev/shm) process ``pid`` owns now.

    Found through the lock files it holds open. Port segments are not included.
    """
    names = []
    fd_dir = Path(f'/proc/{pid}/fd')
    try:
        entries = list(fd_dir.iterdir())
    except OSError:
        return []
    for entry in entries:
        try:
            target = os.readlink(entry)
        except OSError:
            continue
        match = _PARTICIPANT_SEGMENT.fullmatch(target)
        if match:
            names.append(f'/dev/shm/{match.group(1)}')
    return sorted(set(names))


def remove_dds_segments(segments: Iterable[str], only_unowned: bool = True) -> list[str]:
    """Unlink participant segments and their lock files; the segments removed.

    ``only_unowned``: only a segment whose lock file nobody holds (its participant has
    gone: the test Fast DDS itself uses for zombie segments). False: remove them anyway
    (the caller owns them and is about to exit). Peers that mapped a segment keep their
    mapping; only the name goes.
    """
    removed = []
    for segment in segments:
        lock = segment + '_el'
        if only_unowned and not _lock_is_free(lock):
            continue
        gone = False
        for path in (segment, lock):
            try:
                os.unlink(path)
                gone = True
            except FileNotFoundError:
                pass
            except OSError:
                break
        if gone:
            removed.append(segment)
    return removed


def _lock_is_free(path: str) -> bool:
    """Whether nobody holds the flock of ``path`` (False if it cannot be opened)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        return False
    finally:
        os.close(fd)            # also releases the lock just taken
    return True


class _LauncherDeath:
    """This process's tie to its launcher, and what it does when the launcher has gone.

    The launcher has gone when the pipe is at EOF, or when the launcher process (the
    parent at start) is a zombie or gone. The pipe alone is not enough: after a SIGKILL,
    the launcher's main thread dies first (PR_SET_PDEATHSIG fires, SIGTERM here) and its
    other threads (Fast DDS's) close the pipe only when the last of them has died, 20-150
    ms later on a busy machine; the launcher shows as a zombie from the first moment.
    """

    def __init__(self, fd: int, launcher_pid: int) -> None:
        self.fd = fd
        self.launcher_pid = launcher_pid
        self.actions: list[weakref.WeakMethod[Callable[[], None]] | Callable[[], None]] = []
        self.spin_ended = threading.Event()
        self._leaving = threading.Lock()

    def gone(self) -> bool:
        """Whether the launcher has died (cheap: a /proc read and a select)."""
        if os.getppid() != self.launcher_pid:
            return True
        try:
            state = Path(f'/proc/{self.launcher_pid}/stat').read_text().rsplit(')', 1)[1]
        except (OSError, IndexError):
            return True
        return state.split()[0] in ('Z', 'X') or _at_eof(self.fd)

    def leave(self, blocking: bool = True) -> None:
        """Run the safety actions, remove our DDS segments, and exit now (os._exit(0)).

        Skips every destroy_node, the DDS teardown and the interpreter's: 100-300 ms on
        a busy machine, all of it after the actions that matter. Returns only if another
        thread is leaving already (``blocking`` False).
        """
        if not self._leaving.acquire(blocking=blocking):
            return
        for entry in list(self.actions):
            action = entry() if isinstance(entry, weakref.WeakMethod) else entry
            if action is None:
                continue
            try:
                action()
            except BaseException as exc:  # noqa: BLE001 - the next action must still run
                print(f'warning: launcher gone: {getattr(action, "__qualname__", action)} '
                      f'failed: {exc!r}', file=sys.stderr)
        # nobody runs Fast DDS's own cleanup now: the participant segments of this process
        # (0.5 MB each) would stay in /dev/shm until the next reboot
        remove_dds_segments(dds_segments(), only_unowned=False)
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(0)


_launcher_death: _LauncherDeath | None = None


def on_launcher_death(action: Callable[[], None], first: bool = False) -> None:
    """Run ``action`` when this process leaves because its launcher died.

    Such a process runs the registered actions (``first`` ones before the others), then
    exits at once, without destroy_node: put there what must happen (the driver: 0 V with
    the amplifier off, on the wire; the recorder: close the bag). A bound method is held
    weakly (a node that is gone is skipped). Without a launcher tie, nothing is kept.
    """
    if _launcher_death is None:
        return
    entry: weakref.WeakMethod[Callable[[], None]] | Callable[[], None] = (
        weakref.WeakMethod(action) if inspect.ismethod(action) else action)
    if first:
        _launcher_death.actions.insert(0, entry)
    else:
        _launcher_death.actions.append(entry)


def leave_if_orphaned() -> None:
    """If this process's launcher has died: its launcher-death actions, then exit now.

    Called where the main thread's spin loop ends (SIGTERM from PR_SET_PDEATHSIG or from
    the pipe watcher); a no-op without a launcher tie or while the launcher lives.
    """
    death = _launcher_death
    if death is None:
        return
    death.spin_ended.set()
    if death.gone():
        death.leave()


def stop_with_launcher(context: rclpy.context.Context) -> None:
    """Stop this process when its launcher goes (a fast exit), or cleanly on SIGHUP.

    SIGHUP (a closed terminal) is turned into SIGTERM: rclpy's clean shutdown, every
    node's destroy_node runs. With LAUNCHER_FD_ENV set, the launcher's death (pipe EOF,
    or the launcher a zombie) ends the process at once through :func:`leave_if_orphaned`:
    the registered :func:`on_launcher_death` actions, then os._exit(0). It is noticed
    where the spin loop ends (woken by PR_SET_PDEATHSIG's SIGTERM, or by the SIGTERM a
    thread watching the pipe sends), or by that thread itself if the main thread has not
    left within MAIN_THREAD_GRACE_S (stuck in a callback), and at exit (a launcher that
    died before this process got this far). Call after rclpy.init (it installs the
    SIGTERM handler).
    """
    global _launcher_death

    def hangup(_signum: int, _frame: object) -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    signal.signal(signal.SIGHUP, hangup)
    text = os.environ.pop(LAUNCHER_FD_ENV, '')
    if not text:
        return
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        print(f'warning: {LAUNCHER_FD_ENV}={text!r} is not an open file descriptor: this '
              'process does not stop with its launcher', file=sys.stderr)
        return
    death = _launcher_death = _LauncherDeath(fd, os.getppid())

    def watch() -> None:
        try:
            while os.read(fd, 512):
                pass
        except OSError:
            pass
        if context.ok():
            os.kill(os.getpid(), signal.SIGTERM)
        if not death.spin_ended.wait(MAIN_THREAD_GRACE_S):
            death.leave(blocking=False)     # the main thread is stuck: leave in its place

    def leave_at_exit() -> None:
        # a launcher that died while this process started, or a shutdown that did not
        # pass the spin loop's end: the nodes are destroyed; skip the interpreter's
        # teardown (module and DDS finalisers, about 0.2 s on a busy machine)
        if death.gone():
            death.leave(blocking=False)

    atexit.register(leave_at_exit)
    threading.Thread(target=watch, name='furuta-launcher-watch', daemon=True).start()


def _at_eof(fd: int) -> bool:
    """Whether a pipe's writers have all gone (EOF now, without blocking)."""
    try:
        readable, _, _ = select.select([fd], [], [], 0.0)
        return bool(readable) and not os.read(fd, 512)
    except OSError:
        return True
