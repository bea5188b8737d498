"""Configurations that cannot be built: refused at run time with the reason, exit 2 at start."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Mapping

import pytest
from rclpy.parameter import Parameter

from furuta_core.compensators import Compensator
from furuta_core.params import ParamValue
from furuta_friction.compensator_node import FrictionCompensatorNode, build_compensator

from .conftest import Harness

#: in the documented ranges one by one; together they make G(s) of (14) identically 0
DEGENERATE = [('lugre.K', [0.0, 0.0, 0.0, 0.0]), ('lugre.sigma1', 0.0),
              ('method', 'lugre_feedback')]


def test_degenerate_lugre_sequence_is_refused_and_the_node_lives(harness: Harness) -> None:
    node = harness.add(FrictionCompensatorNode)
    results = [node.set_parameters([Parameter(name, value=value)])[0]
               for name, value in DEGENERATE]
    assert results[0].successful and results[1].successful   # method 'none' needs no K
    assert not results[2].successful
    assert 'identically 0' in results[2].reason
    assert node.compensator.name == 'none'
    assert node.get_parameter('method').value == 'none'
    # still configurable afterwards: a usable K makes the same method acceptable
    assert node.set_parameters([Parameter('lugre.K', Parameter.Type.DOUBLE_ARRAY, [])]
                               )[0].successful
    assert node.set_parameters([Parameter('lugre.sigma1', value=1.5)])[0].successful
    assert node.set_parameters([Parameter('method', value='lugre_feedback')])[0].successful
    assert node.compensator.name == 'lugre_feedback'


def test_any_exception_from_build_is_a_refusal(harness: Harness) -> None:
    def fragile(values: Mapping[str, ParamValue]) -> Compensator:
        if values['method'] == 'coulomb':
            raise ValueError('Coefficient array is empty')
        return build_compensator(values)

    node = harness.add(FrictionCompensatorNode, make_compensator=fragile)
    result = node.set_parameters([Parameter('method', value='coulomb')])[0]
    assert not result.successful
    assert 'ValueError: Coefficient array is empty' in result.reason
    assert node.compensator.name == 'none'
    assert node.set_parameters([Parameter('method', value='stiction')])[0].successful


@pytest.mark.parametrize('ros_args', [
    ['-p', 'lugre.K:=[0.0,0.0,0.0,0.0]', '-p', 'lugre.sigma1:=0.0',
     '-p', 'method:=lugre_feedback'],
    ['-p', 'lugre.sigma1:=0.0', '-p', 'method:=lugre_feedback'],
])
def test_degenerate_values_at_start_exit_2_with_one_line(ros_args: list[str]) -> None:
    proc = subprocess.run([sys.executable, '-m', 'furuta_friction.compensator_node',
                           '--ros-args', *ros_args], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    # the designed (robust) K refuses sigma1 = 0 itself; an explicit K = 0 fails the SPR check
    assert lines[0].startswith('error: ')
    assert 'sigma1' in lines[0] or 'identically 0' in lines[0], lines[0]
    assert 'Traceback' not in proc.stderr + proc.stdout
