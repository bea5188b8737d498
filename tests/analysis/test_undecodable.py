"""Malformed CDR in a bag (recorded from a hostile publisher): skipped and counted per topic."""

from __future__ import annotations

import json
import random
import struct
from collections.abc import Callable
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from furuta_bringup.analyze import analyze_run
from furuta_bringup.bagio import load_run
from furuta_bringup.cli import main as furuta


def malformed() -> list[bytes]:
    """Truncated, huge lengths, big-endian flag on little-endian data, random, empty."""
    msg = JointState(name=['arm', 'pendulum'], position=[0.1, 0.2], velocity=[0.3, 0.4])
    msg.header.frame_id = 'x'
    good = bytes(serialize_message(msg))
    rng = random.Random(7)
    return [good[:len(good) // 2],
            good[:12] + struct.pack('<I', 0xFFFFFFF0) + good[16:],    # frame_id length
            good[:20] + struct.pack('<I', 0xFFFFFFF0) + good[24:],    # name count
            b'\x00\x00' + good[2:],                                   # "big endian"
            bytes(rng.randrange(256) for _ in range(80)),
            b'']


@pytest.fixture(scope='module')
def bags(make_bag: Callable[..., Path]) -> tuple[Path, Path]:
    bad = malformed()
    inject = {'state': [(2500 + i, raw) for i, raw in enumerate(bad)],
              'command': [(3000, bad[0]), (3001, bad[4])],
              'diagnostics': [(4000, bad[4])]}
    return make_bag('known'), make_bag('hostile', inject=inject)


def test_analyze_skips_and_counts_undecodable_messages(bags: tuple[Path, Path]) -> None:
    clean, hostile = bags
    run = load_run(hostile)
    assert run.undecodable == {'/state': 6, '/command': 2, '/diagnostics': 1}
    assert load_run(clean).undecodable == {}
    # the statistics are those of the bag without them
    row, reference = analyze_run(run), analyze_run(load_run(clean))
    for key in ('samples', 'dropped', 'sigma_phi', 'sigma_theta', 'sigma_u_bar'):
        assert row[key] == reference[key], key


def test_analyze_says_so_in_text_and_json(bags: tuple[Path, Path],
                                         capsys: pytest.CaptureFixture[str]) -> None:
    _clean, hostile = bags
    assert furuta(['analyze', str(hostile)]) == 0
    out = capsys.readouterr().out
    assert 'undecodable messages skipped: /command 2, /diagnostics 1, /state 6' in out
    assert furuta(['analyze', str(hostile), '--json']) == 0
    [row] = json.loads(capsys.readouterr().out)
    assert row['undecodable'] == {'/state': 6, '/command': 2, '/diagnostics': 1}
