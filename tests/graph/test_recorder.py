"""The recorder in a real graph: round trip, a second reader, SIGINT and SIGKILL mid-run,
reliable recording (nothing lost on a starved machine; a mismatch is a failure)."""

from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from furuta_bringup.graph import BringupError, GraphRun, RunOptions, RunResult
from furuta_bringup.recorder_node import NODE_PARAMETERS_KEY as NODE_PARAMETERS
from furuta_bringup.recorder_node import SUMMARY_KEY as RECORDER_SUMMARY
from furuta_bringup.recorder_node import repair_bag
from furuta_core.closed_loop import ClosedLoop, resolve_all
from furuta_core.contract import LOOP_TOPICS
from furuta_core.rig import EPOCH_NS

pytestmark = pytest.mark.graph

START = {'simulator': {'initial_state': [0.0, 0.0, 0.02, 0.0], 'lockstep_timeout': 10.0}}


def read_topic(bag: Path, topic: str) -> dict[int, object]:
    """header stamp (ns) -> deserialized message, for one topic of a bag."""
    out: dict[int, object] = {}
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            out[msg.header.sec * 10**9 + msg.header.nanosec
                if hasattr(msg.header, 'sec') else
                msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg
    return out


def run_with_bag(bag: Path, storage: str, duration: float, kill: signal.Signals | None = None,
                 kill_at_bytes: int = 0, deploy: str = 'processes',
                 reliable: bool | None = None,
                 kill_when: Callable[[Path], bool] | None = None) -> RunResult:
    """One graph run recording to ``bag``; with ``kill``, the recorder gets that signal
    mid-run: once the bag has grown past ``kill_at_bytes``, or once ``kill_when(bag)``
    holds (polled; the test fails if neither happens within 90 s)."""
    opts = RunOptions(compensator='lugre', duration=duration, sets=START, bag=str(bag),
                      storage=storage, timeout=120.0, deploy=deploy,
                      reliable_recording=reliable)
    run = GraphRun(opts)
    killed: list[bool] = []
    if kill is not None:
        def ready() -> bool:
            if kill_when is not None:
                return bag.exists() and kill_when(bag)
            size = sum(f.stat().st_size for f in bag.glob('*.*')) if bag.exists() else 0
            return size > kill_at_bytes

        def killer() -> None:
            deadline = time.monotonic() + 90
            while 'recorder' not in run.procs and time.monotonic() < deadline:
                time.sleep(0.05)
            # mid-run whatever the load: on what the bag holds, not after a time
            while time.monotonic() < deadline:
                if ready():
                    run.procs['recorder'].send_signal(kill)
                    killed.append(True)
                    return
                time.sleep(0.2)
        threading.Thread(target=killer, daemon=True).start()
    with run:
        result = run.run()
    assert kill is None or killed, 'the recorder was never signalled: its condition never held'
    return result


def assert_loss_is_counted(bag: Path, topic: str, stamps: list[int]) -> int:
    """Best effort may lose a sample on a starved machine, but never silently: every sample
    missing between the first and the last one in the bag is one of the recorder's counted
    sample gaps. Returns the number lost."""
    ks = [(s - EPOCH_NS) // 1_000_000 for s in sorted(stamps)]
    assert ks == sorted(set(ks)) and ks[0] >= 0
    lost = ks[-1] - ks[0] + 1 - len(ks)
    assert recorder_summary(bag)[topic]['sample_gaps'] == lost, topic
    return lost


#: the round-trip runs' length (s of sample time)
ROUND_TRIP_S = 4.0


@pytest.fixture(scope='module')
def recorded(tmp_path_factory: pytest.TempPathFactory
             ) -> Callable[[str], tuple[Path, RunResult]]:
    """recorded(storage): the bag and result of one round-trip run per storage, shared by
    the tests of this module that only read it (one graph run less)."""
    runs: dict[str, tuple[Path, RunResult]] = {}

    def get(storage: str) -> tuple[Path, RunResult]:
        if storage not in runs:
            bag = tmp_path_factory.mktemp(storage) / 'run'
            runs[storage] = (bag, run_with_bag(bag, storage, ROUND_TRIP_S))
        return runs[storage]
    return get


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_equals_what_the_nodes_published(
        recorded: Callable[[str], tuple[Path, RunResult]], storage: str) -> None:
    bag, result = recorded(storage)
    duration = ROUND_TRIP_S
    assert result.ok, result.problems
    n = int(duration * 1000)
    # the lugre run of tests/graph/test_graph.py's equality test (not run there twice):
    # every sample answered, balancing from start to end
    sim = result.reports['simulator'].values
    assert int(sim['samples']) == n and int(sim['misses']) == 0, sim
    supervisor = [s for _, s in sorted(result.supervisor_states)]
    assert 'balancing' in supervisor and supervisor[-1] == 'balancing', supervisor
    assert 'fault' not in supervisor
    states = read_topic(bag, '/state')
    commands = read_topic(bag, '/command')
    lost = {t: assert_loss_is_counted(bag, t, list(read_topic(bag, t)))
            for t in ('/state', '/command')}
    print(f'\nbest effort lost (and counted) {lost} of {n} samples')
    reference = ClosedLoop(resolve_all({**START, 'friction_compensator': {'method': 'lugre'}}))
    traj = reference.run(duration)
    ks = sorted(states)
    idx = [(s - EPOCH_NS) // 1_000_000 for s in ks]
    assert idx[-1] < n and len(idx) >= 0.9 * n
    got = np.array([[states[s].position[0], states[s].velocity[0], states[s].position[1],
                     states[s].velocity[1]] for s in ks])
    # every sample the bag holds is the one the nodes computed
    np.testing.assert_array_equal(got, traj.x[idx])
    kc = sorted(commands)
    np.testing.assert_array_equal([commands[s].effort[0] for s in kc],
                                  traj.u[[(s - EPOCH_NS) // 1_000_000 for s in kc]])
    with AnyReader([bag]) as reader:
        topics = {c.topic for c in reader.connections}
        assert {'/joint_states', '/ground_truth', '/linear_control', '/friction_estimate',
                '/diagnostics', '/clock', '/furuta/run_info'} <= topics
        assert 'furuta.run_info' in (reader.custom_data if hasattr(reader, 'custom_data')
                                     else {'furuta.run_info': ''})


def test_mcap_bag_reads_the_same_with_a_second_reader(
        recorded: Callable[[str], tuple[Path, RunResult]]) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag, result = recorded('mcap')
    assert result.ok, result.problems
    ours = read_topic(bag, '/state')
    theirs = {}
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, _channel, _message, msg in reader.iter_decoded_messages(topics=['/state']):
            theirs[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = msg
    assert sorted(theirs) == sorted(ours)
    for stamp, msg in ours.items():
        assert list(theirs[stamp].position) == list(msg.position)
        assert list(theirs[stamp].velocity) == list(msg.velocity)


def test_sigint_mid_run_leaves_a_complete_bag(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = run_with_bag(bag, 'mcap', 20.0, kill=signal.SIGINT, kill_at_bytes=2**20)
    assert 'recorder' in result.dead
    assert (bag / 'metadata.yaml').exists()
    states = read_topic(bag, '/state')
    assert len(states) > 0
    # everything received up to the signal was flushed, and what best effort lost is
    # counted in the summary the recorder wrote on its way out
    assert_loss_is_counted(bag, '/state', list(states))


def mcap_records(path: Path) -> Iterator[tuple[str, bytes]]:
    """(topic, CDR bytes) of every message in an MCAP file in the order it was written, up
    to the first incomplete record (a file still being written, or cut by a kill)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    stream = BytesIO(path.read_bytes())
    try:
        for record in StreamReader(stream).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message) and record.channel_id in channels:
                yield channels[record.channel_id], record.data
    except (McapError, EOFError, ValueError, struct.error):
        return


def header_stamp_ns(data: bytes) -> int:
    """The header stamp (ns) of a serialized stamped message (after the 4-byte CDR head)."""
    sec, nanosec = struct.unpack_from('<iI', data, 4)
    return int(sec) * 10**9 + int(nanosec)


def recorder_reports(path: Path) -> list[tuple[int, dict[str, str]]]:
    """The recorder's own statuses among the /diagnostics an MCAP file holds, each with the
    number of /state messages written before it."""
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    out: list[tuple[int, dict[str, str]]] = []
    states = 0
    for topic, data in mcap_records(path):
        if topic == '/state':
            states += 1
        elif topic == '/diagnostics':
            msg = typestore.deserialize_cdr(data, 'diagnostic_msgs/msg/DiagnosticArray')
            out += [(states, {kv.key: kv.value for kv in s.values})
                    for s in msg.status if s.name.rsplit('/', 1)[-1] == 'recorder']
    return out


#: the kill waits until a flushed recorder status covers at least this many /state samples
COVERED = 3000


def covered_by_a_flushed_status(bag: Path) -> bool:
    files = list(bag.glob('*.mcap'))
    return bool(files) and any(int(values.get('/state.count', 0)) >= COVERED
                               for _n, values in recorder_reports(files[0]))


def test_sigkill_mid_run_leaves_what_was_flushed_readable(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = run_with_bag(bag, 'mcap', 20.0, kill=signal.SIGKILL,
                          kill_when=covered_by_a_flushed_status)
    assert 'recorder' in result.dead
    # the run repaired it (repair_bag): the killed recorder wrote no metadata.yaml
    assert result.bag_repaired is not None and result.bag_repaired > 0
    assert (bag / 'metadata.yaml').exists() and list(bag.glob('*.mcap.damaged'))
    assert repair_bag(bag) == 0                 # nothing left to repair
    states = read_topic(bag, '/state')
    assert len(states) > 0
    # SIGKILL leaves no summary: what best effort lost is judged against the last status
    # the recorder flushed. Its counts were taken after it had written its first
    # `count` /state messages (tally and write are one callback) and before the status
    # itself came back to it, so those messages are the first `count` in the bag, and
    # the samples missing among them are exactly its `/state.gaps`. What the kill cut
    # after that status was never counted by anyone and is not asserted.
    path = next(bag.glob('*.mcap'))
    reports = recorder_reports(path)
    assert reports, 'the recovered bag holds no status of the recorder'
    written_before, last = reports[-1]
    counted, gaps = int(last['/state.count']), int(last['/state.gaps'])
    assert counted >= COVERED and written_before >= counted
    first = [header_stamp_ns(data) for topic, data in mcap_records(path)
             if topic == '/state'][:counted]
    assert len(first) == counted
    assert first == sorted(first), 'the recorder wrote /state out of order'
    ks = [(s - EPOCH_NS) // 1_000_000 for s in first]
    missing = ks[-1] - ks[0] + 1 - len(set(ks))
    assert missing == gaps, f'{missing} samples missing, the recorder counted {gaps}'
    tail = sorted(states)[counted - 1:]
    uncounted = (tail[-1] - tail[0]) // 1_000_000 + 1 - len(tail)
    print(f'\nSIGKILL after {len(states)} /state samples; best effort lost {gaps} of the '
          f'first {counted} (counted), {uncounted} after the last status (not counted)')


@pytest.fixture
def busy_cores() -> Iterator[None]:
    """Two CPU-bound processes (one per core of the CI machine) while the test runs:
    the starved recorder that made best-effort bags lose samples. Killed by pid, also
    when the test fails."""
    procs = [subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                              start_new_session=True) for _ in range(2)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def recorder_summary(bag: Path) -> dict[str, dict[str, int]]:
    """The recorder's own tally (messages, sample gaps per topic) from metadata.yaml."""
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    return json.loads(meta['rosbag2_bagfile_information']['custom_data'][RECORDER_SUMMARY])


# No rerun: with reliable_recording a lost sample is a bug, not bad luck on a busy machine.
@pytest.mark.parametrize('deploy', ['processes', 'composed'])
def test_reliable_recording_loses_nothing_in_lockstep_under_load(
        tmp_path: Path, deploy: str, busy_cores: None) -> None:
    bag = tmp_path / 'run'
    duration = 3.0
    result = run_with_bag(bag, 'mcap', duration, deploy=deploy, reliable=True)
    assert result.ok, result.problems
    assert result.reports['recorder'].values.get('reliable') == 'True'
    n = int(duration * 1000)
    summary = recorder_summary(bag)
    for topic in LOOP_TOPICS:
        # more than n messages is fine: a lockstep retransmit sends a sample again
        assert summary[f'/{topic}']['sample_gaps'] == 0, topic
        assert summary[f'/{topic}']['messages'] >= n, topic
        stamps = read_topic(bag, f'/{topic}')
        assert [(s - EPOCH_NS) // 1_000_000 for s in sorted(stamps)] == list(range(n)), topic
    # every node's parameters, also those that have one without a value (asked one by one)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    reported = json.loads(meta['rosbag2_bagfile_information']['custom_data'][NODE_PARAMETERS])
    assert reported['unanswered'] == []


def test_reliable_recorder_against_best_effort_publishers_fails_the_run(tmp_path: Path) -> None:
    # a RELIABLE reader never matches a best-effort writer: the recorder must say so, not
    # write a bag without the loop topics
    only_recorder = tmp_path / 'recorder_only.yaml'
    only_recorder.write_text('recorder:\n  ros__parameters:\n    reliable_recording: true\n')
    opts = RunOptions(duration=1.0, sets=START, bag=str(tmp_path / 'run'),
                      params=[str(only_recorder)], timeout=60.0)
    with GraphRun(opts) as run, pytest.raises(BringupError) as failed:
        run.run()
    # before the loop starts: the writers can never match that recorder
    assert 'recorder' in str(failed.value) and 'incompatible' in str(failed.value)
    assert 'reliable_recording' in str(failed.value)
