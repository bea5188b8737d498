"""Console-script entry points that are quiet from the first instant.

A node's imports (rclpy, numpy, scipy, python-control with matplotlib) take seconds on a
busy machine; a Ctrl-C in that time would print a KeyboardInterrupt traceback from deep
inside some import. These entry points install the stop handling first, with the standard
library only, then import the node's module and call its ``main()``, which installs its
own (:class:`furuta_ros.main.StopSignals`). A SIGINT or SIGTERM before that
ends the process at once, silently, with the code a stopped node exits with (0), or the
given one (``furuta``: 128 + the signal, as it documents). SIGHUP keeps its default
action until the node's main() catches it (it ends the process silently, as a hangup
does); that SIGHUP is caught marks a node whose rclpy is up (the tests rely on it).
What comes before this module runs, the interpreter's own start (its site imports, tens
of ms), is Python's: a Ctrl-C there still prints Python's traceback.

Standard library only, at import time: this module is what every console script imports.
``python -m furuta_ros.entry MODULE ARGS...`` runs ``MODULE.main()`` the same way, with
``sys.argv`` = [MODULE, ARGS...] (how ``furuta run`` starts its node processes).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
from collections.abc import Callable

#: the signals that stop a process that is still importing
IMPORT_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _node_code(_signum: int) -> int:
    return 0


def run_quietly(module: str, exit_code: Callable[[int], int] = _node_code,
                attr: str = 'main') -> int:
    """Import ``module`` under quiet stop handlers, then return ``module.attr()``.

    Nothing has started while the import runs (no context, no file, no process), so a
    stop signal then is answered with ``os._exit(exit_code(signum))``: no traceback, no
    teardown to wait for.
    """
    def stop_now(signum: int, _frame: object) -> None:
        try:
            sys.stderr.flush()
        finally:
            os._exit(exit_code(signum))

    for signum in IMPORT_STOP_SIGNALS:
        signal.signal(signum, stop_now)
    main: Callable[[], int | None] = getattr(importlib.import_module(module), attr)
    return int(main() or 0)


def _run_module_from_argv() -> int:
    if len(sys.argv) < 2:
        print('usage: python -m furuta_ros.entry MODULE [ARGS...]', file=sys.stderr)
        return 2
    module = sys.argv[1]
    sys.argv = [module, *sys.argv[2:]]
    return run_quietly(module)


if __name__ == '__main__':
    raise SystemExit(_run_module_from_argv())
