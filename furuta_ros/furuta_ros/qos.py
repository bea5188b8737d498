"""Quality-of-service profiles of the loop, the recorder and /clock.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Control path: best effort, keep last, small depth (design: drops are counted, not hidden).
CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                         history=HistoryPolicy.KEEP_LAST, depth=5,
                         durability=DurabilityPolicy.VOLATILE)


#: Loop publishers with ``reliable_recording``: a reliable writer also serves the loop's
#: best-effort readers (no retransmission to them), and its history lets a RELIABLE recorder
#: that fell behind get every sample again. KEEP_LAST never blocks the publisher: a reader
#: more than the depth behind loses samples (and the recorder counts them as gaps). 2 s at
#: 1 kHz: a subscriber process stopped for 1 s lost 807 of 5000 samples with depth 100
#: (Fast DDS repairs only what the writer still holds), 1 with 1000, none with 2000 (1.5 s
#: stops); the histories cost ~4 MB over the graph.
RELIABLE_DEPTH = 2000


#: The recorder's loop readers (and the bare chain's sink): best effort, deep enough for the
#: messages between two batches (furuta_ros.batch_reader) and for a recorder that falls
#: behind for a while; what it loses beyond that it counts as gaps.
RECORDING_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                           history=HistoryPolicy.KEEP_LAST, depth=1000)


RELIABLE_CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE,
                                  history=HistoryPolicy.KEEP_LAST, depth=RELIABLE_DEPTH,
                                  durability=DurabilityPolicy.VOLATILE)


#: /clock (lockstep): best effort, keep last 1, as rclcpp's ClockQoS and as every rclpy
#: TimeSource subscribes; a reliable writer costs more per sample and buys nothing here.
CLOCK_QOS = QoSProfile(reliability=ReliabilityPolicy.BEST_EFFORT,
                       history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.VOLATILE)
