"""The recorder's BagWriter: its fast MCAP path writes the very bytes rosbags writes, and
its bags name the distro as rosbag2 does."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from furuta_bringup.bagwriter import (
    ROS_DISTRO,
    BagWriter,
    FastMcapWriter,
    fast_path_verified,
    reproduces_rosbags,
    unverified,
)

_INFINITE = QosTime(9_223_372_036, 854_775_807)
QOS = [Qos(QosHistory.UNKNOWN, 0, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
           _INFINITE, _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False),
       Qos(QosHistory.KEEP_LAST, 7, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
           QosTime(0, 5_000_000), _INFINITE, QosLiveliness.AUTOMATIC, _INFINITE, False)]


def timed(storage: type[McapWriter], worst: list[float]) -> type[McapWriter]:
    """``storage`` with its chunk closes timed (CPU s) into ``worst[0]``."""
    class Timed(storage):  # type: ignore[misc, valid-type]
        def close_chunk(self) -> None:
            started = time.thread_time()
            super().close_chunk()
            worst[0] = max(worst[0], time.thread_time() - started)
    return Timed


def write_bag(writer: Writer, worst: list[float]) -> Path:
    """Three topics, ~3.5 MiB of messages: several chunks; returns the file."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    writer.STORAGE_PLUGINS = {  # type: ignore[misc]
        StoragePlugin.MCAP: timed(writer.STORAGE_PLUGINS[StoragePlugin.MCAP], worst)}
    writer.open()
    conns = [writer.add_connection(f'/t{i}', 'sensor_msgs/msg/JointState', typestore=typestore,
                                   offered_qos_profiles=QOS[:i]) for i in range(3)]
    for k in range(30_000):
        data = bytes((k + i) % 256 for i in range(100 + k % 40))
        # not monotonic (the recorder stamps with the system clock): min/max bookkeeping
        writer.write(conns[k % 3], 1_000_000_000 + (k * 7919) % 30_000 * 333_333, data)
    writer.close()
    return writer.path / f'{writer.path.name}.mcap'


def test_fast_path_is_byte_identical_to_rosbags(tmp_path: Path) -> None:
    assert fast_path_verified()             # the installed rosbags: the recorder takes it
    # the same bag name: the file embeds it
    slow: list[float] = [0.0]
    quick: list[float] = [0.0]
    original = write_bag(Writer(tmp_path / 'original' / 'bag', version=9,
                                storage_plugin=StoragePlugin.MCAP), slow)
    fast = write_bag(unverified(tmp_path / 'fast' / 'bag'), quick)
    assert original.read_bytes() == fast.read_bytes()
    assert ((tmp_path / 'original' / 'bag' / 'metadata.yaml').read_text()
            == (tmp_path / 'fast' / 'bag' / 'metadata.yaml').read_text())
    with AnyReader([tmp_path / 'fast' / 'bag']) as reader:
        assert sum(1 for _ in reader.messages()) == 30_000
        assert [c.ext.offered_qos_profiles for c in reader.connections] == [[], QOS[:1], QOS]
    print(f'\nworst chunk close (CPU): rosbags {slow[0] * 1e3:.1f} ms, '
          f'fast path {quick[0] * 1e3:.1f} ms')


def test_the_check_refuses_a_fast_path_that_writes_other_bytes() -> None:
    class OffByOne(FastMcapWriter):
        def write(self, connection: Any, timestamp: int, data: bytes | memoryview) -> None:
            super().write(connection, timestamp + 1, data)

    class LateEnd(FastMcapWriter):
        def close_chunk(self) -> None:
            self.chunk.message_end_time += 1      # a chunk record a byte apart
            super().close_chunk()

    class Broken(FastMcapWriter):
        def close_chunk(self) -> None:
            raise AttributeError('chunk')     # a rosbags whose fields changed

    assert reproduces_rosbags(FastMcapWriter)
    assert not reproduces_rosbags(OffByOne)
    assert not reproduces_rosbags(LateEnd)
    assert not reproduces_rosbags(Broken)


def test_unknown_connections_still_get_rosbags_errors(tmp_path: Path) -> None:
    from rosbags.rosbag2 import WriterError

    typestore = get_typestore(Stores.ROS2_JAZZY)
    writer = BagWriter(tmp_path / 'bag')
    writer.open()
    conn = writer.add_connection('/a', 'std_msgs/msg/String', typestore=typestore)
    other = BagWriter(tmp_path / 'other')
    other.open()
    stranger = other.add_connection('/a', 'std_msgs/msg/String', typestore=typestore)
    with pytest.raises(WriterError, match='unknown connection'):
        writer.write(stranger, 1, b'\x00\x01\x00\x00\x01\x00\x00\x00\x00')
    writer.write(conn, 1, b'\x00\x01\x00\x00\x01\x00\x00\x00\x00')
    writer.close()
    other.close()
    with pytest.raises(WriterError, match='not opened'):
        writer.write(conn, 2, b'')


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3])
def test_bags_name_the_distro_as_rosbag2_does(tmp_path: Path, storage: StoragePlugin) -> None:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'bag'
    writer = BagWriter(bag, storage_plugin=storage)
    writer.set_custom_data('k', 'v')
    writer.open()
    conn = writer.add_connection('/a', 'std_msgs/msg/String', typestore=typestore,
                                 offered_qos_profiles=QOS)
    writer.write(conn, 5, bytes(typestore.serialize_cdr(
        typestore.types['std_msgs/msg/String'](data='x'), 'std_msgs/msg/String')))
    writer.close()
    assert ROS_DISTRO != 'rosbags'
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['ros_distro'] == ROS_DISTRO and meta['version'] == 9
    assert meta['custom_data'] == {'k': 'v'}
    topic = meta['topics_with_message_count'][0]['topic_metadata']
    assert topic['offered_qos_profiles'][1] == {
        'history': 'keep_last', 'depth': 7, 'reliability': 'reliable',
        'durability': 'transient_local', 'deadline': {'sec': 0, 'nsec': 5_000_000},
        'lifespan': {'sec': 9_223_372_036, 'nsec': 854_775_807}, 'liveliness': 'automatic',
        'liveliness_lease_duration': {'sec': 9_223_372_036, 'nsec': 854_775_807},
        'avoid_ros_namespace_conventions': False}
    # the storage's own copy of the metadata, which rosbag2 reads without metadata.yaml
    if storage == StoragePlugin.MCAP:
        with (bag / 'bag.mcap').open('rb') as stream:
            records = {m.name: m.metadata for m in make_reader(stream).iter_metadata()}
        stored = yaml.safe_load(records['rosbag2']['serialized_metadata'])
    else:
        with sqlite3.connect(bag / 'bag.db3') as db:
            assert db.execute('SELECT ros_distro FROM schema').fetchall() == [(ROS_DISTRO,)]
            stored = yaml.safe_load(db.execute('SELECT metadata FROM metadata').fetchone()[0])
    assert stored == meta
    with Reader(bag) as reader:
        assert reader.ros_distro == ROS_DISTRO
        assert reader.connections[0].ext.offered_qos_profiles == QOS
        assert [m[1] for m in reader.messages()] == [5]


def test_repair_keeps_the_distro_and_the_qos_of_a_killed_bag(tmp_path: Path) -> None:
    from furuta_bringup.recorder_node import repair_bag

    typestore = get_typestore(Stores.ROS2_JAZZY)
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    writer.open()
    conns = [writer.add_connection(f'/t{i}', 'sensor_msgs/msg/JointState', typestore=typestore,
                                   offered_qos_profiles=QOS[:i + 1]) for i in range(2)]
    for k in range(12_000):                 # ~1.8 MiB: one chunk on disk, one being filled
        writer.write(conns[k % 2], 1_000 + k, bytes(150))
    writer.abort()                          # as SIGKILL: no summary, no metadata.yaml
    assert not (bag / 'metadata.yaml').exists()
    recovered = repair_bag(bag)
    assert 0 < recovered < 12_000
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['ros_distro'] == ROS_DISTRO
    with AnyReader([bag]) as reader:
        assert {c.topic: c.ext.offered_qos_profiles for c in reader.connections} == {
            '/t0': QOS[:1], '/t1': QOS}


@pytest.mark.parametrize('storage', [StoragePlugin.MCAP, StoragePlugin.SQLITE3],
                         ids=['mcap', 'sqlite3'])
def test_repair_if_unclosed_takes_a_bag_without_metadata_in_either_storage(
        tmp_path: Path, storage: StoragePlugin) -> None:
    """One condition for both storages: a bag folder without metadata.yaml was not closed.
    MCAP is repaired; SQLite3 is refused with the reason (rosbags commits only on close)."""
    from furuta_bringup.recorder_node import RecorderError, repair_if_unclosed

    typestore = get_typestore(Stores.ROS2_JAZZY)
    assert repair_if_unclosed(tmp_path / 'none') is None        # nothing was recorded
    for name in ('closed', 'killed'):
        writer = BagWriter(tmp_path / name, storage_plugin=storage)
        writer.open()
        conn = writer.add_connection('/t', 'sensor_msgs/msg/JointState', typestore=typestore)
        for k in range(12_000):             # MCAP: one chunk on disk, one being filled
            writer.write(conn, 1_000 + k, bytes(150))
        if name == 'closed':
            writer.close()
        else:
            writer.abort()                  # as SIGKILL: no metadata.yaml
    assert repair_if_unclosed(tmp_path / 'closed') is None
    killed = tmp_path / 'killed'
    if storage == StoragePlugin.MCAP:
        recovered = repair_if_unclosed(killed)
        assert recovered is not None and 0 < recovered < 12_000
        assert repair_if_unclosed(killed) is None               # closed by the repair
    else:
        with pytest.raises(RecorderError, match='SQLite3 bag'):
            repair_if_unclosed(killed)


def test_with_distro_replaces_the_one_line_or_rewrites_the_yaml() -> None:
    from furuta_bringup.bagwriter import with_distro

    text = 'custom_data:\n  k: "x\\nros_distro: rosbags"\nros_distro: rosbags\nversion: 9'
    assert yaml.safe_load(with_distro(text, 'jazzy')) == {
        'custom_data': {'k': 'x\nros_distro: rosbags'}, 'ros_distro': 'jazzy', 'version': 9}
    assert yaml.safe_load(with_distro(text, 'odd: "name"'))['ros_distro'] == 'odd: "name"'
    # not in rosbags' layout (a flow mapping): loaded, changed and dumped again
    assert yaml.safe_load(with_distro('{ros_distro: rosbags, version: 9}', 'jazzy')) == {
        'ros_distro': 'jazzy', 'version': 9}
    assert with_distro(text, 'rosbags') is text
