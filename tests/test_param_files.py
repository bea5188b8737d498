"""Parameter files and --set items are checked before anything starts: exit 2, one line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from furuta_core.errors import ParameterError
from furuta_core.params import check_params_file

#: (file name, text, what the one line must name besides the file)
BAD_FILES = [
    ('soon.yaml', 'controller:\n  ros__parameters:\n    arm_hold: "soon"\n',
     ("'controller'", "'arm_hold'", '[0, 10]')),
    ('typo.yaml', 'controller:\n  ros__parameters:\n    arm_holdd: 0.1\n',
     ("'controller'", "'arm_holdd'", "did you mean 'arm_hold'")),
    ('nobody.yaml', 'nobody:\n  ros__parameters:\n    x: 1.0\n',
     ("'nobody'", 'friction_compensator')),
    ('syntax.yaml', 'controller:\n  ros__parameters:\n    arm_hold: [0.1\n',
     ('not valid YAML', 'line 4')),
    ('integer.yaml', '/rig1/controller:\n  ros__parameters:\n    arm_hold: 1\n',
     ("'/rig1/controller'", "'arm_hold'", 'needs a decimal point')),
    ('everyone.yaml', '/**:\n  ros__parameters:\n    arm_hold_typo: 0.1\n',
     ("'/**'", "'arm_hold_typo'")),
]
BAD_SETS = [
    (['--set', 'controller.arm_hold'], ('controller.arm_hold', 'node.param=value')),
    (['--set', 'nobody.x=1'], ("'nobody'", 'controller')),
    (['--set', 'controller.arm_hold=soon'], ("'arm_hold'", '[0, 10]')),
    (['--set', 'controller.arm_holdd=0.1'], ("'arm_holdd'", 'arm_hold')),
]
NODE_MODULES = ('furuta_sim.simulator_node', 'furuta_hw.driver_node',
                'furuta_control.theta_filter_node', 'furuta_control.controller_node',
                'furuta_friction.compensator_node', 'furuta_bringup.recorder_node',
                'furuta_bringup.composed')


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _one_line(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.mark.parametrize('name, text, named', BAD_FILES)
def test_check_refuses_bad_file(tmp_path: Path, name: str, text: str,
                                named: tuple[str, ...]) -> None:
    path = _write(tmp_path, name, text)
    with pytest.raises(ParameterError) as refused:
        check_params_file(path)
    message = str(refused.value)
    assert '\n' not in message and str(path) in message
    for part in named:
        assert part in message


@pytest.mark.parametrize('text, part', [
    ('simulator:\n  ros__parameters:\n    seed: 1.0\n', 'must be an integer'),
    ('simulator:\n  ros__parameters:\n    initial_state: [0, 0.0, 0.1, 0.0]\n',
     'needs a decimal point'),
    ('recorder:\n  ros__parameters:\n    storage: zip\n', "'mcap'"),
    ('controller:\n  ros__parameters:\n    theta_limit: 2.0\n', '[0.01, 0.785]'),
    ('controller:\n  ros__parameters:\n    use_sim_time: 1.0\n', 'true or false'),
    ('controller:\n  params:\n    arm_hold: 0.1\n', 'ros__parameters'),
])
def test_check_refuses_wrong_type_or_range(tmp_path: Path, text: str, part: str) -> None:
    with pytest.raises(ParameterError, match=part.replace('[', r'\[').replace(']', r'\]')):
        check_params_file(_write(tmp_path, 'bad.yaml', text))


def test_check_accepts_namespaces_wildcards_recorder_and_rclpy_parameters(
        tmp_path: Path) -> None:
    check_params_file(_write(tmp_path, 'good.yaml', (
        '/rig1/sub/controller:\n  ros__parameters:\n    arm_hold: 1e-1\n'
        '    use_sim_time: true\n'
        '/rig1/*:\n  ros__parameters:\n    period: 0.001\n'
        '/**:\n  ros__parameters:\n    bag_path: run.bag\n    use_sim_time: false\n'
        '    qos_overrides./state.publisher.depth: 3\n'
        'recorder:\n  ros__parameters:\n    storage: sqlite3\n')))
    repo = Path(__file__).resolve().parents[1] / 'furuta_bringup' / 'config'
    for shipped in repo.glob('*.yaml'):
        check_params_file(shipped)


def test_ros_reads_an_accepted_file_as_checked(tmp_path: Path) -> None:
    """1e-1 (a string to PyYAML) is the double 0.1 to rclpy, as the check assumes."""
    import rclpy

    from furuta_control.controller_node import ControllerNode

    path = _write(tmp_path, 'p.yaml', 'controller:\n  ros__parameters:\n    arm_hold: 1e-1\n')
    check_params_file(path)
    context = rclpy.Context()
    rclpy.init(context=context, args=['x', '--ros-args', '--params-file', str(path)])
    try:
        node = ControllerNode(context=context)
        try:
            assert node.get_parameter('arm_hold').value == pytest.approx(0.1)
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def _furuta(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, '-m', 'furuta_bringup.cli', *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('name, text, named', BAD_FILES)
def test_run_refuses_bad_file_before_starting(tmp_path: Path, name: str, text: str,
                                              named: tuple[str, ...]) -> None:
    path = _write(tmp_path, name, text)
    logs = tmp_path / 'logs'
    line = _one_line(_furuta('run', '--duration', '1', '--params', str(path), '--log-dir',
                             str(logs), cwd=tmp_path))
    assert line.startswith('furuta run: ') and str(path) in line
    for part in named:
        assert part in line
    assert not logs.exists() or not any(logs.iterdir())   # no node process was started


@pytest.mark.parametrize('args, named', BAD_SETS)
def test_run_refuses_bad_set_before_starting(tmp_path: Path, args: list[str],
                                             named: tuple[str, ...]) -> None:
    logs = tmp_path / 'logs'
    line = _one_line(_furuta('run', '--duration', '1', *args, '--log-dir', str(logs),
                             cwd=tmp_path))
    for part in named:
        assert part in line
    assert not logs.exists() or not any(logs.iterdir())


@pytest.mark.parametrize('command', [['bench', '--duration', '3'],
                                     ['paper', '--duration', '1', '--out', 'out']])
def test_bench_and_paper_refuse_bad_file_and_set(tmp_path: Path, command: list[str]) -> None:
    path = _write(tmp_path, *BAD_FILES[0][:2])
    line = _one_line(_furuta(*command, '--params', str(path), cwd=tmp_path))
    assert str(path) in line and "'arm_hold'" in line
    line = _one_line(_furuta(*command, '--set', 'nobody.x=1', cwd=tmp_path))
    assert "'nobody'" in line
    assert not (tmp_path / 'out').exists()


@pytest.mark.parametrize('module', NODE_MODULES)
def test_node_executable_refuses_bad_file(tmp_path: Path, module: str) -> None:
    path = _write(tmp_path, *BAD_FILES[3][:2])   # the YAML syntax error: rclpy's traceback
    proc = subprocess.run([sys.executable, '-m', module, '--ros-args', '--params-file',
                           str(path)], capture_output=True, text=True, timeout=60)
    line = _one_line(proc)
    assert line.startswith('error: ') and str(path) in line and 'line 4' in line
