"""Compensator discovery: every ``method`` is an entry point of the group ``furuta.compensators``.

The ROS-free analogue of pluginlib, read through ``importlib.metadata``: a package
registers a compensator under a name in its packaging metadata, e.g. in pyproject.toml::

    [project.entry-points."furuta.compensators"]
    viscous_coulomb = "furuta_viscous_compensator:ViscousCoulombCompensator"

and ``method: viscous_coulomb`` (``furuta run --compensator viscous_coulomb``) selects
it. The object named implements compensators.CompensatorFactory; its parameters are
declared on the friction_compensator node as ``<name>.<param>``. The five built-ins are
registered the same way by furuta_core's own setup.py (and found without it, when
furuta_core is imported from a source tree that was never installed).

Every plugin's entry point is loaded once per process, at the first use of the registry
(the friction_compensator node's specs, a parameter-file check, building a compensator);
the built-ins' modules only when one is built (they pull in scipy and python-control). One
that fails to import or declares invalid parameters is kept out and reported, with its
entry-point name and the reason in one line, never a traceback: ``registry().broken``,
``furuta params``, and the refusal of ``method`` set to it.
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cache
from importlib import metadata
from typing import TYPE_CHECKING, Any

from .compensator_api import (
    Compensator,
    CompensatorContext,
    CompensatorParameter,
    ContainedCompensator,
)
from .errors import FurutaError, ParameterError
from .params import COMPENSATOR, ParamSpec, ParamValue

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

__all__ = ['GROUP', 'BUILTINS', 'PluginError', 'RegisteredCompensator', 'Registry',
           'check_method', 'discover', 'refresh', 'registry']

#: The entry-point group compensators are registered in.
GROUP = 'furuta.compensators'

#: The built-in methods, in the paper's order, and the objects they name.
BUILTINS = {
    'none': 'furuta_core.compensators:NoCompensator',
    'coulomb': 'furuta_core.compensators:CoulombCompensator',
    'stiction': 'furuta_core.compensators:StictionCompensator',
    'lugre': 'furuta_core.compensators:LuGreObserver',
    'lugre_feedback': 'furuta_core.compensators:LuGreFeedbackObserver',
}

_NAME = re.compile(r'[a-z][a-z0-9_]*')
_PARAM = re.compile(r'[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*')
_KINDS = ('bool', 'int', 'float', 'str', 'float_array')
#: names a plugin may not take: the friction_compensator node's own parameters and groups
#: (a plugin's parameters would collide with them), and what rclpy declares itself
_RESERVED = ({s.name.split('.', 1)[0] for s in COMPENSATOR}
             | {'use_sim_time', 'qos_overrides', 'start_type_description_service'})


class PluginError(ParameterError):
    """A compensator plugin cannot be used: unknown, not loadable, or failed to build."""


@dataclass(frozen=True)
class RegisteredCompensator:
    """One usable ``method``: its entry point, where it comes from and what it declares.

    parameters: its own ParamSpecs, named ``<name>.<param>`` (empty for the built-ins);
    defaults: their default values by those names.
    """

    name: str
    entry_point: str
    distribution: str
    version: str
    builtin: bool
    factory: Any     # None for a built-in: imported when first built (design pulls scipy)
    parameters: tuple[ParamSpec, ...] = ()
    defaults: Mapping[str, ParamValue] = field(default_factory=dict)

    def own(self, values: Mapping[str, Any]) -> dict[str, ParamValue]:
        """Its parameters out of the node's ``values``, by their short names."""
        cut = len(self.name) + 1
        return {s.name[cut:]: values.get(s.name, self.defaults[s.name])
                for s in self.parameters}

    def build(self, values: Mapping[str, Any],
              gain_L: Sequence[float] | NDArray[np.float64]) -> Compensator:
        """A new compensator from the node's ``values`` (a plugin's: contained).

        PluginError naming the plugin if it raises anything but a FurutaError or returns
        something without step/reset.
        """
        context = CompensatorContext(values=values, gain_L=gain_L)
        if self.builtin:
            module, attr = self.entry_point.split(':')
            factory = getattr(importlib.import_module(module), attr)
            built: Compensator = factory.from_params({}, context)
            return built
        try:
            inner = self.factory.from_params(self.own(values), context)
        except FurutaError:
            raise
        except Exception as exc:  # noqa: BLE001 - any failure to build is a refusal
            raise PluginError(f'compensator {self.name!r} ({self.origin()}) could not be '
                              f'built: {type(exc).__name__}: {exc}') from exc
        missing = [a for a in ('step', 'reset') if not callable(getattr(inner, a, None))]
        if missing:
            raise PluginError(f'compensator {self.name!r} ({self.origin()}): from_params '
                              f'returned {type(inner).__name__}, which has no '
                              f'{" or ".join(missing)}()')
        return ContainedCompensator(inner, self.name, self.version)

    def origin(self) -> str:
        """Where it comes from, for messages: entry point, distribution and version."""
        return f'{self.entry_point} from {self.distribution} {self.version}'

    def describe(self, values: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """JSON-ready: name, version, distribution, entry point, and its own parameter values
        (``values``: the node's; default: the declared defaults). What a bag records."""
        own = self.own(values or {})
        return {'name': self.name, 'version': self.version,
                'distribution': self.distribution, 'entry_point': self.entry_point,
                'builtin': self.builtin,
                'parameters': {f'{self.name}.{k}': v for k, v in own.items()}}


@dataclass(frozen=True)
class Registry:
    """Every registered compensator: the usable ones and, with the reason, the others."""

    compensators: Mapping[str, RegisteredCompensator]
    broken: Mapping[str, str] = field(default_factory=dict)
    notes: tuple[str, ...] = ()

    def names(self) -> tuple[str, ...]:
        """Every registered name (unusable ones too, unless the name itself is not allowed):
        the built-ins first, then the rest."""
        others = sorted({n for n in (*self.compensators, *self.broken)
                         if n not in BUILTINS and _NAME.fullmatch(n) and n not in _RESERVED})
        return (*(n for n in BUILTINS if n in self.compensators), *others)

    def get(self, name: str) -> RegisteredCompensator:
        """The compensator registered as ``name``; PluginError saying why it cannot be."""
        found = self.compensators.get(name)
        if found is not None:
            return found
        if name in self.broken:
            raise PluginError(self.broken[name])
        names = ', '.join(repr(n) for n in self.names())
        raise PluginError(f'unknown compensator {name!r}: the registered ones are {names} '
                          f'(entry-point group {GROUP}; docs/compensators.md)')

    def specs(self) -> tuple[ParamSpec, ...]:
        """The parameters every plugin declares, by their node names."""
        return tuple(s for c in self.compensators.values() for s in c.parameters)

    def defaults(self) -> dict[str, ParamValue]:
        """Their defaults."""
        return {k: v for c in self.compensators.values() for k, v in c.defaults.items()}


def _dist(ep: metadata.EntryPoint) -> tuple[str, str]:
    dist = getattr(ep, 'dist', None)
    if dist is None:
        return 'unknown distribution', 'unknown'
    try:
        return str(dist.metadata['Name'] or dist.name), str(dist.version)
    except Exception:  # noqa: BLE001 - broken metadata: still usable
        return 'unknown distribution', 'unknown'


def _builtin_fallback(name: str) -> RegisteredCompensator:
    """A built-in without its entry point (furuta_core imported from an uninstalled tree)."""
    from . import __version__

    return RegisteredCompensator(name, BUILTINS[name], 'furuta_core', __version__, True, None)


def _declared(name: str, factory: Any) -> tuple[tuple[ParamSpec, ...], dict[str, ParamValue]]:
    """A plugin's parameters as node specs and defaults; ValueError with the reason."""
    if not callable(getattr(factory, 'from_params', None)):
        raise ValueError(f'{factory!r:.80} has no from_params(params, context)')
    declared = getattr(factory, 'parameters', ())
    if isinstance(declared, (str, bytes)) or not isinstance(declared, Iterable):
        raise ValueError(f'parameters must be a sequence of CompensatorParameter, got '
                         f'{declared!r:.80}')
    specs: list[ParamSpec] = []
    defaults: dict[str, ParamValue] = {}
    for p in declared:
        if not isinstance(p, CompensatorParameter):
            raise ValueError(f'parameters must be CompensatorParameter objects, got {p!r:.80}')
        if not isinstance(p.name, str) or not _PARAM.fullmatch(p.name):
            raise ValueError(f'parameter name {p.name!r} is not allowed: letters, digits '
                             "and '_', dot-separated, not starting with a digit")
        if p.kind not in _KINDS:
            raise ValueError(f'parameter {p.name!r}: kind {p.kind!r} is not one of {_KINDS}')
        spec = p.spec(name)
        if spec.name in defaults:
            raise ValueError(f'parameter {p.name!r} is declared twice')
        try:
            defaults[spec.name] = spec.validate(p.default)
        except ParameterError as exc:
            raise ValueError(f'the default of {p.name!r} is refused: {exc}') from None
        if isinstance(p.default, int) and not isinstance(p.default, bool) \
                and p.kind in ('float', 'float_array'):
            raise ValueError(f'the default of {p.name!r} must be a float (e.g. '
                             f'{float(p.default)!r}), not the integer {p.default!r}')
        specs.append(replace(spec, default=defaults[spec.name]))
    return tuple(specs), defaults


def _load(ep: metadata.EntryPoint) -> RegisteredCompensator:
    """Load one plugin entry point; PluginError with its name and the reason, one line."""
    dist, version = _dist(ep)
    where = f'compensator plugin {ep.name!r} (entry point {ep.name} = {ep.value} in group ' \
            f'{GROUP}, from {dist} {version})'
    if not _NAME.fullmatch(ep.name):
        raise PluginError(f'{where}: the name is not allowed: lower-case letters, digits '
                          "and '_', starting with a letter")
    if ep.name in _RESERVED:
        raise PluginError(f"{where}: the name is taken by the node's own parameters "
                          f'({", ".join(sorted(_RESERVED))})')
    try:
        factory = ep.load()
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - reported, never a traceback
        text = str(exc).splitlines()[0] if str(exc) else ''
        raise PluginError(f'{where} failed to import: {type(exc).__name__}: {text}'
                          ) from None
    try:
        specs, defaults = _declared(ep.name, factory)
    except ValueError as exc:
        raise PluginError(f'{where}: {exc}') from None
    return RegisteredCompensator(ep.name, ep.value, dist, version, False, factory,
                                 specs, defaults)


def discover(entry_points: Iterable[metadata.EntryPoint]) -> Registry:
    """The registry of ``entry_points`` (of the group GROUP).

    A built-in name keeps furuta_core's own object (another registration of it is
    ignored, with a note); a name registered twice with different objects is refused,
    since which one runs would depend on the installation order.
    """
    by_name: dict[str, list[metadata.EntryPoint]] = {}
    for ep in entry_points:
        if all(ep.value != other.value for other in by_name.get(ep.name, [])):
            by_name.setdefault(ep.name, []).append(ep)
    found: dict[str, RegisteredCompensator] = {}
    broken: dict[str, str] = {}
    notes: list[str] = []
    for name, value in BUILTINS.items():
        eps = by_name.pop(name, [])
        own = [ep for ep in eps if ep.value == value]
        for ep in eps:
            if ep.value != value:
                notes.append(f'compensator {name!r} is built in: the entry point {name} = '
                             f'{ep.value} from {_dist(ep)[0]} is ignored')
        if own:
            dist, version = _dist(own[0])
            found[name] = RegisteredCompensator(name, value, dist, version, True, None)
        else:
            found[name] = _builtin_fallback(name)
    for name, eps in sorted(by_name.items()):
        if len(eps) > 1:
            which = '; '.join(f'{ep.value} from {" ".join(_dist(ep))}' for ep in eps)
            broken[name] = (f'compensator plugin {name!r} is registered {len(eps)} times in '
                            f'group {GROUP} ({which}): uninstall all but one')
            continue
        try:
            found[name] = _load(eps[0])
        except PluginError as exc:
            broken[name] = str(exc)
    return Registry(found, broken, tuple(notes))


@cache
def registry() -> Registry:
    """The registry of this process's installed entry points (loaded once; see refresh)."""
    return discover(metadata.entry_points(group=GROUP))


def refresh() -> Registry:
    """Forget the loaded registry and every spec and default derived from it; load again.

    For a process whose installed packages changed (tests add plugins to sys.path).
    """
    from .params import compensator_specs, paper_defaults

    registry.cache_clear()
    compensator_specs.cache_clear()
    paper_defaults.cache_clear()
    return registry()


def check_method(name: str) -> RegisteredCompensator:
    """``name`` as a usable method, or PluginError (one line: what is registered, or why
    that one cannot be used)."""
    return registry().get(name)


def markdown() -> str:
    """The registered compensators as a Markdown table (``furuta params``)."""
    reg = registry()
    lines = ['#### compensators (`method`; entry-point group `furuta.compensators`)', '',
             '| method | version | from | entry point | own parameters |', '|---|---|---|---|---|']
    for name in reg.names():
        c = reg.compensators.get(name)
        if c is None:
            lines.append(f'| `{name}` | - | - | - | not usable: {reg.broken[name]} |')
            continue
        own = ', '.join(f'`{s.name}`' for s in c.parameters) or (
            "the node's own (above)" if c.builtin else 'none')
        lines.append(f'| `{name}` | {c.version} | {c.distribution} | `{c.entry_point}` | '
                     f'{own} |')
    lines += ['', *(f'note: {n}' for n in reg.notes),
              *(f'note: {why}' for name, why in reg.broken.items() if name not in reg.names())]
    return '\n'.join(lines).rstrip() + '\n'

