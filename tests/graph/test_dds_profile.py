"""The stack's Fast DDS profile (furuta_ros/fastdds_profiles.xml): every node process loads
it unless the user chose a profile file, and its reliable writers then get their samples
acknowledged within the profile's heartbeat period (Fast DDS default: 3 s)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from furuta_ros.dds_profile import CWD_PROFILES, PROFILES_ENV, profiles_file, use_stack_profiles

#: a node process started through furuta_ros.main.run_nodes, as every node of the stack is:
#: a reliable writer that, once matched, publishes one sample and prints how long (s) the
#: reader took to acknowledge it. A reader acknowledges on the writer's heartbeat only.
WRITER = """
import time
import rclpy
from rclpy.duration import Duration
from rclpy.node import Node
from std_msgs.msg import Int32
from furuta_ros.main import run_nodes
from furuta_ros.qos import RELIABLE_CONTROL_QOS

def factory():
    node = Node('ack_writer')
    pub = node.create_publisher(Int32, 'ack_probe', RELIABLE_CONTROL_QOS)
    def probe():
        if pub.get_subscription_count() == 0:
            return
        pub.publish(Int32(data=1))
        start = time.monotonic()
        acked = pub.wait_for_all_acked(Duration(seconds=10))
        print(f'{acked} {time.monotonic() - start:.3f}', flush=True)
        rclpy.shutdown()
    node.create_timer(0.5, probe)
    return [node]

raise SystemExit(run_nodes(factory, None, 'ack probe'))
"""

READER = """
import rclpy
from rclpy.node import Node
from std_msgs.msg import Int32
from furuta_ros.qos import RELIABLE_CONTROL_QOS
rclpy.init()
node = Node('ack_reader')
node.create_subscription(Int32, 'ack_probe', lambda _msg: None, RELIABLE_CONTROL_QOS)
rclpy.spin(node)
"""


def test_stack_profiles_unless_the_user_chose_a_file(
        monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(PROFILES_ENV, raising=False)
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == str(profiles_file())
    assert profiles_file().is_file()
    monkeypatch.setenv(PROFILES_ENV, '/elsewhere/mine.xml')
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == '/elsewhere/mine.xml'
    # Fast DDS loads this one when the variable is unset: it is the user's choice too
    monkeypatch.delenv(PROFILES_ENV)
    (tmp_path / CWD_PROFILES).write_text('<profiles/>')
    use_stack_profiles()
    assert PROFILES_ENV not in os.environ


def test_node_process_writer_is_acknowledged_within_the_heartbeat_period() -> None:
    env = {k: v for k, v in os.environ.items() if k != PROFILES_ENV}
    reader = subprocess.Popen([sys.executable, '-c', READER], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        out = subprocess.run([sys.executable, '-c', WRITER], env=env, capture_output=True,
                             text=True, timeout=60, check=True).stdout.split()
    finally:
        reader.kill()
        reader.wait()
    assert out[0] == 'True', out
    # 50 ms heartbeats: ~0.06 s measured; without the profile 2.1-3.0 s
    assert float(out[1]) < 1.0, out
