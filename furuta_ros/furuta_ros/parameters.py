"""Parameters from furuta_core.params specs: descriptors, on-set validation, a frozen snapshot.
"""

from __future__ import annotations

import math
import traceback
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile

from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import (
    NODE_SPECS,
    ParamSpec,
    ParamValue,
    paper_defaults,
)
from furuta_ros.clock import FOLLOWS_SIMULATOR_CLOCK, follow_simulator_clock
from furuta_ros.qos import CONTROL_QOS, RELIABLE_CONTROL_QOS
from furuta_ros.tap import LoopTap, TapError, node_tap

_ROS_TYPE = {
    'bool': ParameterType.PARAMETER_BOOL,
    'int': ParameterType.PARAMETER_INTEGER,
    'float': ParameterType.PARAMETER_DOUBLE,
    'str': ParameterType.PARAMETER_STRING,
    'float_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}


Config = TypeVar('Config')


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """A ParameterDescriptor carrying the spec's description, unit, range and read-only flag."""
    unit = f' [{spec.unit}]' if spec.unit else ''
    d = ParameterDescriptor(name=spec.name, type=_ROS_TYPE[spec.kind],
                            description=spec.description + unit,
                            additional_constraints=spec.range_text(),
                            read_only=spec.read_only)
    if spec.kind == 'float' and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [FloatingPointRange(
            from_value=-math.inf if spec.low is None else float(spec.low),
            to_value=math.inf if spec.high is None else float(spec.high), step=0.0)]
    elif spec.kind == 'int' and spec.low is not None and spec.high is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=1)]
    return d


class ParameterBinding:
    """Declares a node's parameters once and keeps a validated, frozen snapshot of them.

    ``build(values)`` turns the full value dict into the node's typed config and raises
    ParameterError for combinations that are wrong together. A runtime change is validated
    and built in the on-set callback, which refuses it with that reason (nothing of it is
    applied); an accepted one is applied in the post-set callback, once rclpy has stored
    the values, and reaches ``on_change`` there (as ros2/demos: validate in on-set, act in
    post-set).
    """

    def __init__(self, node: Node, kind: str, build: Callable[[Mapping[str, ParamValue]], Any],
                 on_change: Callable[[Any, Mapping[str, ParamValue]], None] | None = None
                 ) -> None:
        self._node = node
        self._specs = {s.name: s for s in NODE_SPECS[kind]}
        self._build = build
        self._on_change = on_change
        defaults = paper_defaults()[kind]
        values: dict[str, ParamValue] = {}
        for name, spec in self._specs.items():
            default = defaults[name]
            if spec.kind == 'float_array' and not default:
                declared = node.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                  descriptor(spec))
            else:
                declared = node.declare_parameter(name, default, descriptor(spec))
            raw = declared.value
            values[name] = spec.validate([] if raw is None else _plain(raw))
        self.values: Mapping[str, ParamValue] = values
        self.config = self._checked_build(values)
        #: with ``record_tap``: the node's loop tap (furuta_ros.tap), else None
        self.tap = self._make_tap(str(values.get('record_tap') or ''))
        self._accepted: tuple[dict[str, ParamValue], Any] | None = None
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)
        if kind in FOLLOWS_SIMULATOR_CLOCK:
            follow_simulator_clock(node)

    def _checked_build(self, values: Mapping[str, ParamValue]) -> Any:
        """``build(values)``; any exception other than a FurutaError (a defect of the core:
        numpy on a degenerate input, say) is raised as a ParameterError, so a start exits 2
        with one line and a runtime change is refused, with the reason."""
        try:
            return self._build(values)
        except FurutaError:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure to build is a refusal
            raise ParameterError(f'these values cannot be used together: building the '
                                 f'configuration failed ({type(exc).__name__}: {exc})') from exc

    def publisher_qos(self) -> QoSProfile:
        """The QoS of the node's loop publishers: CONTROL_QOS, or reliable with
        ``reliable_recording`` (read-only, so fixed for the publishers' lifetime)."""
        return RELIABLE_CONTROL_QOS if self.values.get('reliable_recording') else CONTROL_QOS

    def tapped(self, pub: Any, topic: str) -> Any:
        """Loop publisher ``pub`` of ``topic``, through the node's tap if it has one."""
        return pub if self.tap is None else self.tap.publisher(pub, topic)

    def _make_tap(self, path: str) -> LoopTap | None:
        if not path:
            return None
        try:
            return node_tap(self._node, path)
        except TapError as exc:
            raise ParameterError(f'parameter record_tap: {exc}') from None

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.values)
        try:
            for p in params:
                spec = self._specs.get(p.name)
                if spec is None:
                    continue  # use_sim_time and other rclpy-owned parameters
                candidate[p.name] = spec.validate(_plain(p.value))
            config = self._checked_build(candidate)
        except FurutaError as exc:
            cause = exc.__cause__
            if cause is not None and not isinstance(cause, FurutaError):
                # a defect of the core, refused all the same: keep where it came from
                self._node.get_logger().error(
                    f'parameter change refused: {exc}\n' + ''.join(
                        traceback.format_exception(cause)))
            else:
                self._node.get_logger().warn(f'parameter change refused: {exc}')
            self._accepted = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._accepted = (candidate, config)
        return SetParametersResult(successful=True)

    def _post_set(self, _params: list[Parameter]) -> None:
        accepted, self._accepted = self._accepted, None
        if accepted is None:
            return
        self.values, self.config = accepted
        if self._on_change is not None:
            self._on_change(self.config, self.values)


def _plain(value: Any) -> ParamValue:
    if isinstance(value, (bool, int, float, str)):
        return value
    return [float(v) for v in value]
