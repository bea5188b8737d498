"""How a launcher (``furuta run``, ``bench``, ``paper``) ends, and how its nodes end with it.

* SIGINT, SIGTERM and SIGHUP to the launcher raise :class:`Interrupted` in its main thread:
  the graph is stopped as after Ctrl-C and the command exits with 128 + the signal number
  (130, 143, 129). Further signals while it stops are ignored, so the stop completes.
* Every node process is tied to the launcher twice, so that it stops with the launcher
  however that dies (SIGKILL too): ``PR_SET_PDEATHSIG`` (the kernel sends the child
  SIGTERM when the launcher's forking thread ends) and a pipe whose write end only the
  launcher holds (the node sees EOF and sends itself SIGTERM:
  ``furuta_ros.launcher_tie.stop_with_launcher``). SIGTERM is a clean node shutdown:
  the recorder closes its bag, the driver commands 0 V with the amplifier disabled.

Only the standard library at import time: tests/conftest.py imports
:func:`random_domain_id` before any ROS environment is set.
"""

from __future__ import annotations

import ctypes
import os
import secrets
import signal
import sys
import threading
from collections.abc import Callable

from furuta_core.errors import ParameterError

#: The signals a launcher answers by stopping its graph; exit code 128 + the signal number.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

#: What a node gets when its launcher dies: rclpy's handler makes it a clean shutdown.
DEATH_SIGNAL = signal.SIGTERM

_PR_SET_PDEATHSIG = 1   # <linux/prctl.h>

#: Domain ids chosen at random: 1..101, never 0 (everyone's default) and inside the range
#: whose ports stay out of Linux's ephemeral port range (the ROS 2 docs' advice).
RANDOM_DOMAINS = range(1, 102)


def random_domain_id() -> int:
    """A ROS_DOMAIN_ID from the OS's randomness (``secrets``), in RANDOM_DOMAINS."""
    return RANDOM_DOMAINS[secrets.randbelow(len(RANDOM_DOMAINS))]


class Interrupted(KeyboardInterrupt):
    """A stop signal reached the launcher; ``signum`` says which (exit 128 + signum)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a death by that signal."""
        return 128 + self.signum


def signal_name(signum: int) -> str:
    """'SIGTERM' for 15."""
    return signal.Signals(signum).name


def handle_stop_signals() -> None:
    """SIGINT, SIGTERM, SIGHUP raise Interrupted once; later ones are ignored.

    Only from the main thread (where Python runs signal handlers); elsewhere a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for signum in STOP_SIGNALS:
        signal.signal(signum, _interrupt)


def _interrupt(signum: int, _frame: object) -> None:
    for other in STOP_SIGNALS:
        signal.signal(other, _ignore_while_stopping)
    raise Interrupted(signum)


def _ignore_while_stopping(signum: int, _frame: object) -> None:
    print(f'furuta: {signal_name(signum)} ignored: stopping the graph already',
          file=sys.stderr)


def interrupt_code(exc: KeyboardInterrupt) -> int:
    """The exit code for an interrupt: 128 + its signal (a bare KeyboardInterrupt: SIGINT)."""
    return exc.exit_code if isinstance(exc, Interrupted) else 128 + signal.SIGINT


# --- ties between the launcher and its node processes ----------------------------------

class LauncherTie:
    """The launcher's end of the ties: a pipe, and the ``preexec_fn`` of every node child.

    Fork the children from the main thread: PR_SET_PDEATHSIG fires when the *thread* that
    forked the child ends, not the process.
    """

    def __init__(self) -> None:
        libc = ctypes.CDLL(None, use_errno=True)
        self._prctl = libc.prctl
        self._prctl.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong,
                                ctypes.c_ulong]
        # non-inheritable: a child gets only the read end (pass_fds), so the write end
        # closes exactly when this process goes
        self.read_fd, self._write_fd = os.pipe()

    def child_env(self) -> dict[str, str]:
        """The environment of a node child: ours, plus the read end's number."""
        from furuta_ros.launcher_tie import LAUNCHER_FD_ENV

        return {**os.environ, LAUNCHER_FD_ENV: str(self.read_fd)}

    def preexec(self, then: Callable[[], None] | None = None) -> Callable[[], None]:
        """preexec_fn: die with the launcher (SIGTERM), then run ``then``."""
        launcher = os.getpid()
        prctl = self._prctl

        def apply() -> None:
            prctl(_PR_SET_PDEATHSIG, DEATH_SIGNAL, 0, 0, 0)
            if os.getppid() != launcher:     # it died between fork() and prctl()
                os._exit(128 + DEATH_SIGNAL)
            if then is not None:
                then()
        return apply

    def close(self) -> None:
        """Close both ends (after every child has stopped); idempotent."""
        for fd in (self.read_fd, self._write_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.read_fd = self._write_fd = -1


def choose_domain(domain_id: int | None) -> int:
    """The run's ROS_DOMAIN_ID: --domain-id, else the environment's, else a random one.

    The random one comes from the OS's randomness, in 1..101 (never 0, everyone's default).
    Discovery is kept on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) unless the
    environment already says otherwise.
    """
    if domain_id is None:
        env = os.environ.get('ROS_DOMAIN_ID', '')
        domain_id = int(env) if env.isdigit() else random_domain_id()
    if not 0 <= domain_id <= 232:
        raise ParameterError(f'--domain-id {domain_id} is outside 0..232')
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(f'ROS_DOMAIN_ID={domain_id}, discovery range '
          f'{os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]}', file=sys.stderr)
    return domain_id
