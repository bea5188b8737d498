"""Compensator plugins on the command line: every option that names a method takes a
plugin; an unknown or unusable one is refused before anything starts (exit 2, one line)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from furuta_bringup.cli import main

SITE = Path(__file__).resolve().parent / 'plugin_site'


def _refused(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """furuta ARGS exits 2 with one line on stderr (in this process, as test_cli does)."""
    assert main(args) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines()
             if line.strip() and not line.startswith('ROS_DOMAIN_ID')]
    assert len(lines) == 1 and 'Traceback' not in err, err
    return lines[0]


@pytest.mark.parametrize('args', [
    ['run', '--compensator', 'nope', '--duration', '1'],
    ['simulate', '--compensator', 'nope', '--duration', '1'],
    ['paper', '--methods', 'coulomb', 'nope', '--duration', '1'],
    ['sweep', 'robustness', '--methods', 'nope'],
    ['bench', '--compensator', 'nope'],
])
def test_an_unknown_method_is_refused_before_anything_starts(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str],
        args: list[str]) -> None:
    monkeypatch.chdir(tmp_path)
    line = _refused(args, capsys)
    assert "unknown compensator 'nope'" in line and "'viscous_coulomb'" in line
    assert not any(tmp_path.iterdir())   # nothing ran, nothing was written


@pytest.mark.parametrize('method, reason', [
    ('test_broken_import', 'entry point test_broken_import = furuta_test_broken:Anything'),
    ('test_bad_default', "the default of 'gain' is refused"),
    ('test_raises_build', 'could not be built: RuntimeError: cannot build'),
])
def test_an_unusable_plugin_is_refused_with_its_reason(
        test_plugins: None, capsys: pytest.CaptureFixture[str], method: str,
        reason: str) -> None:
    assert reason in _refused(['run', '--compensator', method], capsys)


def test_a_node_whose_plugin_cannot_be_built_exits_2_naming_it(tmp_path: Path) -> None:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(p for p in (str(SITE), env.get('PYTHONPATH')) if p)
    proc = subprocess.run([sys.executable, '-m', 'furuta_friction.compensator_node',
                           '--ros-args', '-p', 'method:=test_raises_build'], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith('error:')]
    assert len(errors) == 1
    assert "compensator 'test_raises_build'" in errors[0]
    assert 'RuntimeError: cannot build' in errors[0]


def test_furuta_params_lists_plugins_their_parameters_and_the_unusable_ones(
        test_plugins: None, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['params']) == 0
    out, err = capsys.readouterr()
    assert '| `viscous_coulomb.viscous` | `0.02` | [0, 10] | V s/rad | yes |' in out
    assert '| `test_raises_step.from_sample` | `0` | [0, 1000000] |' in out
    assert "'viscous_coulomb'" in out.split('| `method` |', 1)[1].split('\n', 1)[0]
    assert '| `viscous_coulomb` | 0.1.0 | furuta-viscous-compensator |' in out
    assert "| `test_broken_import` | - | - | - | not usable: compensator plugin " \
           "'test_broken_import'" in out
    assert 'Traceback' not in out + err


def test_furuta_simulate_runs_a_plugin(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['simulate', '--compensator', 'viscous_coulomb', '--duration', '3',
                 '--settle', '1', '--json']) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r['compensator'] for r in rows] == ['viscous_coulomb']
    assert rows[0]['sigma_phi'] > 0.0


def test_run_info_records_the_plugin_name_version_and_parameters() -> None:
    from furuta_bringup.graph import RunOptions, run_info

    info = json.loads(run_info(RunOptions(
        compensator='viscous_coulomb',
        sets={'friction_compensator': {'viscous_coulomb.viscous': 0.3}})))
    assert info['compensator'] == 'viscous_coulomb'
    assert info['compensator_plugin'] == {
        'name': 'viscous_coulomb', 'version': '0.1.0',
        'distribution': 'furuta-viscous-compensator',
        'entry_point': 'furuta_viscous_compensator:ViscousCoulombCompensator',
        'builtin': False,
        'parameters': {'viscous_coulomb.fc': 0.21, 'viscous_coulomb.viscous': 0.3,
                       'viscous_coulomb.delta_v': 0.05}}
    assert info['parameters']['friction_compensator']['viscous_coulomb.viscous'] == 0.3
    builtin = json.loads(run_info(RunOptions(compensator='lugre')))['compensator_plugin']
    assert builtin['builtin'] and builtin['distribution'] == 'furuta-core'
