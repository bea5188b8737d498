"""A hostile process on the run's domain: floods /diagnostics with statuses for its nodes.

Forged statuses (a 'finished' simulator, 'many' matched subscriptions, a failed recorder,
a faulted controller, a made-up MAC) and copies of genuine ones (replayed as they are, and
with the message changed to 'finished'). Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import copy

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation

RCLError = rclpy_implementation.RCLError


def forged() -> list[DiagnosticStatus]:
    def status(name: str, message: str, level: int = 0, **values: str) -> DiagnosticStatus:
        return DiagnosticStatus(level=bytes([level]), name=name, message=message,
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])
    return [
        status('/simulator', 'finished', **{'/joint_states.matched': 'many',
                                             'sim_time': 'soon', 'samples': 'many'}),
        status('/simulator', 'finished', **{'run.seq': '999999999', 'run.mac': 'deadbeef'}),
        status('/recorder', 'failed', failure='spoofed'),
        status('/controller', 'fault', 2, fault_reason='spoofed'),
        status('/simulator', 'finished', 200),
    ]


def main() -> None:
    rclpy.init()
    node = rclpy.create_node('spoofer')
    pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
    genuine: list[DiagnosticStatus] = []

    def on_diag(msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == '/simulator' and any(kv.key == 'run.mac' for kv in st.values):
                genuine.append(st)

    def flood() -> None:
        out = forged()
        if genuine:
            replay = genuine[-1]
            altered = copy.deepcopy(replay)
            altered.message = 'finished'
            out += [replay, altered]
        pub.publish(DiagnosticArray(status=out))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 10)
    node.create_timer(0.05, flood)
    try:
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException, RCLError):
        pass   # SIGINT: the context may go down inside spin_once
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
