"""The realtime.* parameters applied to a node's process.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from rclpy.node import Node

from furuta_core.params import (
    ParamValue,
)
from furuta_core.realtime import RealtimeReport, RealtimeSettings, apply_realtime


def apply_realtime_options(node: Node, values: Mapping[str, ParamValue]) -> RealtimeReport:
    """Apply the node's ``realtime.*`` parameters to its process and log the outcome."""
    return apply_realtime_settings(node, RealtimeSettings.from_params(values))


def apply_realtime_settings(node: Node, settings: RealtimeSettings,
                            threads: Sequence[int] | None = None) -> RealtimeReport:
    """Apply ``settings`` to the process (``threads``: to those thread ids only) and log
    the outcome through ``node``."""
    report = apply_realtime(settings, threads)
    what = 'realtime' if threads is None else 'realtime (threads ' + ', '.join(
        str(t) for t in threads) + ')'
    for warning in report.warnings:
        node.get_logger().warn(f'{what}: {warning}')
    if report.applied:
        node.get_logger().info(f'{what}: {report.applied_text()}')
    return report
