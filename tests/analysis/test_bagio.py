"""Reading bags: both storages, namespaces, run_info or none, drops, bad input; and a
second, independent reader (the mcap package's ROS 2 decoder) agrees with rosbags."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from furuta_bringup.bagio import BagError, load_run
from furuta_core.errors import FurutaError

from .conftest import BALANCE_FROM, N, synthetic_trajectory


def test_mcap_and_sqlite3_read_the_same_run(make_bag: Callable[..., Path]) -> None:
    traj = synthetic_trajectory()
    runs = {s: load_run(make_bag(s, traj, storage=s)) for s in ('mcap', 'sqlite3')}
    for storage, run in runs.items():
        assert run.storage == storage
        assert run.samples == N
        assert run.compensator == 'coulomb' and run.mode == 'lockstep'
        assert run.period_ns == 1_000_000
        assert run.stamps_ns[0] == 1_000_000_000          # lockstep sim time starts at 1 s
        np.testing.assert_array_equal(run.phi, traj.x[:, 0])
        np.testing.assert_array_equal(run.theta, traj.x[:, 2])
        np.testing.assert_array_equal(run.theta_dot, traj.x[:, 3])
        np.testing.assert_array_equal(run.theta_raw, traj.meta['theta_raw'])
        np.testing.assert_array_equal(run.u_bar, traj.u_bar)
        np.testing.assert_array_equal(run.f_hat, traj.f_hat)
        np.testing.assert_array_equal(run.u, traj.u)
        assert run.truth is not None
        np.testing.assert_array_equal(run.truth['phi_dot'], traj.truth[:, 1])
        assert run.supervisor[BALANCE_FROM - 1] == 'waiting'
        assert run.supervisor[BALANCE_FROM] == 'balancing'
        assert run.dropped == 0 and all(g.dropped == 0 for g in run.drops.values())
        assert {d.name for d in run.diagnostics} >= {'/simulator', '/controller'}
        assert run.unknowns == []


def test_namespace_is_detected(make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('ns', namespace='/rig1'))
    assert run.namespace == '/rig1'
    assert '/rig1/state' in run.topics and '/diagnostics' in run.topics
    assert run.run_info is not None and run.samples == N
    with pytest.raises(BagError, match='/rig2/state'):
        load_run(run.path, namespace='rig2')


def test_no_run_info_still_loads_and_says_what_is_unknown(
        make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('plain', run_info=None))
    assert run.run_info is None and run.compensator is None
    text = ' '.join(run.unknowns)
    assert 'no run_info' in text and 'compensator' in text
    assert run.mode == 'lockstep' and 'inferred' in text           # from /clock
    assert run.period_ns == 1_000_000 and 'estimated' in text


def test_drops_are_counted_from_the_stamps(make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('drops', drop={'command': [5000, 5001, 7000], 'state': [6000]}))
    assert run.samples == N - 1                       # a sample needs /state
    assert run.drops['/command'].dropped == 3
    assert run.drops['/state'].dropped == 1
    assert run.drops['/linear_control'].dropped == 0
    assert run.dropped == 4
    assert np.isnan(run.u[5000]) and np.isfinite(run.u[4999])


def test_a_bag_without_metadata_yaml_is_read_from_its_storage_file(
        make_bag: Callable[..., Path]) -> None:
    path = make_bag('killed')
    (path / 'metadata.yaml').unlink()          # what SIGKILL leaves before repair
    run = load_run(path)
    assert run.samples == N and run.compensator == 'coulomb'   # run_info from the topic
    assert any('metadata.yaml is missing' in u for u in run.unknowns)
    assert load_run(next(path.glob('*.mcap'))).samples == N     # the file itself


@pytest.mark.parametrize('kind', ['missing', 'dir', 'file', 'yaml'])
def test_not_a_bag(tmp_path: Path, kind: str) -> None:
    path = tmp_path / 'x'
    if kind == 'dir':
        path.mkdir()
        (path / 'notes.txt').write_text('hello')
    elif kind == 'file':
        path = tmp_path / 'x.txt'
        path.write_text('hello')
    elif kind == 'yaml':
        path.mkdir()
        (path / 'metadata.yaml').write_text('just: text\n')
    with pytest.raises(BagError) as err:
        load_run(path)
    assert str(path) in str(err.value)
    assert 'metadata' in str(err.value) or 'no such file' in str(err.value)
    assert isinstance(err.value, FurutaError)


def test_corrupt_storage_file(tmp_path: Path) -> None:
    path = tmp_path / 'bad.mcap'
    path.write_bytes(b'\x89MCAP0\r\n' + b'garbage' * 10)
    with pytest.raises(BagError, match='cannot'):
        load_run(path)


def test_missing_topics_are_named(make_bag: Callable[..., Path]) -> None:
    path = make_bag('nolc', omit_topics=('linear_control',))
    with pytest.raises(BagError) as err:
        load_run(path)
    assert '/linear_control' in str(err.value) and '/state' in str(err.value)
    assert 'its topics' in str(err.value)


def test_second_reader_mcap_ros2_agrees_with_rosbags(make_bag: Callable[..., Path]) -> None:
    from mcap_ros2.reader import read_ros2_messages

    traj = synthetic_trajectory(n=2000)
    path = make_bag('independent', traj, namespace='/rig1')
    run = load_run(path)
    mcap_file = next(path.glob('*.mcap'))
    seen: dict[str, list[tuple[int, list[float], str]]] = {}
    for m in read_ros2_messages(str(mcap_file)):
        msg = m.ros_msg
        if m.channel.topic == '/furuta/run_info' or m.channel.topic.endswith('run_info'):
            seen.setdefault('run_info', []).append((0, [], msg.data))
            continue
        if not hasattr(msg, 'header') or m.channel.topic == '/diagnostics':
            continue
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        values = list(msg.position) + list(msg.velocity) + list(msg.effort)
        seen.setdefault(m.channel.topic, []).append((stamp, values, msg.header.frame_id))
    state = seen['/rig1/state']
    assert [s for s, _, _ in state] == run.stamps_ns.tolist()
    np.testing.assert_array_equal([v[0] for _, v, _ in state], run.phi)
    np.testing.assert_array_equal([v[3] for _, v, _ in state], run.theta_dot)
    control = seen['/rig1/linear_control']
    np.testing.assert_array_equal([v[0] for _, v, _ in control], run.u_bar)
    assert [f for _, _, f in control] == run.supervisor.tolist()
    command = seen['/rig1/command']
    np.testing.assert_array_equal([v[0] for _, v, _ in command], run.u)
    assert len(seen['/rig1/joint_states']) == run.samples
    assert seen['run_info'][0][2].startswith('{')
