"""The friction_compensator node with compensator plugins: declared parameters with their
descriptors, run-time switching, refusals, and containment of a plugin's failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter

from furuta_core.compensators import ContainedCompensator, compensator_from_params
from furuta_core.design import gain_from_params
from furuta_core.loop import actuator_command
from furuta_core.params import resolve
from furuta_core.plugins import Registry
from furuta_friction.compensator_node import FrictionCompensatorNode

from .conftest import Harness
from .test_nodes import PERIOD_NS, Wire, joint, past_grid

EXAMPLE = 'viscous_coulomb'




def _drive(harness: Harness, wire: Wire, n: int, seed: int = 1
           ) -> list[tuple[list[float], float, float]]:
    """n balancing samples of random x and u_bar; (x, u_bar, command) of each."""
    t0 = past_grid(harness, n)
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        x = [float(v) for v in rng.normal(0.0, [0.1, 0.3, 0.02, 0.1])]
        u_bar = float(rng.normal(0.0, 0.5))
        stamp = t0 + k * PERIOD_NS
        wire.send('state', joint(stamp, [x[0], x[2]], [x[1], x[3]]))
        msg = wire.send('linear_control', joint(stamp, [], [], [u_bar], 'balancing'),
                        wait_for=stamp)
        assert msg is not None, f'no command for sample {k}'
        out.append((x, u_bar, msg.effort[0]))
    return out


def test_plugin_parameters_are_declared_with_descriptors(harness: Harness) -> None:
    node = harness.add(FrictionCompensatorNode,
                       parameter_overrides=[Parameter('method', value=EXAMPLE)])
    assert isinstance(node.compensator, ContainedCompensator)
    assert node.get_parameter(f'{EXAMPLE}.viscous').value == 0.02
    d = node.describe_parameter(f'{EXAMPLE}.viscous')
    assert 'viscous coefficient b [V s/rad]' == d.description
    assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) \
        == (0.0, 10.0)
    assert EXAMPLE in node.describe_parameter('method').additional_constraints


def test_friction_node_with_the_example_plugin_equals_the_core(harness: Harness) -> None:
    over = {'method': EXAMPLE, f'{EXAMPLE}.viscous': 0.3}
    harness.add(FrictionCompensatorNode,
                parameter_overrides=[Parameter(k, value=v) for k, v in over.items()])
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    values = resolve('friction_compensator', over)
    reference = compensator_from_params(values, np.asarray(gain_from_params(values)))
    for x, u_bar, u in _drive(harness, wire, 30):
        assert u == actuator_command(u_bar, reference.step(x, u_bar), True)


def test_switching_to_a_plugin_at_run_time_and_refusals(harness: Harness,
                                                        test_plugins: Registry) -> None:
    node = harness.add(FrictionCompensatorNode,
                       parameter_overrides=[Parameter('method', value='lugre')])
    assert node.set_parameters([Parameter('method', value=EXAMPLE)])[0].successful
    assert node.compensator.name == EXAMPLE
    assert node.set_parameters([Parameter(f'{EXAMPLE}.fc', value=0.3)])[0].successful
    assert node.compensator.inner.fc == 0.3   # rebuilt with the new value
    refused = {
        'nope': "'nope' is not allowed: one of 'none', 'coulomb'",
        'test_raises_build': 'could not be built: RuntimeError',
        'test_broken_import': 'failed to import: ModuleNotFoundError',
    }
    for method, reason in refused.items():
        result = node.set_parameters([Parameter('method', value=method)])[0]
        assert not result.successful and reason in result.reason, result.reason
    result = node.set_parameters([Parameter(f'{EXAMPLE}.fc', value=20.0)])[0]
    assert not result.successful and 'out of range' in result.reason
    # nothing of a refused change was applied
    assert node.compensator.name == EXAMPLE and node.compensator.inner.fc == 0.3
    assert node.set_parameters([Parameter('method', value='coulomb')])[0].successful
    assert not isinstance(node.compensator, ContainedCompensator)


@pytest.mark.parametrize('method, key', [('test_raises_step', 'plugin_errors'),
                                         ('test_non_finite', 'plugin_non_finite')])
def test_a_failing_plugin_never_reaches_the_actuator(harness: Harness, test_plugins: Registry,
                                                     method: str, key: str) -> None:
    node = harness.add(FrictionCompensatorNode,
                       parameter_overrides=[Parameter('method', value=method)])
    wire = Wire(harness, 'command', ('state', 'linear_control'))
    samples = _drive(harness, wire, 12)
    for _, u_bar, u in samples:
        assert math.isfinite(u)
        # a contained sample commands u_bar alone; the others the plugin's finite F_hat
        assert u in (u_bar, u_bar + 0.05, u_bar + 0.1)
    _, _, values = node._report()
    assert int(values[key]) >= 8      # every raising sample, or 3 of every 4
    assert method in str(values['last_plugin_error'])
    assert values['compensator_version'] == '0.0.1'
