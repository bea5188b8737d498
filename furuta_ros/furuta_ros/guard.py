"""One guard per node: an exception in a callback is counted, logged throttled, and the node goes
on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from rclpy.node import Node

from furuta_ros.diagnostics import ERROR, WARN
from furuta_ros.throttle import throttled_logger

Callback = TypeVar('Callback', bound=Callable[..., Any])


class CallbackGuard:
    """Keeps a node alive when one of its callbacks raises: hostile input is normal input.

    ``guard(callback)`` returns a wrapper that catches any Exception, counts it
    (``errors``, the ``callback_errors`` diagnostics key), logs it at most once a second,
    and calls ``on_error`` (the node's safe reaction: e.g. drop the held command). A
    wrapped service callback answers with its response object, ``success`` False where it
    has one. KeyboardInterrupt, SystemExit, and anything raised once the context has shut
    down (a publish racing SIGINT) pass: shutdown is not an error (run_nodes handles it).
    """

    def __init__(self, node: Node, on_error: Callable[[], None] | None = None) -> None:
        self._node = node
        self._on_error = on_error
        self.errors = 0
        self.last_error = ''

    def __call__(self, callback: Callback) -> Callback:
        name = getattr(callback, '__name__', 'callback')

        def guarded(*args: Any) -> Any:
            try:
                return callback(*args)
            except Exception as exc:  # noqa: BLE001 - counted and logged, the node lives on
                if not self._node.context.ok():
                    raise
                self._failed(name, exc)
                response: Any = args[1] if len(args) == 2 else None   # a service: (req, resp)
                if hasattr(response, 'success'):
                    response.success = False
                if hasattr(response, 'message'):
                    response.message = f'internal error: {exc!r}'
                return response
        return guarded  # type: ignore[return-value]

    def _failed(self, name: str, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f'{name}: {exc!r}'
        throttled_logger(self._node).error(
            f'callback {name} raised {exc!r}: counted (callback_errors), the node goes on',
            throttle_duration_sec=1.0)
        if self._on_error is not None:
            try:
                self._on_error()
            except Exception as inner:  # noqa: BLE001 - the safe reaction must not kill it
                throttled_logger(self._node).error(f'safe reaction after {name} failed: {inner!r}',
                                                   throttle_duration_sec=1.0)

    def report(self, report: Callable[[], tuple[int, str, Mapping[str, Any]]]
               ) -> Callable[[], tuple[int, str, Mapping[str, Any]]]:
        """A diagnostics report function that adds ``callback_errors`` and ``last_error``
        and, should the report itself raise, still answers (ERROR, with the reason)."""
        def guarded() -> tuple[int, str, Mapping[str, Any]]:
            try:
                level, message, values = report()
            except Exception as exc:  # noqa: BLE001 - diagnostics must keep coming
                self._failed('report', exc)
                return ERROR, 'report failed', self._values()
            if self.errors:
                level = max(level, WARN)
            return level, message, {**values, **self._values()}
        return guarded

    def _values(self) -> dict[str, Any]:
        return {'callback_errors': self.errors, 'last_callback_error': self.last_error}
