"""CPU per recorded message: rosbags' plain MCAP writer vs the recorder's BagWriter.

Writes the loop's recording pattern (8 topics, ~140-byte JointState-sized messages, one
message per topic per 1 ms sample) for ``--samples`` samples with each writer, in
alternating order, ``--repeats`` times, and prints per writer: the process CPU per message
(us, median over repeats), its ratio to a floor measured in the same run (one struct pack
and two BytesIO writes per message: what any MCAP writer in Python does at least), the
worst chunk close (ms), and the share of one core the writer takes at 1 kHz (8 messages
per ms). Timing on these machines drifts by several x: compare within one run only.

    .venv/bin/python benchmarks/bench_bag_writer.py --samples 10000 --repeats 3
"""

from __future__ import annotations

import argparse
import statistics
import struct
import tempfile
import time
from collections.abc import Callable
from io import BytesIO
from pathlib import Path
from typing import Any

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.typesys import Stores, get_typestore

from furuta_bringup.bagwriter import (
    BagWriter,
    DistroMcapWriter,
    FastMcapWriter,
    fast_path_verified,
)

TOPICS = 8
_HEAD = struct.Struct('<BQHIQQ')


def _timed(cls: type[Any], worst: list[float]) -> type[Any]:
    """``cls`` with its close_chunk timed into ``worst[0]`` (s)."""
    class Timed(cls):  # type: ignore[misc]
        def close_chunk(self) -> None:
            started = time.thread_time()   # CPU: preemption on a loaded machine is not its cost
            super().close_chunk()
            worst[0] = max(worst[0], time.thread_time() - started)
    return Timed


def _messages(samples: int) -> list[bytes]:
    pattern = bytes(range(256)) * 2
    return [pattern[k % 256:k % 256 + 130 + k % 16] for k in range(samples * TOPICS)]


def run_writer(make: Callable[[Path, list[float]], Writer], messages: list[bytes]
               ) -> tuple[float, float]:
    """(CPU us per message, worst chunk close ms) of one writer over ``messages``."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    worst = [0.0]
    with tempfile.TemporaryDirectory(prefix='bench-bag-writer-') as tmp:
        writer = make(Path(tmp) / 'bag', worst)
        writer.open()
        conns = [writer.add_connection(f'/t{i}', 'sensor_msgs/msg/JointState',
                                       typestore=typestore) for i in range(TOPICS)]
        write = writer.write
        stamp = time.time_ns()
        started = time.process_time_ns()
        for k, data in enumerate(messages):
            write(conns[k % TOPICS], stamp + k * 125_000, data)
        writer.close()
        cpu = time.process_time_ns() - started
    return cpu / len(messages) / 1e3, worst[0] * 1e3


def run_floor(messages: list[bytes]) -> float:
    """CPU us per message of one pack and two BytesIO writes (no MCAP bookkeeping)."""
    bio = BytesIO()
    pack = _HEAD.pack
    started = time.process_time_ns()
    for k, data in enumerate(messages):
        bio.write(pack(0x05, 22 + len(data), k % TOPICS, 0, k, k))
        bio.write(data)
        if bio.tell() > 2**20:
            bio = BytesIO()
    return (time.process_time_ns() - started) / len(messages) / 1e3


def rosbags_plain(path: Path, worst: list[float]) -> Writer:
    writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: _timed(McapWriter, worst)}
    return writer


def bagwriter_plain(path: Path, worst: list[float]) -> Writer:
    writer = BagWriter(path, fast=False)
    writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: _timed(DistroMcapWriter, worst)}
    return writer


def bagwriter_fast(path: Path, worst: list[float]) -> Writer:
    writer = BagWriter(path)
    assert writer.fast, 'the fast path did not verify against the installed rosbags'
    writer.STORAGE_PLUGINS = {StoragePlugin.MCAP: _timed(FastMcapWriter, worst)}
    return writer


WRITERS: dict[str, Callable[[Path, list[float]], Writer]] = {
    'rosbags Writer': rosbags_plain,
    'BagWriter fast=False': bagwriter_plain,
    'BagWriter (fast path)': bagwriter_fast,
}


def main() -> int:
    """Run the comparison and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--samples', type=int, default=10_000, help='1 ms samples per run')
    parser.add_argument('--repeats', type=int, default=3)
    args = parser.parse_args()
    started, cpu_started = time.perf_counter(), time.process_time()
    verified = fast_path_verified()
    print(f'fast path verified: {verified} (once per process: '
          f'{(time.process_time() - cpu_started) * 1e3:.0f} ms CPU, '
          f'{(time.perf_counter() - started) * 1e3:.0f} ms wall)')
    messages = _messages(args.samples)
    cpu: dict[str, list[float]] = {name: [] for name in ('floor', *WRITERS)}
    worst: dict[str, list[float]] = {name: [] for name in WRITERS}
    for repeat in range(args.repeats):
        order = list(WRITERS) if repeat % 2 == 0 else list(reversed(WRITERS))
        cpu['floor'].append(run_floor(messages))
        for name in order:
            us, ms = run_writer(WRITERS[name], messages)
            cpu[name].append(us)
            worst[name].append(ms)
    floor = statistics.median(cpu['floor'])
    print(f'{len(messages)} messages x {args.repeats} repeats; median CPU per message')
    print(f'{"writer":24} {"us/msg":>8} {"x floor":>8} {"close CPU ms":>15} '
          f'{"% core @1kHz":>13}')
    for name, values in cpu.items():
        us = statistics.median(values)
        close = f'{statistics.median(worst[name]):15.1f}' if name in worst else ' ' * 15
        print(f'{name:24} {us:8.2f} {us / floor:8.1f} {close} {us * TOPICS / 10:13.1f}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
