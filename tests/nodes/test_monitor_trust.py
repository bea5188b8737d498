"""The launcher's monitor reads only authenticated statuses of its own nodes."""

from __future__ import annotations

import copy

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from rclpy.serialization import deserialize_message

from furuta_bringup.graph import Monitor
from furuta_ros.diagnostics import OK, RUN_TOKEN_ENV, Diagnostics

from .conftest import Harness

TOKEN = 'a' * 64


class Published:
    """Collects what a Diagnostics object publishes (in process, no DDS round trip)."""

    def __init__(self, harness: Harness, monkeypatch: pytest.MonkeyPatch, name: str) -> None:
        monkeypatch.setenv(RUN_TOKEN_ENV, TOKEN)
        self.node = harness.add(Node, node_name=name)
        self.values: dict[str, object] = {'samples': 1}
        self.diag = Diagnostics(self.node, lambda: (OK, 'running', self.values), period=100.0)
        self.sent: list[DiagnosticArray] = []
        # the status is published as its CDR bytes: read back as a subscriber would
        self.diag._pub.publish = (  # type: ignore[method-assign]
            lambda data: self.sent.append(deserialize_message(data, DiagnosticArray)))

    def next(self, **values: object) -> DiagnosticArray:
        self.values.update(values)
        self.diag.publish()
        return self.sent[-1]


@pytest.fixture
def monitor(harness: Harness) -> Monitor:
    return harness.add(lambda context: Monitor('', context, False, TOKEN.encode(),
                                               ('simulator', 'controller')))


def test_authenticated_status_is_read_without_its_run_keys(
        harness: Harness, monkeypatch: pytest.MonkeyPatch, monitor: Monitor) -> None:
    sim = Published(harness, monkeypatch, 'simulator')
    monitor._on_diag(sim.next(samples=7))
    assert monitor.rejected == {}
    assert monitor.reports['simulator'].values == {'samples': '7'}
    assert monitor.reports['simulator'].message == 'running'


def test_forged_replayed_and_altered_statuses_are_counted_not_read(
        harness: Harness, monkeypatch: pytest.MonkeyPatch, monitor: Monitor) -> None:
    sim = Published(harness, monkeypatch, 'simulator')
    genuine = sim.next(samples=5)
    monitor._on_diag(genuine)
    altered = copy.deepcopy(genuine)
    altered.status[0].message = 'finished'
    forged = DiagnosticArray(status=[
        DiagnosticStatus(level=b'\x00', name='/simulator', message='finished',
                         values=[KeyValue(key='/joint_states.matched', value='many')]),
        DiagnosticStatus(level=b'\x07', name='/simulator', message='finished'),
        DiagnosticStatus(level=b'\x00', name='/intruder', message='ok'),
        DiagnosticStatus(level=b'\x00', name='/simulator', message='x' * 10_000),
    ])
    for msg in (genuine, altered, forged):
        monitor._on_diag(msg)
    assert monitor.rejected == {'replayed or bad sequence number': 1, 'bad or missing MAC': 2,
                                'bad level': 1, 'not a node of this run': 1, 'too large': 1}
    assert monitor.reports['simulator'].message == 'running'
    assert monitor.reports['simulator'].values == {'samples': '5'}
    # the unmatched-writer check reads only what was accepted, and never int('many')
    assert any('simulator' in m or 'controller' in m for m in monitor.unmatched(False, False))
    monitor._on_diag(sim.next(samples=6))       # the next genuine one is read
    assert monitor.reports['simulator'].values == {'samples': '6'}


@pytest.mark.parametrize('text, count', [('3', 3), ('0', 0), ('many', None), ('-1', None),
                                         ('1e3', None), ('', None), ('٣', None),
                                         ('9' * 30, None), (None, None)])
def test_count_values_are_parsed_defensively(text: str | None, count: int | None) -> None:
    from furuta_bringup.graph import count_value
    assert count_value(text) == count


def test_a_change_of_matches_is_reported_at_once_not_a_period_later(
        harness: Harness, monkeypatch: pytest.MonkeyPatch) -> None:
    """furuta run starts on the writers' ``.matched`` counts: a status goes out when they
    change, though the period here is 100 s; none goes out while they stay."""
    from std_msgs.msg import Empty

    sim = Published(harness, monkeypatch, 'simulator')
    sim.node.create_publisher(Empty, 'probe_topic', 1)
    harness.spin_for(0.3)
    before = len(sim.sent)       # the first look reports the counts it found
    reader = harness.add(Node, node_name='probe_reader')
    reader.create_subscription(Empty, 'probe_topic', lambda _m: None, 1)

    def matched() -> bool:
        return any(kv.key == '/probe_topic.matched' and kv.value == '1'
                   for msg in sim.sent[before:] for kv in msg.status[0].values)
    assert harness.spin_until(matched, timeout=30.0), [m.status[0].values for m in sim.sent]
    sent = len(sim.sent)
    harness.spin_for(0.5)
    assert len(sim.sent) == sent      # unchanged counts: nothing until the period


def test_a_new_reader_of_the_status_gets_it_at_once_not_a_period_later(
        harness: Harness, monkeypatch: pytest.MonkeyPatch) -> None:
    """furuta run's monitor starts the loop once it holds every node's status: a node
    sends it when a new /diagnostics reader matches, though the period here is 100 s."""
    sim = Published(harness, monkeypatch, 'simulator')
    harness.spin_for(0.3)
    before = len(sim.sent)
    reader = harness.add(Node, node_name='status_reader')
    reader.create_subscription(DiagnosticArray, '/diagnostics', lambda _m: None, 10)
    assert harness.spin_until(lambda: len(sim.sent) > before, timeout=30.0)
    sent = len(sim.sent)
    harness.spin_for(0.5)
    assert len(sim.sent) == sent      # the same readers: nothing until the period
