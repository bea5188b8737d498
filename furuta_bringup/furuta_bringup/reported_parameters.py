"""The parameters a run's nodes report: asked over their own parameter services, and every
change they announce on ``/parameter_events``. The recorder stores both in the bag, so a
bag says what each node actually ran with, not what its launcher meant to give it."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from rcl_interfaces.msg import ParameterEvent, ParameterValue
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.node import Node
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import qos_profile_parameter_events
from rclpy.task import Future

from furuta_ros.stamps import stamp_to_ns

#: the loop's nodes, asked when no run_info names them (a recorder started by hand)
LOOP_NODES = ('simulator', 'driver', 'theta_filter', 'controller', 'friction_compensator')
#: at most this many changes are kept (a flood of events is counted, not stored)
MAX_CHANGES = 10_000
#: how often nodes not yet answered are asked again (s)
ASK_PERIOD_S = 0.5


def plain(value: ParameterValue) -> Any:
    """A parameter value as JSON can hold it (arrays as lists, non-finite floats as None)."""
    out = parameter_value_to_python(value)
    if isinstance(out, (bytes, bytearray)):
        return list(out)
    if isinstance(out, float):
        return out if math.isfinite(out) else None
    if not isinstance(out, (bool, int, str)) and out is not None:
        return [v if not isinstance(v, float) or math.isfinite(v) else None for v in out]
    return out


class ReportedParameters:
    """Asks each of ``nodes`` (names relative to ``node``'s namespace) for all its parameters
    once its services are up, and keeps the changes the nodes announce afterwards.

    ``at_start``: node -> {parameter: value}, as each node first answered (None: declared
    without a value, as an empty array is); ``changes``:
    what each node announced later, in order (stamp_ns, node, name, value); ``dropped``:
    changes not kept beyond MAX_CHANGES; events of nodes not asked are ignored.
    """

    def __init__(self, node: Node, nodes: Sequence[str],
                 guard: Callable[[Callable[..., Any]], Callable[..., Any]]) -> None:
        self._node = node
        ns = node.get_namespace().rstrip('/')
        self._full = {f'{ns}/{name}': name for name in nodes}
        self.at_start: dict[str, dict[str, Any]] = {}
        self.changes: list[dict[str, Any]] = []
        self.dropped = 0
        self._asking: set[str] = set()
        self._clients = {name: (node.create_client(ListParameters, f'{full}/list_parameters'),
                                node.create_client(GetParameters, f'{full}/get_parameters'))
                         for full, name in self._full.items()}
        self._timer = node.create_timer(ASK_PERIOD_S, guard(self._ask))
        node.create_subscription(ParameterEvent, '/parameter_events', guard(self._on_event),
                                 qos_profile_parameter_events)

    @property
    def complete(self) -> bool:
        """Every node has answered."""
        return len(self.at_start) == len(self._clients)

    def summary(self) -> dict[str, Any]:
        """What the bag stores."""
        return {'at_start': self.at_start, 'changes': self.changes,
                'dropped_changes': self.dropped,
                'unanswered': sorted(set(self._clients) - set(self.at_start))}

    def _ask(self) -> None:
        for name, (lister, _) in self._clients.items():
            if name in self.at_start or name in self._asking or not lister.service_is_ready():
                continue
            self._asking.add(name)
            request = ListParameters.Request()
            request.depth = ListParameters.Request.DEPTH_RECURSIVE
            lister.call_async(request).add_done_callback(
                lambda future, n=name: self._on_list(n, future))
        if self.complete:
            self._timer.cancel()

    def _on_list(self, name: str, future: Future) -> None:
        response = future.result()
        if response is None:
            self._asking.discard(name)
            return
        names = list(response.result.names)
        request = GetParameters.Request()
        request.names = names
        self._clients[name][1].call_async(request).add_done_callback(
            lambda f: self._on_get(name, names, f))

    def _on_get(self, name: str, names: list[str], future: Future) -> None:
        response = future.result()
        if response is not None and len(response.values) == len(names):
            self._asking.discard(name)
            self.at_start[name] = {n: plain(v) for n, v in zip(names, response.values,
                                                                  strict=True)}
            return
        # rclpy answers nothing at all if one parameter has no value (an empty array
        # declared by type): ask for each one alone, that one is then None. One request at
        # a time: a service keeps the last 10 requests, and 27-40 sent at once lost some, so
        # the node was never reported (unanswered in 16 of 16 lockstep runs under load)
        self._ask_one(name, names, {})

    def _ask_one(self, name: str, names: list[str], values: dict[str, Any]) -> None:
        one = names[len(values)]
        request = GetParameters.Request()
        request.names = [one]
        self._clients[name][1].call_async(request).add_done_callback(
            lambda f: self._on_one(name, names, values, one, f))

    def _on_one(self, name: str, names: list[str], values: dict[str, Any], one: str,
                future: Future) -> None:
        response = future.result()
        values[one] = plain(response.values[0]) if response is not None and response.values \
            else None
        if len(values) < len(names):
            self._ask_one(name, names, values)
            return
        self._asking.discard(name)
        self.at_start[name] = {n: values[n] for n in names}

    def _on_event(self, event: ParameterEvent) -> None:
        name = self._full.get(event.node)
        if name is None:
            return
        # declarations (new_parameters) are what at_start reports; a change is a change
        for p in event.changed_parameters:
            if len(self.changes) >= MAX_CHANGES:
                self.dropped += 1
                continue
            self.changes.append({'stamp_ns': stamp_to_ns(event.stamp), 'node': name,
                                 'name': p.name, 'value': plain(p.value)})
