"""The Jazzy main() idiom: options, executors, a signal-safe spin loop, startup errors as one
line.
"""

from __future__ import annotations

import argparse
import gc
import signal
import threading
from collections.abc import Callable, Iterable, Sequence

import rclpy
import rclpy.exceptions
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.timer import Timer
from rclpy.utilities import remove_ros_args

from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import (
    check_params_file,
)
from furuta_ros.dds_profile import use_stack_profiles
from furuta_ros.launcher_tie import leave_if_orphaned, stop_with_launcher

EXECUTORS = ('events', 'single')


DEFAULT_EXECUTOR = 'events'


RCLError = _rclpy.RCLError


def make_executor(kind: str, context: rclpy.context.Context | None = None
                  ) -> rclpy.executors.Executor:
    """'events' (rclpy.experimental.EventsExecutor, the default) or 'single'."""
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        executor: rclpy.executors.Executor = EventsExecutor(context=context)
        return executor
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    raise ParameterError(f'executor {kind!r} is not one of {EXECUTORS}')


def split_args(args: Sequence[str] | None, description: str,
               add_arguments: Callable[[argparse.ArgumentParser], None] | None = None
               ) -> tuple[argparse.Namespace, list[str] | None]:
    """Parse this stack's own options (before --ros-args); ROS arguments pass through."""
    import sys
    argv = list(sys.argv if args is None else args)
    exit_on_bad_params_files(argv)
    parser = argparse.ArgumentParser(prog=argv[0] if argv else None, description=description)
    parser.add_argument('--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
                        help='rclpy executor (default: %(default)s)')
    if add_arguments is not None:
        add_arguments(parser)
    options = parser.parse_args(remove_ros_args(argv)[1:])
    return options, argv


def ros_params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths among the ROS arguments (``--ros-args ... [--]``)."""
    files: list[str] = []
    inside = False
    for i, arg in enumerate(argv):
        if arg == '--ros-args':
            inside = True
        elif arg == '--':
            inside = False
        elif inside and arg == '--params-file' and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def exit_on_bad_params_files(argv: Sequence[str]) -> None:
    """Check every parameter file of the ROS arguments before rclpy reads them.

    rclpy ignores unknown nodes and parameters, and fails on bad YAML with a traceback;
    here either is one line on stderr (naming file, node, parameter and what is allowed)
    and exit code 2 (as for a bad option), before anything starts.
    """
    try:
        for path in ros_params_files(argv):
            check_params_file(path)
    except ParameterError as exc:
        _startup_error(exc)
        raise SystemExit(2) from None


def freeze_startup_objects() -> None:
    """Move every object alive now out of the cyclic garbage collector's sight (gc.freeze).

    A node process holds ~130k objects after its imports (rclpy, numpy, scipy); a full
    collection scans all of them: 40 ms on an idle 2-core machine, over 100 ms on a busy
    one, a stall of the 1 kHz loop (and in lockstep of the whole graph) every few seconds.
    Frozen, they are never scanned again; what the loop allocates later is collected as
    before (reference counting frees almost all of it at once).
    """
    gc.collect()
    gc.freeze()


class _ShutdownFlag:
    """Set by the context's on_shutdown callback: a cheap stand-in for rclpy.ok()."""

    def __init__(self) -> None:
        self.down = False

    def set(self) -> None:
        self.down = True


#: The signals a node process stops on (SIGHUP becomes SIGTERM: stop_with_launcher).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


#: s: how often the spin loop looks for a stop signal (a node stops within about this)
STOP_POLL_S = 0.1


class StopSignals:
    """SIGINT and SIGTERM of a node process, in three phases, so that every stop is quiet.

    rclpy's own handlers shut the context down the moment the signal lands: a callback
    still running then fails to publish (the executor logs ``[FATAL] Exception in
    'subscriptions' callback``, and rosout ``publisher's context is invalid``), and a node
    still being built could fail inside ``create_node``. Here the context stays valid until
    every node is destroyed:

    * starting (the nodes are being built; a driver may be retrying its port): a signal
      raises KeyboardInterrupt there, which run_nodes takes as a clean stop;
    * spinning: a signal only sets ``down``; within STOP_POLL_S the spin loop ends (see
      :func:`spin`), the nodes are destroyed (the driver commands 0 V, the recorder closes
      its bag), then the context is shut down;
    * stopping: further signals are ignored, so that the destruction completes.
    """

    def __init__(self) -> None:
        self.phase = 'starting'
        self.down = False
        self.signum = 0

    def install(self) -> None:
        """Install the handlers (main thread only; elsewhere a no-op)."""
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                signal.signal(signum, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signum = self.signum or signum
        if self.phase == 'starting':
            raise KeyboardInterrupt
        self.down = True


def spin(nodes: Iterable[Node], executor_kind: str, stop: StopSignals | None = None) -> None:
    """Spin until shutdown (SIGINT, SIGTERM, rclpy.shutdown, or ``stop.down``).

    Not EventsExecutor.spin(), which ignores both signals on these wheels: a loop of
    bounded (0.1 s) executor calls that tests a flag the context's shutdown sets, not
    rclpy.ok() (a lock and a C call per callback: ~8 % of a composed graph's CPU).
    """
    nodes = list(nodes)
    executor = make_executor(executor_kind)
    for node in nodes:
        executor.add_node(node)
    flag = _ShutdownFlag()
    context = rclpy.get_default_context()
    context.on_shutdown(flag.set)      # called at once if already shut down
    pending = [Future()]
    watch: Timer | None = None
    if stop is not None and nodes:
        # The events executor's bounded call returns after its timeout only once it runs
        # out of events: a lockstep graph never does (measured: composed, still spinning
        # 20 s after SIGINT). So a steady 10 Hz timer completes the call's future once a
        # stop signal came; from a callback, never from the signal handler, which may
        # interrupt the executor while it holds the future's lock.
        def complete_on_stop() -> None:
            if stop.down and not pending[0].done():
                pending[0].set_result(None)
        watch = nodes[0].create_timer(STOP_POLL_S, complete_on_stop,
                                      clock=Clock(clock_type=ClockType.STEADY_TIME))
    freeze_startup_objects()
    if executor_kind == 'events':
        # Many callbacks per call into the executor: each spin_once() call also runs
        # Context.ok() in Python, 6-8 % of a composed graph's CPU. The future completes
        # only on a stop signal (a new one each time: nothing piles up on it); the call
        # returns after 0.1 s without events, at shutdown, or then. Lockstep, composed:
        # 2.9x -> 3.4x real time.
        def step() -> None:
            pending[0] = Future()
            executor.spin_until_future_complete(pending[0], timeout_sec=STOP_POLL_S)
    else:
        def step() -> None:
            executor.spin_once(timeout_sec=STOP_POLL_S)
    if stop is not None:
        stop.phase = 'spinning'
    try:
        while not flag.down and not (stop is not None and stop.down):
            step()
    finally:
        # the launcher's death: its safety actions, then gone at once (no teardown)
        leave_if_orphaned()
        if stop is not None:
            stop.phase = 'stopping'
        if watch is not None:
            nodes[0].destroy_timer(watch)
        executor.shutdown(timeout_sec=1.0)


def run_nodes(factory: Callable[..., Sequence[Node]], args: Sequence[str] | None,
              description: str,
              add_arguments: Callable[[argparse.ArgumentParser], None] | None = None) -> int:
    """The Jazzy main() idiom around ``factory``; returns the process exit code.

    A bad parameter or another FurutaError during construction exits with code 2 and
    one line naming what was wrong, never a traceback. With ``add_arguments`` the factory
    is called with the parsed options.
    """
    options, argv = split_args(args, description, add_arguments)
    stop = StopSignals()
    nodes: Sequence[Node] = ()
    code = 0
    try:
        use_stack_profiles()
        # rclpy's handlers would shut the context down under a running callback
        rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
        stop.install()
        stop_with_launcher(rclpy.get_default_context())
        nodes = factory(options) if add_arguments is not None else factory()
        spin(nodes, options.executor, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (FurutaError, rclpy.exceptions.ParameterException) as exc:
        _startup_error(exc)
        code = 2
    except RCLError:
        if rclpy.ok():
            raise
        # SIGINT/SIGTERM shut the context down while a callback was still publishing
        # (composed: the signal lands mid-chain): that is a clean exit, not a crash
    finally:
        stop.phase = 'stopping'
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
    return code


def _startup_error(exc: Exception) -> None:
    import sys
    text = str(exc)
    if isinstance(exc, rclpy.exceptions.InvalidParameterTypeException):
        text += ' (a double parameter needs a decimal point, e.g. 100.0)'
    print(f'error: {text}', file=sys.stderr)
