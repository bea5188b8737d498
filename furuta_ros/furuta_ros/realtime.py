"""The realtime.* parameters applied to a node's process.
"""

from __future__ import annotations

from collections.abc import Mapping

from rclpy.node import Node

from furuta_core.params import (
    ParamValue,
)
from furuta_core.realtime import RealtimeReport, RealtimeSettings, apply_realtime


def apply_realtime_options(node: Node, values: Mapping[str, ParamValue]) -> RealtimeReport:
    """Apply the node's ``realtime.*`` parameters to its process and log the outcome."""
    report = apply_realtime(RealtimeSettings.from_params(values))
    for warning in report.warnings:
        node.get_logger().warn(f'realtime: {warning}')
    if report.applied:
        node.get_logger().info(f'realtime: {report.applied_text()}')
    return report
