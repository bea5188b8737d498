"""rosbag2 bags as rosbag2 on Jazzy writes them, from rosbags' Writer extended the way it allows.

rosbags' :class:`~rosbags.rosbag2.Writer` chooses its storage writer from the class mapping
``STORAGE_PLUGINS``; :class:`BagWriter` is a subclass whose mapping names subclasses of
rosbags' MCAP and SQLite3 storage writers. Nothing of rosbags is patched at run time.

What the subclasses change:

- ``ros_distro``: rosbags writes ``rosbags``; rosbag2 writes the distro it runs on
  (``$ROS_DISTRO``) into metadata.yaml and into the storage's own copy of the metadata
  (the MCAP ``rosbag2`` metadata record, the SQLite3 ``schema`` and ``metadata`` tables).
  :class:`BagWriter` writes :data:`ROS_DISTRO` (or what it is given) into all of them.
- speed (MCAP only): :class:`FastMcapWriter` writes each Message record with one struct
  pack and a closing chunk's message index in bulk. rosbags builds a Message record from
  five small writes (about 6 us of Python per message at 8 loop messages per 1 ms
  sample) and a 1 MiB chunk's index with two writes per message (10-20 ms in which the
  recorder's callbacks wait, every ~1.2 s, and in the composed lockstep deployment the
  whole loop with them). The records are the same bytes: :func:`fast_path_verified`
  writes one bag both ways with the installed rosbags and compares them, once per
  process; if they differ, or rosbags is not a checked release, the plain rosbags code
  is used (``BagWriter.fast`` says which).

This module does not import rclpy: the QoS profiles come in as rosbags ``Qos`` tuples.
"""

from __future__ import annotations

import json
import os
import re
import struct
import sys
import tempfile
from array import array
from collections import defaultdict
from collections.abc import Mapping
from functools import cache
from importlib.metadata import version as package_version
from io import BytesIO, StringIO
from pathlib import Path
from typing import Any, Literal

from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from ruamel.yaml import YAML

#: the distro written into the bags: the running ROS's, as rosbag2 does; this stack's
#: (its message definitions are Jazzy's) when ROS_DISTRO is not set, as with the PyPI wheels
ROS_DISTRO = os.environ.get('ROS_DISTRO') or 'jazzy'
#: what rosbags writes, and what a BagWriter given it leaves as rosbags wrote it
ROSBAGS_DISTRO = 'rosbags'
#: rosbags releases whose McapWriter the fast path was written against; others: plain path
CHECKED_ROSBAGS = ('0.11.',)

_MESSAGE_HEAD = struct.Struct('<BQHIQQ')  # op 0x05, length, channel, sequence, log/publish time
_CHUNK_SIZE = 2**20                       # rosbags closes a chunk past 1 MiB
_LITTLE_ENDIAN = sys.byteorder == 'little'    # MCAP's integers are little-endian


def _yaml() -> YAML:
    """The YAML emitter rosbags' Writer uses (so a rewritten file keeps its layout)."""
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    return yaml


def with_distro(metadata: str, distro: str, indent: str = '') -> str:
    """``metadata`` (YAML as rosbags writes it) with ``ros_distro: distro``.

    rosbags writes the key once, on a line of its own at the mapping's ``indent``: that
    line is replaced (a YAML load and dump of the metadata costs ~50 ms per copy). If it
    is not there exactly once, the YAML is loaded, changed and dumped again.
    """
    if distro == ROSBAGS_DISTRO:
        return metadata
    value = distro if re.fullmatch(r'[A-Za-z][\w.-]*', distro) else json.dumps(distro)
    line = re.compile(rf'^{indent}ros_distro: {ROSBAGS_DISTRO}$', re.MULTILINE)
    text, count = line.subn(f'{indent}ros_distro: {value}', metadata)
    if count == 1 and _yaml_distro(text, indent) == distro:
        return text
    yaml = _yaml()
    info = yaml.load(metadata)
    (info['rosbag2_bagfile_information'] if indent else info)['ros_distro'] = distro
    out = StringIO()
    yaml.dump(info, out)
    return out.getvalue() if indent else out.getvalue().strip()


def _yaml_distro(text: str, indent: str) -> Any:
    """The ros_distro a YAML text holds (the replaced line read back by a YAML parser,
    alone: the whole text would cost what the replacement saves)."""
    match = re.search(rf'^{indent}ros_distro: .*$', text, re.MULTILINE)
    if match is None:
        return None
    return _yaml().load(match.group(0).strip()).get('ros_distro')


class DistroMcapWriter(McapWriter):
    """rosbags' MCAP storage writer; its ``rosbag2`` metadata record names ``ros_distro``."""

    ros_distro = ROS_DISTRO

    def close(self, version: int, metadata: str) -> None:
        """Close after writing, the metadata record carrying :attr:`ros_distro`."""
        super().close(version, with_distro(metadata, self.ros_distro))


def _message_index() -> array[int]:
    """A chunk's (log time, offset) pairs of one channel, flat, as its MessageIndex packs
    them: closing a chunk then copies them (0.03 ms) where packing ~7600 tuples with
    ``struct`` took 2 ms of the 3.5 ms the close held the GIL, once a second or two."""
    return array('Q')


class FastMcapWriter(DistroMcapWriter):
    """:class:`DistroMcapWriter` writing the same records with fewer Python calls."""

    def __init__(self, path: Path, compression: CompressionMode) -> None:
        super().__init__(path, compression)
        self.chunk = _new_chunk()

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Write one Message record (rosbags' McapWriter.write, one struct pack)."""
        cid = connection.id
        if timestamp < self.message_start_time:
            self.message_start_time = timestamp
        if timestamp > self.message_end_time:
            self.message_end_time = timestamp
        self.channel_stats[cid] += 1
        chunk = self.chunk
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        bio = chunk.bio
        index: array[int] = chunk.msgs[cid]  # type: ignore[assignment] # a _message_index
        index.append(timestamp)
        index.append(bio.tell())
        bio.write(_MESSAGE_HEAD.pack(0x05, 22 + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if bio.tell() > _CHUNK_SIZE:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Close the pending chunk (rosbags' records, the message index packed in bulk)."""
        chunk = self.chunk
        bio = self.bio
        size = chunk.bio.tell()
        compressed = self.compressor(chunk.bio.getvalue())
        compression = self.compression.encode()
        head = (struct.pack('<QQQI', chunk.message_start_time, chunk.message_end_time, size, 0)
                + struct.pack('<I', len(compression)) + compression
                + struct.pack('<Q', len(compressed)))
        chunk_start = bio.tell()
        bio.write(struct.pack('<BQ', 0x06, len(head) + len(compressed)))   # Chunk record
        bio.write(head)
        bio.write(compressed)
        chunk_end = bio.tell()
        offsets: list[tuple[int, int]] = []
        for cid, pairs in chunk.msgs.items():                               # MessageIndex
            offsets.append((cid, bio.tell()))
            packed = _little_endian(pairs)
            body = struct.pack('<HI', cid, len(packed)) + packed
            bio.write(struct.pack('<BQ', 0x07, len(body)))
            bio.write(body)
        index = BytesIO()                                                   # ChunkIndex, kept
        index.write(struct.pack('<QQQQI', chunk.message_start_time, chunk.message_end_time,
                                chunk_start, chunk_end - chunk_start, len(offsets) * 10))
        for cid, offset in offsets:
            index.write(struct.pack('<HQ', cid, offset))
        index.write(struct.pack('<Q', bio.tell() - chunk_end))
        index.write(struct.pack('<I', len(compression)) + compression)
        index.write(struct.pack('<QQ', len(compressed), size))
        self.chunks.append(index)
        self.chunk = _new_chunk()


def _little_endian(index: Any) -> bytes:
    """A :func:`_message_index` as MCAP's little-endian uint64s."""
    if _LITTLE_ENDIAN:
        return bytes(index)
    swapped = array('Q', index)
    swapped.byteswap()
    return swapped.tobytes()


def _new_chunk() -> PendingChunk:
    """An empty chunk whose message index per channel is a :func:`_message_index`."""
    index: Any = defaultdict(_message_index)     # rosbags annotates lists of tuples
    return PendingChunk(2**63 - 1, 0, BytesIO(), index)


class DistroSqlite3Writer(Sqlite3Writer):
    """rosbags' SQLite3 storage writer; its schema and metadata tables name ``ros_distro``."""

    ros_distro = ROS_DISTRO

    def close(self, version: int, metadata: str) -> None:
        """Close after writing, both tables carrying :attr:`ros_distro`."""
        if self.ros_distro != ROSBAGS_DISTRO:
            self.cursor.execute('UPDATE schema SET ros_distro = ?', (self.ros_distro,))
        super().close(version, with_distro(metadata, self.ros_distro))


_PLAIN: Mapping[StoragePlugin, type[Any]] = {StoragePlugin.MCAP: DistroMcapWriter,
                                            StoragePlugin.SQLITE3: DistroSqlite3Writer}
_FAST: Mapping[StoragePlugin, type[Any]] = {StoragePlugin.MCAP: FastMcapWriter,
                                           StoragePlugin.SQLITE3: DistroSqlite3Writer}


class BagWriter(Writer):
    """rosbags' Writer writing ``ros_distro`` as rosbag2 does, MCAP through the fast path
    when :func:`fast_path_verified` (``fast=False`` asks for rosbags' own write path)."""

    def __init__(self, path: Path | str, *, version: Literal[8, 9] = 9,
                 storage_plugin: StoragePlugin = StoragePlugin.MCAP,
                 ros_distro: str = ROS_DISTRO, fast: bool = True) -> None:
        super().__init__(path, version=version, storage_plugin=storage_plugin)
        self.ros_distro = ros_distro
        self._known: dict[int, Connection] = {}   # connections the fast write() takes
        self.fast = fast and storage_plugin == StoragePlugin.MCAP and fast_path_verified()
        # an instance attribute: rosbags' open() looks the storage class up on self
        self.STORAGE_PLUGINS = _FAST if self.fast else _PLAIN

    def open(self) -> None:
        """Open for writing (rosbags' open), the storage told the distro."""
        super().open()
        if isinstance(self.storage, (DistroMcapWriter, DistroSqlite3Writer)):
            self.storage.ros_distro = self.ros_distro

    def add_connection(self, topic: str, msgtype: str, **kwargs: Any) -> Connection:
        """Add a connection (rosbags' add_connection, same arguments)."""
        connection = super().add_connection(topic, msgtype, **kwargs)
        if self.fast and self.compression_mode != CompressionMode.MESSAGE:
            self._known[connection.id] = connection
        return connection

    def write(self, connection: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Write a message. A connection of this writer is found by its id, not by comparing
        it with every connection (rosbags' ``in``: a dataclass comparison per connection);
        anything else goes to rosbags' write and its errors."""
        storage = self.storage
        if storage is None or self._known.get(connection.id) is not connection:
            super().write(connection, timestamp, data)
            return
        storage.write(connection, timestamp, data)
        self.counts[connection.id] += 1
        if timestamp < self.min_timestamp:
            self.min_timestamp = timestamp
        if timestamp > self.max_timestamp:
            self.max_timestamp = timestamp

    def close(self) -> None:
        """Close after writing (rosbags' close), metadata.yaml naming the distro."""
        super().close()
        if self.ros_distro == ROSBAGS_DISTRO:
            return
        text = with_distro(self.metapath.read_text('utf8'), self.ros_distro, indent='  ')
        tmp = self.metapath.with_suffix('.yaml.tmp')
        tmp.write_text(text, 'utf8')
        tmp.replace(self.metapath)


def sample_bag(writer: Writer, messages: int = 300) -> None:
    """Write a bag that takes every branch of the fast path to an open MCAP ``writer``:
    chunks closed mid-bag (directly: a full 1 MiB chunk would cost the check ~100 ms; the
    byte-for-byte test writes full ones) and at close, stamps out of order (the recorder
    stamps with the system clock), a connection added mid-chunk; then close it. QoS and
    metadata are rosbags' own code on both paths and left out (YAML is slow)."""
    pattern = bytes(range(256)) * 2
    storage: Any = writer.storage
    conns = [writer.add_connection(f'/t{i}', 'std_msgs/msg/Int32', msgdef='int32 data\n',
                                   rihs01='RIHS01_' + '0' * 64) for i in range(2)]
    for k in range(messages):
        if k == messages // 3:
            conns.append(writer.add_connection('/late', 'std_msgs/msg/String',
                                               msgdef='string data\n',
                                               rihs01='RIHS01_' + '1' * 64))
        data = pattern[k % 256:k % 256 + 100 + k % 40]
        writer.write(conns[k % len(conns)], 1_000_000_000 + (k * 7919) % messages * 333_333,
                     data)
        if k % 120 == 119:
            storage.close_chunk()
    writer.close()


@cache
def fast_path_verified() -> bool:
    """True if :class:`FastMcapWriter` writes the very bytes the installed rosbags writes
    (checked once per process, on a small bag in a temporary directory, ~30 ms)."""
    return (package_version('rosbags').startswith(CHECKED_ROSBAGS)
            and reproduces_rosbags(FastMcapWriter))


def reproduces_rosbags(storage: type[McapWriter]) -> bool:
    """True if a BagWriter on MCAP storage ``storage`` writes :func:`sample_bag` byte for
    byte as rosbags' own Writer does (both with rosbags' distro)."""
    with tempfile.TemporaryDirectory(prefix='furuta-bagwriter-') as tmp:
        plain = Writer(Path(tmp, 'plain', 'bag'), version=9,   # the same name: it is embedded
                       storage_plugin=StoragePlugin.MCAP)
        files = []
        try:
            for writer in (plain, unverified(Path(tmp, 'fast', 'bag'), storage)):
                writer.open()
                sample_bag(writer)
                files.append(writer.path.joinpath(f'{writer.path.name}.mcap').read_bytes())
        except Exception:  # noqa: BLE001 - a rosbags the fast path does not fit: plain path
            return False
    return files[0] == files[1]


def unverified(path: Path, storage: type[McapWriter] = FastMcapWriter) -> BagWriter:
    """A BagWriter on MCAP storage ``storage`` and the fast write(), without the check (for
    the check and its tests), writing rosbags' own distro so its bytes can equal rosbags'."""
    writer = BagWriter(path, ros_distro=ROSBAGS_DISTRO, fast=False)
    writer.fast = True
    writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: storage}
    return writer
