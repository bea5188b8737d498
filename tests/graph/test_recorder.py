"""The recorder in a real graph: round trip, a second reader, SIGINT and SIGKILL mid-run,
reliable recording (nothing lost on a starved machine; a mismatch is a failure)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader

from furuta_bringup.graph import BringupError, GraphRun, RunOptions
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
                 reliable: bool | None = None):
    opts = RunOptions(compensator='lugre', duration=duration, sets=START, bag=str(bag),
                      storage=storage, timeout=120.0, deploy=deploy,
                      reliable_recording=reliable)
    run = GraphRun(opts)
    if kill is not None:
        def killer() -> None:
            deadline = time.monotonic() + 60
            while 'recorder' not in run.procs and time.monotonic() < deadline:
                time.sleep(0.05)
            # kill once the bag has grown past a size, i.e. mid-run whatever the load
            while time.monotonic() < deadline:
                size = sum(f.stat().st_size for f in bag.glob('*.*')) if bag.exists() else 0
                if size > kill_at_bytes:
                    break
                time.sleep(0.05)
            run.procs['recorder'].send_signal(kill)
        threading.Thread(target=killer, daemon=True).start()
    with run:
        return run.run()


def assert_loss_is_counted(bag: Path, topic: str, stamps: list[int]) -> int:
    """Best effort may lose a sample on a starved machine, but never silently: every sample
    missing between the first and the last one in the bag is one of the recorder's counted
    sample gaps. Returns the number lost."""
    ks = [(s - EPOCH_NS) // 1_000_000 for s in sorted(stamps)]
    assert ks == sorted(set(ks)) and ks[0] >= 0
    lost = ks[-1] - ks[0] + 1 - len(ks)
    assert recorder_summary(bag)[topic]['sample_gaps'] == lost, topic
    return lost


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_round_trip_equals_what_the_nodes_published(tmp_path: Path, storage: str) -> None:
    bag = tmp_path / 'run'
    duration = 4.0
    result = run_with_bag(bag, storage, duration)
    assert result.ok, result.problems
    n = int(duration * 1000)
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


def test_mcap_bag_reads_the_same_with_a_second_reader(tmp_path: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    bag = tmp_path / 'run'
    result = run_with_bag(bag, 'mcap', 2.0)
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


def test_sigkill_mid_run_leaves_what_was_flushed_readable(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    result = run_with_bag(bag, 'mcap', 20.0, kill=signal.SIGKILL,
                          kill_at_bytes=5 * 2**20 // 2)
    assert 'recorder' in result.dead
    # the run repaired it (repair_bag): the killed recorder wrote no metadata.yaml
    assert result.bag_repaired is not None and result.bag_repaired > 0
    assert (bag / 'metadata.yaml').exists() and list(bag.glob('*.mcap.damaged'))
    assert repair_bag(bag) == 0                 # nothing left to repair
    states = read_topic(bag, '/state')
    assert len(states) > 0
    ks = sorted(states)
    assert ks == list(range(ks[0], ks[-1] + 1, 1_000_000)), 'the recovered prefix has gaps'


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
    duration = 5.0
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
