"""The stack's Fast DDS profiles (furuta_ros/fastdds_profiles*.xml): every node process loads
one unless the user chose a profile file, its reliable writers then get their samples
acknowledged within the profile's heartbeat period (Fast DDS default: 3 s), and a process
that asks for UDP only on a LOCALHOST range gets no shared-memory data path."""

from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from furuta_ros.dds_profile import (
    CWD_PROFILES,
    PROFILES_ENV,
    RANGE_ENV,
    TRANSPORTS_ENV,
    profiles_file,
    use_stack_profiles,
)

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
    monkeypatch.delenv(TRANSPORTS_ENV, raising=False)
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == str(profiles_file())
    assert profiles_file().is_file()
    # UDP only on a LOCALHOST range: the loopback file, also over an inherited stack file
    monkeypatch.setenv(TRANSPORTS_ENV, 'UDPv4')
    monkeypatch.setenv(RANGE_ENV, 'LOCALHOST')
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == str(profiles_file(udp_only=True))
    assert profiles_file(udp_only=True).is_file()
    monkeypatch.setenv(RANGE_ENV, 'SUBNET')     # rmw honours the variable there itself
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == str(profiles_file())
    monkeypatch.setenv(PROFILES_ENV, '/elsewhere/mine.xml')
    use_stack_profiles()
    assert os.environ[PROFILES_ENV] == '/elsewhere/mine.xml'
    # Fast DDS loads this one when the variable is unset: it is the user's choice too
    monkeypatch.delenv(PROFILES_ENV)
    (tmp_path / CWD_PROFILES).write_text('<profiles/>')
    use_stack_profiles()
    assert PROFILES_ENV not in os.environ


def _run_beside(peer: str, script: str, **env_vars: str) -> list[str]:
    """The words ``script`` prints while ``peer`` runs in a process beside it (killed after),
    both without a profile file chosen (the stack's profiles decide) and with ``env_vars``."""
    env = {k: v for k, v in os.environ.items() if k != PROFILES_ENV}
    env.update(env_vars)
    other = subprocess.Popen([sys.executable, '-c', peer], env=env,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        return subprocess.run([sys.executable, '-c', script], env=env, capture_output=True,
                              text=True, timeout=60, check=True).stdout.split()
    finally:
        other.kill()
        other.wait()


def test_node_process_writer_is_acknowledged_within_the_heartbeat_period() -> None:
    out = _run_beside(READER, WRITER)
    assert out[0] == 'True', out
    # 50 ms heartbeats: ~0.06 s measured; without the profile 2.1-3.0 s
    assert float(out[1]) < 1.0, out


def _without_locators(path: Path) -> bytes:
    root = ET.parse(path).getroot()
    for parent in root.iter():
        for child in list(parent):
            if child.tag.endswith('defaultUnicastLocatorList'):
                parent.remove(child)
    return ET.tostring(root)


def test_the_loopback_profile_is_the_stack_profile_with_udp_data_locators() -> None:
    assert _without_locators(profiles_file(udp_only=True)) == _without_locators(profiles_file())
    assert b'127.0.0.1' in profiles_file(udp_only=True).read_bytes()
    assert b'127.0.0.1' not in profiles_file().read_bytes()


#: a process that subscribes as a node does and prints the names of its Fast DDS threads once
#: it has received from a publisher in another process
SUBSCRIBER = """
import os, time
import rclpy
from rclpy.node import Node
from std_msgs.msg import Int32
from furuta_ros.dds_profile import use_stack_profiles
use_stack_profiles()
rclpy.init()
node = Node('transport_probe')
got = []
node.create_subscription(Int32, 'transport_probe', got.append, 10)
deadline = time.monotonic() + 30.0
while not got and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
names = [open(f'/proc/self/task/{t}/comm').read().strip() for t in os.listdir('/proc/self/task')]
print(len(got), ' '.join(sorted(n for n in names if n.startswith('dds.'))), flush=True)
"""

PUBLISHER = """
import rclpy
from rclpy.node import Node
from std_msgs.msg import Int32
from furuta_ros.dds_profile import use_stack_profiles
use_stack_profiles()
rclpy.init()
node = Node('transport_source')
pub = node.create_publisher(Int32, 'transport_probe', 10)
node.create_timer(0.01, lambda: pub.publish(Int32(data=1)))
rclpy.spin(node)
"""


@pytest.mark.parametrize(('transports', 'shared_memory'), [('UDPv4', False), ('DEFAULT', True)])
def test_a_localhost_process_that_asks_for_udp_receives_over_udp_only(
        transports: str, shared_memory: bool) -> None:
    """rmw_fastrtps adds a shared-memory transport on a LOCALHOST range whatever
    FASTDDS_BUILTIN_TRANSPORTS says; Fast DDS gives each shared-memory data port a listening
    thread dds.shm.<port> (dds.shm.wdog is the transport's watchdog, there either way)."""
    out = _run_beside(PUBLISHER, SUBSCRIBER, **{TRANSPORTS_ENV: transports,
                                                RANGE_ENV: 'LOCALHOST'})
    assert int(out[0]) > 0, out
    listening = [n for n in out[1:] if n.startswith('dds.shm.') and n[8:].isdigit()]
    assert bool(listening) is shared_memory, out
