"""The recorder's check of /diagnostics statuses under the run token, and how a bag's
statuses are marked from its verdicts (furuta analyze believes only those that passed)."""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from furuta_bringup.bagio import DiagStatus, _mark_authentic
from furuta_ros.diagnostics import (
    MAC_TAG_LENGTH,
    STATUS_MAC_KEY,
    STATUS_SEQ_KEY,
    StatusCheck,
    status_mac,
)

TOKEN = b'k' * 32


def status(name: str, message: str, seq: int, token: bytes = TOKEN) -> DiagnosticStatus:
    pairs = [('samples', '10'), (STATUS_SEQ_KEY, str(seq))]
    pairs.append((STATUS_MAC_KEY, status_mac(token, name, 0, message, pairs)))
    return DiagnosticStatus(level=bytes([0]), name=name, message=message,
                            values=[KeyValue(key=k, value=v) for k, v in pairs])


def as_bag(st: DiagnosticStatus) -> DiagStatus:
    return DiagStatus(0, 0, st.name, st.level[0], st.message,
                      {kv.key: kv.value for kv in st.values})


def test_genuine_statuses_pass_forged_and_replayed_ones_are_counted() -> None:
    check = StatusCheck(TOKEN)
    genuine = [status('/simulator', 'running', 1), status('/simulator', 'running', 2)]
    forged = status('/simulator', 'finished', 3, token=b'x' * 32)
    altered = status('/controller', 'balancing', 1)
    altered.message = 'fault'
    assert [check.check(s) for s in genuine] == [None, None]
    assert check.check(forged) == 'bad or missing MAC'
    assert check.check(altered) == 'bad or missing MAC'
    assert check.check(genuine[0]) == 'replayed or bad sequence number'
    summary = check.summary()
    assert summary['authentic'] == 2
    assert summary['refused'] == {'bad or missing MAC': 2, 'replayed or bad sequence number': 1}
    assert summary['refused_names'] == {'/simulator': 2, '/controller': 1}
    assert all(len(t) == MAC_TAG_LENGTH for t in summary['authentic_tags'])


def test_without_a_token_nothing_is_authentic() -> None:
    check = StatusCheck(b'')
    assert check.check(status('/simulator', 'running', 1)) == 'no run token to check it with'
    assert check.summary()['checked'] is False


def test_a_bags_statuses_are_marked_from_the_verdicts() -> None:
    check = StatusCheck(TOKEN)
    one, two = status('/simulator', 'running', 1), status('/simulator', 'running', 2)
    forged = status('/controller', 'fault', 5, token=b'x' * 32)
    for st in (one, two, forged):
        check.check(st)
    # as recorded: the genuine ones, the forged one, and a copy of the first replayed
    bag = [as_bag(s) for s in (one, forged, two, one)]
    _mark_authentic(bag, check.summary())
    assert [s.authentic for s in bag] == [True, False, True, False]
    unchecked = [as_bag(one)]
    _mark_authentic(unchecked, None)
    assert unchecked[0].authentic is None
