"""The recorder's fast MCAP write and chunk close write the very bytes rosbags writes."""

from __future__ import annotations

import time
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from furuta_bringup.recorder_node import install_fast_chunk_close, install_fast_write


def write_bag(path: Path, fast: bool) -> tuple[Path, float]:
    """Three topics, ~3.5 MiB of messages: several chunks; returns the file, worst close (s)."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    path.parent.mkdir(parents=True)
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    if fast:
        assert install_fast_chunk_close(writer)
        assert install_fast_write(writer)
    storage = writer.storage
    close = storage.close_chunk
    worst = [0.0]

    def timed() -> None:
        started = time.perf_counter()
        close()
        worst[0] = max(worst[0], time.perf_counter() - started)
    storage.close_chunk = timed
    conns = [writer.add_connection(f'/t{i}', 'sensor_msgs/msg/JointState', typestore=typestore)
             for i in range(3)]
    for k in range(30_000):
        data = bytes((k + i) % 256 for i in range(100 + k % 40))
        # not monotonic (the recorder stamps with the system clock): min/max bookkeeping
        writer.write(conns[k % 3], 1_000_000_000 + (k * 7919) % 30_000 * 333_333, data)
    writer.close()
    return path / f'{path.name}.mcap', worst[0]


def test_fast_write_and_chunk_close_are_byte_identical(tmp_path: Path) -> None:
    # the same bag name: the file embeds it
    original, slow = write_bag(tmp_path / 'original' / 'bag', fast=False)
    fast, quick = write_bag(tmp_path / 'fast' / 'bag', fast=True)
    assert original.read_bytes() == fast.read_bytes()
    assert ((tmp_path / 'original' / 'bag' / 'metadata.yaml').read_text()
            == (tmp_path / 'fast' / 'bag' / 'metadata.yaml').read_text())
    with AnyReader([tmp_path / 'fast' / 'bag']) as reader:
        assert sum(1 for _ in reader.messages()) == 30_000
    print(f'\nworst chunk close: rosbags {slow * 1e3:.1f} ms, bulk {quick * 1e3:.1f} ms')
