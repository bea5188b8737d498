"""composed: every node of the loop in one process, on one executor.

Takes the same ROS arguments as the single-node executables; ``--params-file`` entries
are matched to the nodes by name, ``-r __ns:=/rig1`` moves all of them.
"""

from __future__ import annotations

from collections.abc import Sequence

from rclpy.node import Node

from furuta_control.controller_node import ControllerNode
from furuta_control.node_support import run_nodes
from furuta_control.theta_filter_node import ThetaFilterNode
from furuta_friction.compensator_node import FrictionCompensatorNode
from furuta_sim.simulator_node import SimulatorNode


def make_graph() -> list[Node]:
    """The four nodes of the loop (downstream first, so their subscriptions exist early)."""
    return [FrictionCompensatorNode(), ControllerNode(), ThetaFilterNode(), SimulatorNode()]


def main(args: Sequence[str] | None = None) -> int:
    """Run the composed graph."""
    return run_nodes(make_graph, args, 'the whole Furuta loop in one process')


if __name__ == '__main__':
    raise SystemExit(main())
