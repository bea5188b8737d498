"""The live view, seen by an independent client: a plain WebSocket client (websockets), not
the project's code, speaks the Foxglove protocol to the viewer node, reads the advertised
channels, subscribes and decodes what arrives (CDR with rosbags, the URDF with xml.etree).

foxglove-sdk's server speaks the subprotocol ``foxglove.sdk.v1``, which Foxglove made the
new name of ``foxglove.websocket.v1`` (same messages); the client offers both and checks
which one was chosen. Every process a test starts is stopped by it, also on failure.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest
from rosbags.typesys import Stores, get_typestore
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from furuta_bringup.graph import GraphRun, RunOptions

REPO = Path(__file__).resolve().parents[2]
URDF = REPO / 'furuta_bringup' / 'urdf' / 'furuta.urdf'
LAYOUT = REPO / 'furuta_bringup' / 'config' / 'foxglove_layout.json'
SUBPROTOCOLS = ['foxglove.websocket.v1', 'foxglove.sdk.v1']
LOOP = ['/joint_states', '/state', '/linear_control', '/friction_estimate', '/command',
        '/ground_truth']
SERVED = [*LOOP, '/diagnostics', '/robot_description', '/tf']
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
MESSAGE_DATA = 0x01        # binary opcode of a server's message (Foxglove protocol)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return int(s.getsockname()[1])


def open_client(port: int, deadline: float) -> ClientConnection:
    """Connect (retrying until ``deadline``: the viewer process may still be importing)."""
    while True:
        try:
            return connect(f'ws://127.0.0.1:{port}', subprotocols=SUBPROTOCOLS,
                           open_timeout=5, max_size=None)
        except (OSError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def advertised(ws: ClientConnection, topics: list[str], timeout: float) -> dict[str, dict]:
    """topic -> channel, from the server's advertise messages (waits for ``topics``)."""
    channels: dict[str, dict] = {}
    deadline = time.monotonic() + timeout
    while not set(topics) <= set(channels) and time.monotonic() < deadline:
        message = ws.recv(timeout=max(0.1, deadline - time.monotonic()))
        if isinstance(message, str):
            body = json.loads(message)
            if body['op'] == 'advertise':
                channels.update({c['topic']: c for c in body['channels']})
    return channels


def subscribe(ws: ClientConnection, channels: dict[str, dict], topics: list[str]
              ) -> dict[int, str]:
    """Subscribe to ``topics``; subscription id -> topic."""
    ids = {i: topic for i, topic in enumerate(topics)}
    ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
        {'id': i, 'channelId': channels[topic]['id']} for i, topic in ids.items()]}))
    return ids


def messages(ws: ClientConnection, ids: dict[int, str], seconds: float
             ) -> dict[str, list[tuple[float, bytes]]]:
    """(arrival time, payload) per topic for ``seconds``, or until the server closes."""
    out: dict[str, list[tuple[float, bytes]]] = {t: [] for t in ids.values()}
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            message = ws.recv(timeout=max(0.05, end - time.monotonic()))
        except TimeoutError:
            continue
        except ConnectionClosed:
            break
        if isinstance(message, bytes) and message[0] == MESSAGE_DATA:
            sub_id, _log_time = struct.unpack_from('<IQ', message, 1)
            out[ids[sub_id]].append((time.monotonic(), message[13:]))
    return out


def decode(payload: bytes, ros_type: str) -> Any:
    return TYPESTORE.deserialize_cdr(payload, ros_type)


def urdf_joint_names(text: str) -> list[str]:
    return [j.get('name') for j in ET.fromstring(text).iter('joint')]


def per_sample_second(arrivals: list[tuple[float, bytes]]) -> float:
    """Messages per second of sample time (header stamps) of JointState arrivals."""
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec
              for m in (decode(p, 'sensor_msgs/msg/JointState') for _, p in arrivals)]
    if len(stamps) < 2:
        return 0.0
    return (len(stamps) - 1) / max(max(stamps) - min(stamps), 1e-9)


def rate(arrivals: list[tuple[float, bytes]]) -> float:
    if len(arrivals) < 2:
        return 0.0
    return (len(arrivals) - 1) / max(arrivals[-1][0] - arrivals[0][0], 1e-9)


class Watcher(threading.Thread):
    """The independent client, beside the run: what it saw, for the test to judge."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port = port
        self.seen: dict[str, Any] = {}
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._watch()
        except BaseException as exc:  # noqa: BLE001 - reported by the test
            self.error = exc

    def _watch(self) -> None:
        with open_client(self.port, time.monotonic() + 90) as ws:
            self.seen['subprotocol'] = ws.subprotocol
            channels = advertised(ws, SERVED, 30)
            self.seen['channels'] = channels
            ids = subscribe(ws, channels, [t for t in SERVED if t in channels])
            # wait for the loop to run (discovery, then the simulator starts), then count
            first = messages(ws, {k: v for k, v in ids.items()}, 0.0)
            deadline = time.monotonic() + 90
            while not first['/joint_states'] and time.monotonic() < deadline:
                got = messages(ws, ids, 0.5)
                for topic, items in got.items():
                    first[topic] += items
            got = messages(ws, ids, 4.0)
            self.seen['messages'] = got
            self.seen['late'] = self._late_client()

    def _late_client(self) -> tuple[float, bytes | None]:
        """A second client, connected while the loop runs, asks for robot_description."""
        started = time.monotonic()
        with open_client(self.port, started + 10) as late:
            channels = advertised(late, ['/robot_description'], 10)
            ids = subscribe(late, channels, ['/robot_description'])
            end = started + 5.0
            while time.monotonic() < end:
                got = messages(late, ids, 0.2)['/robot_description']
                if got:
                    return time.monotonic() - started, got[0][1]
        return time.monotonic() - started, None


@pytest.mark.graph
def test_furuta_run_foxglove_serves_the_loop_to_an_independent_client() -> None:
    port = free_port()
    watcher = Watcher(port)
    watcher.start()
    def end_once_seen(_sim_time: float) -> None:
        # the client has seen what it needs (~10 s of wall time): end the run as Ctrl-C
        # does, instead of waiting out a duration long enough for the slowest machine
        if not watcher.is_alive():
            raise KeyboardInterrupt
    opts = RunOptions(compensator='lugre', mode='lockstep', deploy='composed', duration=600.0,
                      foxglove=True, foxglove_port=port, timeout=240.0,
                      sets={'simulator': {'lockstep_timeout': 10.0}}, progress=end_once_seen)
    with GraphRun(opts) as graph:
        result = graph.run()
    watcher.join(timeout=30)
    assert watcher.error is None, repr(watcher.error)
    assert result.problems == ['interrupted (SIGINT)'] and not result.dead, result.problems
    seen = watcher.seen

    assert seen['subprotocol'] == 'foxglove.sdk.v1'
    channels = seen['channels']
    assert set(SERVED) <= set(channels), sorted(channels)
    for topic in LOOP:
        assert channels[topic]['schemaName'] == 'sensor_msgs/msg/JointState'
        assert channels[topic]['encoding'] == 'cdr'
        assert channels[topic]['schemaEncoding'] == 'ros2msg'
    assert channels['/tf']['schemaName'] == 'foxglove.FrameTransforms'

    got = seen['messages']
    rates = {topic: rate(items) for topic, items in got.items()}
    print('\nviewer, lockstep composed: messages/s seen by the client over ~4 s: '
          + ', '.join(f'{t} {r:.0f}' for t, r in rates.items()))
    # lockstep: the graph's speed sets the wall-clock rate (1.8x real time, 178/s, on a
    # quiet moment here; 0.1x, 11/s, with both cores loaded), so the rate asserted is per
    # second of *sample* time: 100 Hz when every 10 ms interval arrives, and the viewer
    # (best effort, nice 10) must not lose more than half of them
    for topic in ('/joint_states', '/state'):
        sample_rate = per_sample_second(got[topic])
        print(f'{topic}: {sample_rate:.0f} messages per second of sample time')
        assert len(got[topic]) >= 10 and sample_rate >= 50.0, (topic, sample_rate, rates)
    assert len(got['/tf']) >= 0.9 * len(got['/joint_states'])
    for topic in ('/linear_control', '/friction_estimate', '/command', '/ground_truth'):
        assert got[topic], topic
    assert got['/diagnostics']

    samples = [decode(p, 'sensor_msgs/msg/JointState') for _, p in got['/joint_states']]
    assert all(list(s.name) == ['arm', 'pendulum'] for s in samples)
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in samples]
    steps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    assert all(step > 0 for step in steps), 'stamps do not increase'
    # one sample per 10 ms of sample time (100 Hz): the first of each interval the viewer
    # received (best effort: when it misses sample 10 j, it forwards 10 j + 1)
    assert len({stamp // 10_000_000 for stamp in stamps}) == len(stamps)
    on_grid = sum(step == 10_000_000 for step in steps) / len(steps)
    print(f'joint_states steps of exactly 10 ms: {100 * on_grid:.0f} %')
    assert all(abs(s.position[1]) < 0.7 and math.isfinite(s.position[0]) for s in samples)
    states = {decode(p, 'sensor_msgs/msg/JointState').header.frame_id
              for _, p in got['/linear_control']}
    assert states <= {'waiting', 'balancing'} and 'balancing' in states, states
    assert all(b'pendulum_link' in p and b'arm_link' in p for _, p in got['/tf'])
    diag = decode(got['/diagnostics'][0][1], 'diagnostic_msgs/msg/DiagnosticArray')
    assert diag.status

    waited, description = seen['late']
    assert description is not None, f'no robot_description for a late client in {waited:.1f} s'
    urdf = decode(description, 'std_msgs/msg/String').data
    assert urdf_joint_names(urdf) == list(samples[0].name)
    assert urdf == URDF.read_text()
    print(f'late client: robot_description after {waited:.2f} s')


@pytest.mark.graph
def test_hand_started_viewer_serves_and_refuses_a_busy_port() -> None:
    port = free_port()
    cmd = [sys.executable, '-m', 'furuta_bringup.viewer_node', '--ros-args', '-p',
           f'port:={port}']
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    second = None
    try:
        with open_client(port, time.monotonic() + 60) as ws:
            channels = advertised(ws, SERVED, 20)
            assert set(SERVED) <= set(channels), sorted(channels)
            # no graph is running: robot_description still comes (on subscribe, 1 Hz)
            ids = subscribe(ws, channels, ['/robot_description'])
            got = messages(ws, ids, 2.5)['/robot_description']
            assert got
            urdf = decode(got[0][1], 'std_msgs/msg/String').data
            assert urdf_joint_names(urdf) == ['arm', 'pendulum']
        # a client that offers only the old subprotocol name is refused by foxglove-sdk
        with pytest.raises(InvalidStatus):
            connect(f'ws://127.0.0.1:{port}', subprotocols=['foxglove.websocket.v1'],
                    open_timeout=5).close()
        second = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert second.returncode == 2, second.stderr
        assert 'cannot serve Foxglove' in second.stderr and 'Traceback' not in second.stderr
        first.send_signal(signal.SIGINT)
        assert first.wait(timeout=20) == 0
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()


def test_urdf_joints_are_the_joint_states_names_and_match_the_model() -> None:
    robot = ET.parse(URDF).getroot()
    joints = {j.get('name'): j for j in robot.iter('joint')}
    assert list(joints) == ['arm', 'pendulum']
    assert joints['arm'].find('axis').get('xyz') == '0 0 1'
    assert joints['arm'].get('type') == 'revolute'
    links = {link.get('name'): link for link in robot.iter('link')}
    for joint in joints.values():
        assert joint.find('parent').get('link') in links
        assert joint.find('child').get('link') in links

    def inertial(name: str) -> tuple[float, dict[str, float], list[float]]:
        element = links[name].find('inertial')
        inertia = element.find('inertia')
        return (float(element.find('mass').get('value')),
                {k: float(inertia.get(k)) for k in ('ixx', 'iyy', 'izz')},
                [float(v) for v in element.find('origin').get('xyz').split()])

    # the lumped constants of furuta_core.model from the masses and lengths
    m_arm, i_arm, c_arm = inertial('arm_link')
    m_p, i_p, c_p = inertial('pendulum_link')
    r = float(joints['pendulum'].find('origin').get('xyz').split()[0])
    l_p = c_p[2]
    j0 = i_arm['izz'] + m_arm * c_arm[0] ** 2 + m_p * r ** 2 + i_p['izz']
    j1 = i_p['ixx'] + m_p * l_p ** 2
    c = m_p * l_p * r
    g = m_p * 9.81 * l_p
    d = j0 * j1 - c * c
    assert -c * g / d == pytest.approx(-11.0, rel=2e-3)           # a23
    assert j0 * g / d == pytest.approx(33.0, rel=2e-3)            # a43
    assert -c / j1 == pytest.approx(-29.0 / 45.0, rel=2e-3)       # b41 / b21

    # theta > 0 tilts the pendulum towards +phi (the model's c cos(theta) > 0), i.e. +y of
    # the arm frame: the pendulum joint turns about -x
    from furuta_core.viewer import joint_transform, urdf_joints
    pendulum = {j.name: j for j in urdf_joints(URDF.read_text())}['pendulum']
    _, (qx, _qy, _qz, qw) = joint_transform(pendulum, 0.1)
    # rotation about x by angle a maps z to (0, -sin a, cos a); here a = 2 atan2(qx, qw)
    assert -math.sin(2 * math.atan2(qx, qw)) == pytest.approx(math.sin(0.1))


def test_layout_panels_exist_and_read_served_topics() -> None:
    layout = json.loads(LAYOUT.read_text())
    configs = layout['configById']

    def leaves(node: Any) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node['first']) + leaves(node['second'])

    panels = leaves(layout['layout'])
    assert sorted(panels) == sorted(configs)
    kinds = {p.split('!')[0] for p in panels}
    assert {'3D', 'Plot', 'StateTransitions', 'DiagnosticSummary'} <= kinds
    paths = [s['value'] for cfg in configs.values() for s in cfg.get('paths', [])]
    for value in ('/joint_states.position[0]', '/joint_states.position[1]',
                  '/command.effort[0]', '/friction_estimate.effort[0]',
                  '/linear_control.header.frame_id'):
        assert value in paths
    for value in paths:
        assert value.split('.')[0] in SERVED, value
    urdf_layer = configs['3D!furuta']['layers']['furuta-urdf']
    assert urdf_layer['layerId'] == 'foxglove.Urdf'
    assert urdf_layer['topic'] == '/robot_description'
    assert configs['3D!furuta']['followTf'] == 'base_link'


def test_run_options_reach_the_viewer_and_a_bad_port_is_refused(
        capsys: pytest.CaptureFixture[str]) -> None:
    from furuta_bringup.cli import main
    from furuta_bringup.graph import parse_sets, run_overrides

    opts = RunOptions(foxglove=True, foxglove_port=9100, foxglove_host='0.0.0.0',
                      sets=parse_sets(['viewer.rate=50.0']))
    assert run_overrides(opts)['viewer'] == {'port': 9100, 'host': '0.0.0.0', 'rate': 50.0}
    assert 'viewer' not in run_overrides(RunOptions())
    assert main(['run', '--foxglove', '--foxglove-port', '70000']) == 2
    assert '--foxglove-port 70000' in capsys.readouterr().err


def _settings_keys(cls: type) -> set[str]:
    """The JSON keys of a foxglove.layouts settings dataclass (camelCase of its fields)."""
    def camel(name: str) -> str:
        first, *rest = name.split('_')
        return first + ''.join(part[:1].upper() + part[1:] for part in rest)
    return {camel(f.name) for f in dataclasses.fields(cls)}


def test_layout_uses_only_settings_foxglove_defines() -> None:
    """Every key of the layout's panels is one foxglove-sdk's layout model knows (the
    exported format adds only the panel title, foxglovePanelTitle)."""
    import foxglove.layouts as fl

    configs = json.loads(LAYOUT.read_text())['configById']
    panel_settings = {'3D': fl.ThreeDeeConfig, 'Plot': fl.PlotConfig,
                      'StateTransitions': fl.StateTransitionsConfig,
                      'DiagnosticSummary': fl.DiagnosticsSummaryConfig}
    series = {'Plot': fl.PlotSeries, 'StateTransitions': fl.StateTransitionsSeries}
    unknown = []
    for panel, config in configs.items():
        kind = panel.split('!')[0]
        unknown += [f'{panel}.{k}' for k in
                    set(config) - _settings_keys(panel_settings[kind]) - {'foxglovePanelTitle'}]
        for path in config.get('paths', []):
            unknown += [f'{panel}.paths.{k}' for k in set(path) - _settings_keys(series[kind])]
    scene = configs['3D!furuta']
    nested = {'cameraState': fl.ThreeDeeCameraState, 'publish': fl.ThreeDeePublishSettings,
              'scene': fl.BaseRendererSceneSettings}
    for key, cls in nested.items():
        unknown += [f'3D.{key}.{k}' for k in set(scene[key]) - _settings_keys(cls)]
    layers = {'furuta-urdf': fl.BaseRendererUrdfLayerSettings,
              'grid': fl.BaseRendererGridLayerSettings}
    for name, cls in layers.items():
        unknown += [f'3D.layers.{name}.{k}' for k in set(scene['layers'][name])
                    - _settings_keys(cls)]
    assert not unknown, unknown
