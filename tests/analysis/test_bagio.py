"""Reading bags: both storages, namespaces, run_info or none, drops, bad input; and a
second, independent reader (the mcap package's ROS 2 decoder) agrees with rosbags."""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from furuta_bringup.bagio import BagError, load_run
from furuta_core.errors import FurutaError

from .conftest import BALANCE_FROM, N, default_trajectory, synthetic_trajectory


def test_mcap_and_sqlite3_read_the_same_run(make_bag: Callable[..., Path]) -> None:
    traj = default_trajectory()
    runs = {s: load_run(make_bag({'mcap': 'known'}.get(s, s), storage=s))
            for s in ('mcap', 'sqlite3')}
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
    run = load_run(make_bag('ns_plain', namespace='/rig1', run_info=None))
    assert run.namespace == '/rig1'
    assert '/rig1/state' in run.topics and '/diagnostics' in run.topics
    assert run.samples == N
    with pytest.raises(BagError, match='/rig2/state'):
        load_run(run.path, namespace='rig2')


def test_no_run_info_still_loads_and_says_what_is_unknown(
        make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('ns_plain', namespace='/rig1', run_info=None))
    assert run.run_info is None and run.compensator is None
    text = ' '.join(run.unknowns)
    assert 'no run_info' in text and 'compensator' in text
    assert run.mode == 'lockstep' and 'inferred' in text           # from /clock
    assert run.period_ns == 1_000_000 and 'estimated' in text


def test_drops_are_counted_from_the_stamps(make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('drops', drop={'command': [2000, 2001, 4000], 'state': [3000]}))
    assert run.samples == N - 1                       # a sample needs /state
    assert run.drops['/command'].dropped == 3
    assert run.drops['/state'].dropped == 1
    assert run.drops['/linear_control'].dropped == 0
    assert run.dropped == 4
    assert np.isnan(run.u[2000]) and np.isfinite(run.u[1999])


def test_a_bag_without_metadata_yaml_is_read_from_its_storage_file(
        make_bag: Callable[..., Path], tmp_path: Path) -> None:
    path = tmp_path / 'killed'
    shutil.copytree(make_bag('known'), path)
    (path / 'metadata.yaml').unlink()          # what SIGKILL leaves before repair
    run = load_run(path)
    assert run.samples == N and run.compensator == 'coulomb'   # run_info from the topic
    assert any('metadata.yaml is missing' in u for u in run.unknowns)
    assert load_run(next(path.glob('*.mcap'))).samples == N     # the file itself


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_bag_directory_named_dot_bag_is_read_as_rosbag2(
        make_bag: Callable[..., Path], tmp_path: Path, storage: str) -> None:
    # rosbags takes a path ending in .bag for a ROS 1 bag; `furuta run --bag run.bag` makes
    # a rosbag2 directory of that name
    path = tmp_path / 'run.bag'
    shutil.copytree(make_bag({'mcap': 'known'}.get(storage, storage), storage=storage), path)
    run = load_run(path)
    assert run.samples == N and run.storage == storage
    assert run.label == 'run.bag'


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
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    traj = synthetic_trajectory(n=2000)
    path = make_bag('independent', traj, namespace='/rig1')
    run = load_run(path)
    mcap_file = next(path.glob('*.mcap'))
    seen: dict[str, list[tuple[int, list[float], str]]] = {}
    with mcap_file.open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        for _, channel, _, msg in reader.iter_decoded_messages():
            topic = channel.topic
            if topic.endswith('/furuta/run_info'):
                seen.setdefault('run_info', []).append((0, [], msg.data))
                continue
            if topic in ('/diagnostics', '/clock'):
                continue
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            values = list(msg.position) + list(msg.velocity) + list(msg.effort)
            seen.setdefault(topic, []).append((stamp, values, msg.header.frame_id))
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


@pytest.mark.parametrize('names,pos,vel,eff,frame', [
    (['arm', 'pendulum'], [0.1, -0.2], [0.3, float('nan')], [], ''),
    (['arm'], [], [], [1.5], 'balancing'),
    ([], [], [], [], 'x' * 13),
    (['a', 'bb', 'ccc'], [1.0], [], [2.0, 3.0, 4.0], 'waiting'),
])
def test_fast_joint_state_decoder_matches_rosbags(names: list[str], pos: list[float],
                                                  vel: list[float], eff: list[float],
                                                  frame: str) -> None:
    from rosbags.typesys import Stores, get_typestore

    from furuta_bringup.bagio import decode_joint_state

    ts = get_typestore(Stores.ROS2_JAZZY)
    m = ts.types
    msg = m['sensor_msgs/msg/JointState'](
        header=m['std_msgs/msg/Header'](stamp=m['builtin_interfaces/msg/Time'](
            sec=12, nanosec=345), frame_id=frame), name=names,
        position=np.array(pos, dtype=np.float64), velocity=np.array(vel, dtype=np.float64),
        effort=np.array(eff, dtype=np.float64))
    raw = bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))
    decoded = decode_joint_state(raw)
    assert decoded is not None
    stamp, f, n, p, v, e = decoded
    assert (stamp, f, n) == (12_000_000_345, frame, names)
    np.testing.assert_array_equal(p, pos)
    np.testing.assert_array_equal(v, vel)
    np.testing.assert_array_equal(e, eff)
    assert decode_joint_state(raw[:-9]) is None                      # truncated
    assert decode_joint_state(b'\x00\x00' + raw[2:]) is None         # big endian: fallback


def test_fast_and_generic_decoding_agree(make_bag: Callable[..., Path]) -> None:
    path = make_bag('small', synthetic_trajectory(n=1500), namespace='/rig1')
    fast, generic = load_run(path), load_run(path, fast_cdr=False)
    for name in ('phi', 'phi_dot', 'theta', 'theta_dot', 'theta_raw', 'u_bar', 'f_hat', 'u'):
        np.testing.assert_array_equal(getattr(fast, name), getattr(generic, name))
    assert fast.supervisor.tolist() == generic.supervisor.tolist()


def test_nothing_required_reads_a_bag_of_other_loop_topics_and_refuses_an_empty_one(
        make_bag: Callable[..., Path]) -> None:
    # the samples of a bag without state and linear control: those of a topic it has
    path = make_bag('no_state_no_lc', omit_topics=('state', 'linear_control'))
    run = load_run(path, require=())
    assert run.t.size > 0 and np.isnan(run.phi).all() and np.isfinite(run.phi_raw).all()
    topics = ('joint_states', 'state', 'linear_control', 'friction_estimate', 'command',
              'ground_truth')
    # the loop topics' connections without a message (as the recorder leaves them)
    empty = make_bag('no_loop_messages', drop={t: range(N) for t in topics})
    with pytest.raises(BagError, match='no loop topic .* has messages'):
        load_run(empty, require=())       # not an IndexError
    with pytest.raises(BagError, match=r'lacks the needed topics \(any loop topic\)'):
        load_run(make_bag('no_loop_topics', omit_topics=topics), require=())
