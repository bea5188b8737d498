"""ParameterBinding: validate in on-set, apply in post-set (as ros2/demos)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from furuta_core.errors import ParameterError  # noqa: E402
from furuta_core.params import ParamValue, get_float  # noqa: E402
from furuta_ros.parameters import ParameterBinding  # noqa: E402


class _Probe(Node):
    """A node whose config is arm_hold, refusing arm_hold above 0.5 as 'wrong together'."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('controller', **kwargs)
        self.seen: list[tuple[float, float]] = []
        self.binding = ParameterBinding(self, 'controller', self._build, self._on_change)

    @staticmethod
    def _build(values: Mapping[str, ParamValue]) -> float:
        hold = get_float(values, 'arm_hold')
        if hold > 0.5:
            raise ParameterError(f"arm_hold={hold} is above this probe's 0.5 s")
        return hold

    def _on_change(self, config: float, _values: Mapping[str, ParamValue]) -> None:
        # what rclpy holds when the change is applied: post-set sees the new value stored
        self.seen.append((config, self.get_parameter('arm_hold').value))


def test_an_accepted_change_is_applied_after_rclpy_stored_it(harness: Any) -> None:
    probe = harness.add(_Probe)
    result = probe.set_parameters([Parameter('arm_hold', value=0.3)])[0]
    assert result.successful
    assert probe.seen == [(0.3, 0.3)]
    assert probe.binding.config == 0.3


def test_a_refused_change_applies_nothing_and_says_why(harness: Any) -> None:
    probe = harness.add(_Probe)
    before = probe.binding.config
    result = probe.set_parameters([Parameter('arm_hold', value=0.9)])[0]
    assert not result.successful and '0.5 s' in result.reason
    assert probe.seen == [] and probe.binding.config == before
    assert probe.get_parameter('arm_hold').value == before
    # the next accepted change is not confused by the refused one
    assert probe.set_parameters([Parameter('arm_hold', value=0.2)])[0].successful
    assert probe.seen == [(0.2, 0.2)]
