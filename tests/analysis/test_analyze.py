"""furuta analyze on synthetic bags with known statistics, bad input, JSON, plots."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from furuta_bringup.analyze import analyze_run, parse_window
from furuta_bringup.bagio import load_run
from furuta_core.errors import InputError

from .conftest import (
    AMPLITUDE,
    FC,
    PERIOD,
    U_AMPLITUDE,
    default_trajectory,
    furuta,
    synthetic_trajectory,
)

KEYS = {'compensator', 'samples', 'dropped', 'sigma_phi', 'sigma_theta', 'sigma_u_bar',
        'limit_cycle_amplitude', 'limit_cycle_period', 'latency_p99_us'}
PNG = b'\x89PNG\r\n\x1a\n'


def _json(capsys: pytest.CaptureFixture[str], *argv: str) -> list[dict[str, object]]:
    assert furuta('analyze', *argv, '--json') == 0
    out = json.loads(capsys.readouterr().out)
    assert isinstance(out, list)
    return out


def test_known_statistics(make_bag: Callable[..., Path],
                          capsys: pytest.CaptureFixture[str]) -> None:
    traj = default_trajectory()
    [row] = _json(capsys, str(make_bag('known')))
    assert KEYS <= row.keys()
    assert row['compensator'] == 'coulomb' and row['mode'] == 'lockstep'
    assert row['samples'] == 6000 and row['dropped'] == 0
    # window: 2 s after balancing starts (1 s) to the end
    assert row['window_start'] == pytest.approx(3.0)
    assert row['window_end'] == pytest.approx(5.999)
    sel = (traj.t >= 3.0 - 1e-9) & (traj.t <= 5.999 + 1e-9)
    assert row['window_samples'] == int(sel.sum())
    assert row['sigma_phi'] == pytest.approx(float(np.std(traj.x[sel, 0])), rel=1e-12)
    assert row['sigma_phi'] == pytest.approx(AMPLITUDE / math.sqrt(2), rel=1e-3)
    assert row['sigma_theta'] == pytest.approx(float(np.std(traj.x[sel, 2])), rel=1e-12)
    assert row['sigma_u_bar'] == pytest.approx(U_AMPLITUDE / math.sqrt(2), rel=1e-3)
    assert row['limit_cycle_amplitude'] == pytest.approx(AMPLITUDE, rel=1e-3)
    assert row['limit_cycle_period'] == pytest.approx(PERIOD, rel=1e-3)
    # F_hat = FC sign(phi_dot): two steps of 2 FC per period
    assert row['f_hat_total_variation_per_s'] == pytest.approx(4 * FC / PERIOD, rel=0.01)
    assert row['latency_p99_us'] is None          # lockstep: stamps are sim time
    assert any('lockstep' in u for u in row['unknowns'])
    assert row['faults'] == 0 and row['fault_reasons'] == []
    assert row['timing']['misses'] == 0 and row['timing']['node'] == '/simulator'
    assert row['paper'] == {'sigma_phi': 0.086, 'sigma_theta': 0.020, 'sigma_u_bar': 0.11}
    assert row['ratio_to_paper']['sigma_phi'] == pytest.approx(row['sigma_phi'] / 0.086)


def test_explicit_window_and_settle(make_bag: Callable[..., Path],
                                    capsys: pytest.CaptureFixture[str]) -> None:
    traj = default_trajectory()
    path = str(make_bag('known'))
    [row] = _json(capsys, path, '--window', '2:4')
    assert (row['window_start'], row['window_end'], row['window_explicit']) == (2.0, 4.0, True)
    sel = (traj.t >= 2.0 - 1e-9) & (traj.t <= 4.0 + 1e-9)
    assert row['sigma_phi'] == pytest.approx(float(np.std(traj.x[sel, 0])))
    [row] = _json(capsys, path, '--window', '0.5:')          # includes 'waiting' samples
    assert row['window_end'] == pytest.approx(5.999)
    assert any('not balancing' in u for u in row['unknowns'])
    [row] = _json(capsys, path, '--settle', '1')
    assert row['window_start'] == pytest.approx(2.0)


def test_mcap_and_sqlite3_give_the_same_row(make_bag: Callable[..., Path],
                                           capsys: pytest.CaptureFixture[str]) -> None:
    a, b = _json(capsys, str(make_bag('known')),
                 str(make_bag('sqlite3', storage='sqlite3')))
    assert (a['storage'], b['storage']) == ('mcap', 'sqlite3')
    for key in KEYS | {'f_hat_total_variation_per_s', 'window_samples'}:
        assert a[key] == b[key], key


def test_realtime_latency_and_drops(make_bag: Callable[..., Path]) -> None:
    lat = 200_000 + (np.arange(6000) % 100) * 1_000        # 200..299 us
    run = load_run(make_bag('rt', mode='realtime', latency_ns=lat,
                            drop={'friction_estimate': [4000, 4001]}))
    row = analyze_run(run)
    assert row['mode'] == 'realtime'
    assert row['latency_p50_us'] == pytest.approx(np.percentile(lat / 1000, 50))
    assert row['latency_p99_us'] == pytest.approx(np.percentile(lat / 1000, 99))
    assert row['latency_max_us'] == pytest.approx(299.0)
    assert row['latency_by_topic']['state']['p99_us'] < row['latency_p99_us']
    assert row['dropped'] == 2
    assert row['dropped_by_topic']['/friction_estimate'] == 2
    assert any('F_hat is missing' in u for u in row['unknowns'])


def test_faults_and_reasons(make_bag: Callable[..., Path]) -> None:
    traj = synthetic_trajectory(fault_at=4500)
    run = load_run(make_bag('fault', traj, fault_reason='|theta| = 0.71 rad > theta_limit'))
    row = analyze_run(run, settle=1.0)
    assert row['faults'] == 1
    assert row['fault_reasons'] == ['|theta| = 0.71 rad > theta_limit']
    assert row['window_end'] == pytest.approx(4.499)       # balancing ended at the fault


def test_bag_without_run_info_still_analyses(make_bag: Callable[..., Path],
                                            capsys: pytest.CaptureFixture[str]) -> None:
    [row] = _json(capsys, str(make_bag('ns_plain', namespace='/rig1', run_info=None)))
    assert row['compensator'] is None and row['paper'] is None
    assert row['run_info'] is False and row['namespace'] == '/rig1'
    assert row['sigma_phi'] == pytest.approx(AMPLITUDE / math.sqrt(2), rel=1e-3)
    assert any('no run_info' in u for u in row['unknowns'])


def test_text_output(make_bag: Callable[..., Path], capsys: pytest.CaptureFixture[str]) -> None:
    path = make_bag('known')
    assert furuta('analyze', str(path), str(path)) == 0
    out = capsys.readouterr().out
    assert 'sigma_phi 0.07071 rad' in out and 'limit cycle of phi: amplitude 0.1 rad' in out
    assert 'paper 0.086 0.02 0.11' in out and 'supervisor faults: 0' in out
    assert 'sigma_theta' in out.splitlines()[-3]             # the summary table


@pytest.mark.parametrize('case', ['not_a_bag', 'missing_topic', 'empty_window',
                                  'never_balanced'])
def test_bad_input_is_a_clear_error(tmp_path: Path, make_bag: Callable[..., Path],
                                    capsys: pytest.CaptureFixture[str], case: str) -> None:
    args: list[str]
    if case == 'not_a_bag':
        (tmp_path / 'junk').mkdir()
        args, expect = [str(tmp_path / 'junk')], 'is not a rosbag2 bag'
    elif case == 'missing_topic':
        args = [str(make_bag('nostate', synthetic_trajectory(n=500), omit_topics=('state',)))]
        expect = 'lacks the needed topics /state, /linear_control'
    elif case == 'empty_window':
        args = [str(make_bag('known')), '--window', '50:60']
        expect = 'holds 0 samples'
    else:
        args = [str(make_bag('nb', synthetic_trajectory(n=1500, balance_from=1500)))]
        expect = 'never balanced'
    assert furuta('analyze', *args) == 2
    err = capsys.readouterr().err
    assert err.startswith('furuta analyze: ') and expect in err, err


def test_a_run_that_never_balanced_still_reports_faults_and_drops(
        make_bag: Callable[..., Path], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    traj = synthetic_trajectory(n=1500, balance_from=1500, fault_at=700)
    bag = make_bag('faulted', traj, fault_reason='state stale', drop={'command': [100]})
    assert furuta('analyze', str(bag), '--json', '--plots', str(tmp_path)) == 2
    captured = capsys.readouterr()
    [row] = json.loads(captured.out)
    assert row['error'] == 'the run never balanced: no balancing window'
    assert row['sigma_phi'] is None and row['window_start'] is None
    assert (row['faults'], row['fault_reasons'], row['dropped']) == (1, ['state stale'], 1)
    assert 'never balanced' in captured.err
    assert (tmp_path / 'faulted.png').stat().st_size > 10_000
    with pytest.raises(InputError, match='never balanced'):
        analyze_run(load_run(bag))                 # the library call raises


def test_one_bad_bag_does_not_hide_the_others(make_bag: Callable[..., Path], tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    good = make_bag('known')
    assert furuta('analyze', str(good), str(tmp_path / 'nope'), '--json') == 2
    captured = capsys.readouterr()
    assert [r['label'] for r in json.loads(captured.out)] == ['known']
    assert 'no such file' in captured.err


def test_window_syntax() -> None:
    assert parse_window('1:2.5') == (1.0, 2.5)
    assert parse_window(':3') == (None, 3.0)
    assert parse_window('4:') == (4.0, None)
    for bad in ('3', '2:1', 'a:b', 'nan:1'):
        with pytest.raises(ValueError):
            parse_window(bad)
    with pytest.raises(SystemExit):
        furuta('analyze', 'x', '--window', '5:1')


def test_window_outside_the_run_names_the_span(make_bag: Callable[..., Path]) -> None:
    run = load_run(make_bag('known'))
    with pytest.raises(InputError, match=r'span 0\.\.5\.999 s'):
        analyze_run(run, window=(10.0, None))


def test_plots(make_bag: Callable[..., Path], tmp_path: Path,
               capsys: pytest.CaptureFixture[str]) -> None:
    bags = [make_bag('known'), make_bag('ns_plain', namespace='/rig1', run_info=None)]
    plots = tmp_path / 'plots'
    rows = _json(capsys, *map(str, bags), '--plots', str(plots))
    files = sorted(p.name for p in plots.iterdir())
    assert files == ['compare.png', 'known.png', 'ns_plain.png']
    for f in plots.iterdir():
        data = f.read_bytes()
        assert data[:8] == PNG and len(data) > 20_000, f
    assert rows[0]['plots'] == {'figure': str(plots / 'known.png'),
                                'compare': str(plots / 'compare.png')}
