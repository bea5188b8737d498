"""/diagnostics at about 1 Hz and on a change of matches, each status signed with the run's
token.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from furuta_core.realtime import RealtimeReport
from furuta_ros.cdr import encode_diagnostic_array
from furuta_ros.tap import LoopTap

#: The per-run secret ``furuta run`` gives the nodes it starts, in their environment (not a
#: parameter: any process on the domain can read parameters through the parameter services).
RUN_TOKEN_ENV = 'FURUTA_RUN_TOKEN'


#: DiagnosticStatus keys of the run's authentication: a per-node sequence number and
#: the HMAC-SHA256 (keyed by the run token) of the status's name, level, message and values
STATUS_SEQ_KEY = 'run.seq'


STATUS_MAC_KEY = 'run.mac'


def status_mac(token: bytes, name: str, level: int, message: str,
               values: Sequence[tuple[str, str]]) -> str:
    """The hex HMAC-SHA256 of one status (every field but the MAC itself) under ``token``."""
    body = json.dumps([name, level, message, [[k, v] for k, v in values if k != STATUS_MAC_KEY]],
                      separators=(',', ':'))
    return hmac.new(token, body.encode(), hashlib.sha256).hexdigest()


#: What a recording keeps of each status that passed the run's check: the MAC's first 16
#: hex digits (64 bits), enough to tell it from any other status of the bag.
MAC_TAG_LENGTH = 16


class StatusCheck:
    """Checks statuses under a run's token as ``furuta run``'s monitor does: a MAC that
    matches, and a sequence number above the last one of that status's name.

    For a recorder, which has the token but cannot keep it in the bag: ``authentic`` holds
    the MAC tags (MAC_TAG_LENGTH hex digits) of the statuses that passed, ``refused`` the
    count of the others by reason and ``refused_names`` by status name (at most
    MAX_NAMES names); :meth:`summary` is what goes into the bag.
    """

    MAX_NAMES = 100

    def __init__(self, token: bytes) -> None:
        self.token = token
        self.authentic: list[str] = []
        self.refused: dict[str, int] = {}
        self.refused_names: dict[str, int] = {}
        self._last_seq: dict[str, int] = {}

    def check(self, status: DiagnosticStatus) -> str | None:
        """None if ``status`` is authentic (its tag kept), else the reason (counted)."""
        reason = self._reason(status)
        if reason is None:
            return None
        self.refused[reason] = self.refused.get(reason, 0) + 1
        name = status.name[:200]
        if name in self.refused_names or len(self.refused_names) < self.MAX_NAMES:
            self.refused_names[name] = self.refused_names.get(name, 0) + 1
        return reason

    def _reason(self, status: DiagnosticStatus) -> str | None:
        if not self.token:
            return 'no run token to check it with'
        if len(status.level) != 1:
            return 'bad level'
        pairs = [(kv.key, kv.value) for kv in status.values]
        values = dict(pairs)
        given = values.get(STATUS_MAC_KEY, '')
        expected = status_mac(self.token, status.name, status.level[0], status.message, pairs)
        if not hmac.compare_digest(given, expected):
            return 'bad or missing MAC'
        seq_text = values.get(STATUS_SEQ_KEY, '')
        seq = int(seq_text) if seq_text.isdigit() and len(seq_text) <= 20 else -1
        if seq <= self._last_seq.get(status.name, 0):
            return 'replayed or bad sequence number'
        self._last_seq[status.name] = seq
        self.authentic.append(expected[:MAC_TAG_LENGTH])
        return None

    def summary(self) -> dict[str, Any]:
        """The JSON-able verdicts of a recording (``checked`` False without a token)."""
        return {'checked': bool(self.token), 'authentic': len(self.authentic),
                'authentic_tags': self.authentic, 'refused': dict(self.refused),
                'refused_names': dict(self.refused_names)}


class Diagnostics:
    """Publishes one DiagnosticStatus on /diagnostics at about 1 Hz (steady clock), and
    at once when a publisher's matched subscriptions change or a new reader of the status
    matches (checked every MATCH_POLL_S): ``furuta run`` starts the loop once it has every
    node's status, which would otherwise come up to a period after it matched.

    Under ``furuta run`` (RUN_TOKEN_ENV set) each status carries a sequence number and the
    MAC of its content, so the launcher can tell its own nodes from anyone else on the
    domain: a copied status cannot be altered or replayed, and the token is never sent.
    """

    #: s between looks at the matched counts: a run starts on them (``furuta run`` waits
    #: until every writer has matched every reader), so a change is reported within this
    #: time, not a whole period later. A look costs a few us; the report itself (its MAC,
    #: the message) stays at the period, off the loop's thread most of the time.
    MATCH_POLL_S = 0.05

    def __init__(self, node: Node, report: Callable[[], tuple[int, str, Mapping[str, Any]]],
                 period: float = 1.0, realtime: RealtimeReport | None = None,
                 reader_matches: Callable[[], Mapping[str, int]] | None = None,
                 tap: LoopTap | None = None) -> None:
        """``reader_matches``: more match counts watched and reported like the
        publishers' (the recorder's readers: ``<topic>`` + MATCHED_PUBLISHERS). ``tap``:
        the node's loop tap, whose dropped messages are reported (``tap_dropped``)."""
        self._node = node
        self._tap = tap
        self._report = report
        self._reader_matches = reader_matches
        # the process's realtime.* outcome, reported with every status
        self._static = realtime.diagnostics() if realtime is not None else {}
        self._pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._name = node.get_fully_qualified_name()
        self._token = os.environ.get(RUN_TOKEN_ENV, '').encode()
        self._seq = 0
        self._reported_matches: dict[str, int] = {}
        self._status_readers = 0
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._timer = node.create_timer(period, self.publish, clock=steady)
        self._match_timer = node.create_timer(min(self.MATCH_POLL_S, period),
                                              self._publish_if_matches_changed, clock=steady)

    def _matches(self) -> dict[str, int]:
        """``<topic>.matched``: the subscriptions each of the node's publishers has matched,
        and the ``reader_matches``."""
        matches = {f'{pub.topic_name}.matched': pub.get_subscription_count()
                   for pub in self._node.publishers if pub.topic_name not in _UNREPORTED}
        if self._reader_matches is not None:
            matches.update(self._reader_matches())
        return matches

    def _publish_if_matches_changed(self) -> None:
        readers = self._pub.get_subscription_count()
        new_reader, self._status_readers = readers > self._status_readers, readers
        if new_reader or self._matches() != self._reported_matches:
            self.publish()
            self._timer.reset()

    def publish(self) -> None:
        """Publish the current report now, with ``<topic>.matched`` per publisher."""
        level, message, values = self._report()
        # the subscriptions each writer has matched (not the graph's view): a run starts
        # only once every writer has matched every reader, or a reliable recorder misses
        # the first samples of a writer that had not matched it yet
        matched = self._reported_matches = self._matches()
        tap = self._tap
        tapped = {} if tap is None else {'tap_connected': tap.connected,
                                          'tap_dropped': tap.dropped}
        pairs = [(k, _fmt(v)) for k, v in {**values, **self._static, **tapped,
                                           **matched}.items()]
        if self._token:
            self._seq += 1
            pairs.append((STATUS_SEQ_KEY, str(self._seq)))
            pairs.append((STATUS_MAC_KEY,
                          status_mac(self._token, self._name, level, message, pairs)))
        sec, nanosec = divmod(self._node.get_clock().now().nanoseconds, 1_000_000_000)
        # its CDR bytes: building the message and rclpy's conversion of it took 0.2-0.9 ms,
        # on the loop's thread once a second per node, composed
        self._pub.publish(encode_diagnostic_array(
            sec, nanosec, '', [(level, self._name, message, self._name, pairs)]))


#: key suffix of a reader's matched publishers (the recorder's per loop topic): a writer's
#: ``.matched`` is its own view, and a reader may match a writer later than the writer it
#: (Fast DDS: a volatile reader then never gets what the writer sent before)
MATCHED_PUBLISHERS = '.matched_publishers'

#: publishers every node has, left out of the ``.matched`` counts
_UNREPORTED = frozenset(('/rosout', '/parameter_events', '/diagnostics'))


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


OK = 0


WARN = 1


ERROR = 2
