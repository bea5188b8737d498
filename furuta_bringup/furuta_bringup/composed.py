"""composed: every node of the loop in one process, on one executor.

Takes the same ROS arguments as the single-node executables; ``--params-file`` entries
are matched to the nodes by name, ``-r __ns:=/rig1`` moves all of them.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence

from rclpy.node import Node

from furuta_bringup.recorder_node import RecorderNode
from furuta_control.controller_node import ControllerNode
from furuta_control.theta_filter_node import ThetaFilterNode
from furuta_friction.compensator_node import FrictionCompensatorNode
from furuta_ros.gil import prefer_short_switch_interval
from furuta_ros.main import run_nodes
from furuta_sim.simulator_node import SimulatorNode


def make_graph(options: argparse.Namespace) -> list[Node]:
    """The nodes of the loop, the source (simulator or driver, none with ``--driver none``)
    first.

    Built downstream first, so their subscriptions exist early; listed with the source
    first because run_nodes destroys them in this order: on any stop (a signal, the
    launcher's death) the driver commands 0 V before the recorder spends time closing
    its bag.
    """
    downstream: list[Node] = [RecorderNode()] if options.record else []
    downstream += [FrictionCompensatorNode(), ControllerNode(), ThetaFilterNode()]
    if options.driver == 'none':
        return downstream
    if options.driver == 'hw':
        from furuta_hw.driver_node import DriverNode
        prefer_short_switch_interval()      # as the driver's own main() does
        source: Node = DriverNode()
    else:
        source = SimulatorNode()
    return [source, *downstream]


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--record', action='store_true',
                        help='also run the recorder node (parameters: recorder.*): on the '
                        "loop's executor, or with recorder.reader_thread on a thread of its "
                        'own (furuta run: in lockstep and in realtime)')
    parser.add_argument('--driver', choices=('sim', 'hw', 'none'), default='sim',
                        help='the simulator node, the hardware driver node (driver.*), or '
                        "none: the loop nodes only (furuta run --driver hw runs the driver in "
                        "a process of its own, off the loop's GIL)")


def main(args: Sequence[str] | None = None) -> int:
    """Run the composed graph."""
    return run_nodes(make_graph, args, 'the whole Furuta loop in one process', _add_arguments)


if __name__ == '__main__':
    raise SystemExit(main())
