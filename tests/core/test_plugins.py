"""Compensator plugins (furuta_core.plugins): entry-point discovery, declared parameters,
parameter files, and containment of plugins that raise, return NaN or do not import.

The example plugin (examples/furuta_viscous_compensator) is installed by ``make setup``;
the misbehaving ones live in tests/plugin_site and are put on sys.path by a fixture.
"""

from __future__ import annotations

import math
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from furuta_core.closed_loop import STATE_CODES, ClosedLoop, resolve_all
from furuta_core.compensators import (
    ContainedCompensator,
    CoulombCompensator,
    compensator_from_params,
)
from furuta_core.design import gain_from_params
from furuta_core.errors import InputError, ParameterError
from furuta_core.params import (
    BUILTIN_NODE_SPECS,
    NODE_SPECS,
    check_params_file,
    paper_defaults,
    params_markdown,
    resolve,
)
from furuta_core.plugins import (
    BUILTINS,
    GROUP,
    PluginError,
    Registry,
    check_method,
    discover,
    registry,
)
from furuta_core.supervisor import SupervisorState

EXAMPLE = 'viscous_coulomb'




def _build(method: str, **own: object) -> object:
    values = resolve('friction_compensator', {'method': method, **own})
    return compensator_from_params(values, np.asarray(gain_from_params(values)))


# --- discovery ----------------------------------------------------------------------------

def test_builtins_are_registered_as_entry_points_of_furuta_core() -> None:
    eps = {ep.name: ep for ep in metadata.entry_points(group=GROUP)}
    for name, value in BUILTINS.items():
        assert eps[name].value == value
        c = registry().compensators[name]
        assert c.builtin and c.parameters == ()
    assert registry().names()[:5] == tuple(BUILTINS)


def test_the_example_plugin_is_installed_and_declares_prefixed_parameters() -> None:
    c = check_method(EXAMPLE)
    assert not c.builtin
    assert c.distribution == 'furuta-viscous-compensator' and c.version == '0.1.0'
    names = {s.name for s in c.parameters}
    assert names == {f'{EXAMPLE}.fc', f'{EXAMPLE}.viscous', f'{EXAMPLE}.delta_v'}
    specs = {s.name: s for s in NODE_SPECS['friction_compensator']}
    assert names <= specs.keys()
    assert EXAMPLE in specs['method'].choices
    assert specs[f'{EXAMPLE}.viscous'].unit == 'V s/rad'
    assert specs[f'{EXAMPLE}.viscous'].high == 10.0
    assert paper_defaults()['friction_compensator'][f'{EXAMPLE}.fc'] == 0.21
    # the README documents the built-in specs only; `furuta params` lists the plugins too
    assert f'{EXAMPLE}.fc' not in params_markdown()
    assert f'`{EXAMPLE}.fc`' in params_markdown(plugins=True)
    assert {s.name for s in BUILTIN_NODE_SPECS['friction_compensator']}.isdisjoint(names)


def test_builtins_are_built_unwrapped_and_unchanged() -> None:
    c = _build('coulomb')
    assert type(c) is CoulombCompensator
    assert c.step([0.0, 1.0, 0.0, 0.0], 0.0) == 0.21


def test_the_example_plugin_computes_viscous_plus_coulomb() -> None:
    c = _build(EXAMPLE, **{f'{EXAMPLE}.viscous': 0.5, f'{EXAMPLE}.fc': 0.3})
    assert isinstance(c, ContainedCompensator) and c.name == EXAMPLE and c.version == '0.1.0'
    assert c.step([0.0, 1.0, 0.0, 0.0], 0.0) == 0.3 + 0.5 * 1.0
    assert c.step([0.0, -0.025, 0.0, 0.0], 0.0) == 0.3 * -0.025 / 0.05 + 0.5 * -0.025
    assert c.observer_state is None
    with pytest.raises(InputError):   # inputs are checked as for the built-ins
        c.step([0.0, math.nan, 0.0, 0.0], 0.0)
    assert c.failures == 0


def test_plugin_parameters_are_validated_like_the_builtins() -> None:
    with pytest.raises(ParameterError, match=r'viscous_coulomb.viscous.*\[0, 10\]'):
        resolve('friction_compensator', {f'{EXAMPLE}.viscous': 20.0})
    with pytest.raises(ParameterError, match='must be a number'):
        resolve('friction_compensator', {f'{EXAMPLE}.fc': 'high'})


def test_unknown_method_is_refused_naming_the_registered_ones() -> None:
    with pytest.raises(ParameterError, match="'nope'.*'lugre_feedback'.*'viscous_coulomb'"):
        resolve('friction_compensator', {'method': 'nope'})
    with pytest.raises(PluginError, match="unknown compensator 'nope'.*viscous_coulomb"):
        check_method('nope')
    with pytest.raises(PluginError, match="unknown compensator 'nope'"):
        compensator_from_params({**resolve('friction_compensator'), 'method': 'nope'},
                                [0.0] * 4)


def test_parameter_files_accept_plugin_keys_and_refuse_unknown_ones(tmp_path: Path) -> None:
    good = tmp_path / 'good.yaml'
    good.write_text('friction_compensator:\n  ros__parameters:\n    method: viscous_coulomb\n'
                    '    viscous_coulomb:\n      viscous: 0.1\n      fc: 0.2\n')
    check_params_file(good)
    for text, named in [
            ('    viscous_coulomb:\n      viscus: 0.1\n',
             ("'viscous_coulomb.viscus'", "did you mean 'viscous_coulomb.viscous'")),
            ('    viscous_coulomb:\n      viscous: 20.0\n',
             ("'viscous_coulomb.viscous'", '[0, 10]')),
            ('    viscous_coulomb:\n      viscous: 1\n', ('needs a decimal point',)),
            ('    method: nope\n', ("'nope'", 'viscous_coulomb'))]:
        bad = tmp_path / 'bad.yaml'
        bad.write_text('friction_compensator:\n  ros__parameters:\n' + text)
        with pytest.raises(ParameterError) as refused:
            check_params_file(bad)
        for part in named:
            assert part in str(refused.value)


def test_the_closed_loop_runs_a_plugin() -> None:
    traj = ClosedLoop(resolve_all({'friction_compensator': {'method': EXAMPLE}})).run(1.0)
    assert traj.meta['compensator'] == EXAMPLE
    assert traj.meta['plugin']['errors'] == 0
    balancing = traj.supervisor == STATE_CODES[SupervisorState.BALANCING]
    assert balancing[-1]
    assert np.all(np.isfinite(traj.u))
    # F_hat is the plugin's: Coulomb + viscous at the measured phi_dot
    k = int(np.argmax(np.abs(traj.x[:, 1]) > 0.05))
    v = traj.x[k, 1]
    assert traj.f_hat[k] == pytest.approx(math.copysign(0.21, v) + 0.02 * v, abs=1e-12)


# --- plugins that misbehave -----------------------------------------------------------------

def test_a_plugin_that_fails_to_import_is_reported_by_its_entry_point_name(
        test_plugins: Registry) -> None:
    reason = test_plugins.broken['test_broken_import']
    assert 'test_broken_import' in reason and 'furuta_test_broken:Anything' in reason
    assert "ModuleNotFoundError: No module named 'furuta_no_such_module'" in reason
    assert '\n' not in reason and 'Traceback' not in reason
    # the others still load
    assert 'test_raises_step' in test_plugins.compensators
    with pytest.raises(PluginError, match='failed to import'):
        _build('test_broken_import')
    with pytest.raises(PluginError, match='failed to import'):
        check_method('test_broken_import')


def test_parameter_of_a_plugin_that_did_not_load_is_refused_with_the_reason(
        test_plugins: Registry, tmp_path: Path) -> None:
    path = tmp_path / 'p.yaml'
    path.write_text('friction_compensator:\n  ros__parameters:\n    test_broken_import:\n'
                    '      gain: 1.0\n')
    with pytest.raises(ParameterError, match="no parameter 'test_broken_import.gain'.*"
                       'failed to import'):
        check_params_file(path)


def test_invalid_declarations_and_reserved_names_are_refused(test_plugins: Registry) -> None:
    assert "default of 'gain' is refused" in test_plugins.broken['test_bad_default']
    assert "the name is taken by the node's own parameters" in test_plugins.broken['model']
    assert 'model' not in test_plugins.compensators
    assert 'model' not in test_plugins.names()   # never offered as a method
    with pytest.raises(PluginError, match='the name is taken'):
        check_method('model')


def test_a_plugin_that_raises_in_construction_is_refused_naming_it(
        test_plugins: Registry) -> None:
    with pytest.raises(PluginError, match=r"compensator 'test_raises_build' \(furuta_test_"
                       r'plugins:RaisesInBuild from furuta-test-plugins 0.0.1\) could not be '
                       'built: RuntimeError: cannot build'):
        _build('test_raises_build')


def test_a_plugin_that_raises_in_step_is_contained_and_counted(test_plugins: Registry) -> None:
    c = _build('test_raises_step', **{'test_raises_step.from_sample': 2})
    assert isinstance(c, ContainedCompensator)
    x = [0.0, 0.1, 0.01, 0.0]
    assert [c.step(x, 0.2) for _ in range(4)] == [0.1, 0.1, 0.0, 0.0]
    assert (c.errors, c.non_finite) == (2, 0)
    assert 'test_raises_step.step raised ZeroDivisionError: step fails on purpose' \
        == c.last_error
    c.reset()
    assert c.step(x, 0.2) == 0.1


def test_a_plugin_that_returns_nan_or_inf_is_contained_and_counted(
        test_plugins: Registry) -> None:
    c = _build('test_non_finite')
    out = [c.step([0.0, 0.0, 0.0, 0.0], 0.0) for _ in range(8)]
    assert out == [0.0, 0.0, 0.0, 0.05] * 2
    assert (c.errors, c.non_finite) == (0, 6)
    assert c.last_error == 'test_non_finite.step returned -inf'


def test_the_actuator_never_sees_nan_from_a_plugin(test_plugins: Registry) -> None:
    for method in ('test_non_finite', 'test_raises_step'):
        traj = ClosedLoop(resolve_all({'friction_compensator': {'method': method}})).run(1.0)
        assert np.all(np.isfinite(traj.u)) and np.all(np.isfinite(traj.f_hat))
        balancing = traj.supervisor == STATE_CODES[SupervisorState.BALANCING]
        assert balancing[-1]
        bad = traj.f_hat == 0.0
        # a contained sample commands the linear control alone
        np.testing.assert_array_equal(traj.u[balancing & bad],
                                      np.clip(traj.u_bar[balancing & bad], -10.0, 10.0))
        meta = traj.meta['plugin']
        assert meta['errors'] + meta['non_finite'] >= 0.7 * len(traj.t)


def test_a_name_registered_twice_is_refused_and_builtins_cannot_be_shadowed() -> None:
    eps = [metadata.EntryPoint('twice', 'a:B', GROUP), metadata.EntryPoint('twice', 'c:D', GROUP),
           metadata.EntryPoint('lugre', 'evil:Lugre', GROUP),
           metadata.EntryPoint('bad-name', 'a:B', GROUP)]
    reg = discover(eps)
    assert 'registered 2 times' in reg.broken['twice']
    assert reg.compensators['lugre'].entry_point == BUILTINS['lugre']
    assert any('evil:Lugre' in n and 'ignored' in n for n in reg.notes)
    assert 'the name is not allowed' in reg.broken['bad-name']
    # the built-ins are there without their entry points too (an uninstalled source tree)
    assert set(BUILTINS) <= set(reg.compensators)


def test_discovery_imports_neither_the_design_code_nor_python_control() -> None:
    # every node process reads the specs (paper_defaults): discovering the plugins must
    # not add scipy.signal and python-control to a simulator's or a recorder's start
    code = ('import sys; from furuta_core.params import paper_defaults; paper_defaults(); '
            "print(sorted(m for m in ('control', 'furuta_core.design', "
            "'furuta_viscous_compensator') if m in sys.modules))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120, check=True).stdout
    assert out.strip() == "['furuta_viscous_compensator']"
