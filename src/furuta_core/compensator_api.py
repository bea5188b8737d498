"""The compensator interface: what the five built-ins and every plugin implement.

:class:`Compensator` is the per-sample object the friction_compensator node calls;
:class:`CompensatorFactory` is what an entry point of the group ``furuta.compensators``
names (usually the compensator class itself): its declared :class:`CompensatorParameter`
list and ``from_params``. A plugin's compensator runs behind
:class:`ContainedCompensator`. This module is light on purpose (no scipy, no
python-control): a plugin imports it, and every node process discovers the plugins.
docs/compensators.md walks through writing one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from .errors import InputError, ParameterError
from .params import ParamSpec, ParamValue

if TYPE_CHECKING:
    from .model import LinearModel

__all__ = ['Compensator', 'CompensatorContext', 'CompensatorFactory', 'CompensatorParameter',
           'ContainedCompensator', 'StateLike']

#: What step() accepts as x: a list/tuple of floats or a float numpy array (rad, rad/s).
StateLike = Sequence[float] | NDArray[np.float64]

_isfinite = math.isfinite


def _state(x: StateLike, u_bar: float) -> tuple[float, float, float, float]:
    """x as four finite floats; InputError otherwise (checked before any state changes)."""
    try:
        n = len(x)
    except TypeError:
        raise InputError(f'x must be a sequence of 4 numbers, got {x!r}') from None
    if n != 4:
        raise InputError(f'x must have 4 values (phi, phi_dot, theta, theta_dot), got {n}')
    try:
        phi, phi_dot, theta, theta_dot = float(x[0]), float(x[1]), float(x[2]), float(x[3])
        ub = float(u_bar)
    except (TypeError, ValueError):
        raise InputError(f'x and u_bar must be numbers, got x={x!r}, u_bar={u_bar!r}') from None
    if not (_isfinite(phi) and _isfinite(phi_dot) and _isfinite(theta) and _isfinite(theta_dot)
            and _isfinite(ub)):
        raise InputError(f'x and u_bar must be finite, got x={[phi, phi_dot, theta, theta_dot]}'
                         f', u_bar={ub}')
    return phi, phi_dot, theta, theta_dot


class Compensator(Protocol):
    """What the friction-compensator node calls once per sample."""

    name: str

    def step(self, x: StateLike, u_bar: float) -> float:
        """F_hat_k (V) for state x_k (rad, rad/s) and linear control u_bar_k (V)."""
        ...

    def reset(self) -> None:
        """Restore the initial internal state."""
        ...

    @property
    def observer_state(self) -> float | None:
        """z_hat (rad) for the LuGre observers, None for memoryless compensators."""
        ...


@dataclass(frozen=True)
class CompensatorParameter:
    """A parameter a compensator declares: ``<method>.<name>`` on the friction_compensator node.

    kind: 'bool' | 'int' | 'float' | 'str' | 'float_array'; default: its value unless a
    parameter file or ``set_parameters`` says otherwise (a float needs a float: ``1.0``);
    low/high: inclusive bounds (for arrays, of each element); choices: the allowed strings
    of a 'str'; read_only: set at start only; length: of a 'float_array' (or empty); unit
    and description: shown by ``furuta params`` and in the ROS descriptor. The node
    validates every value against these before the compensator is built.
    """

    name: str
    kind: str
    default: ParamValue
    description: str
    unit: str = ''
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    length: int | None = None

    def spec(self, prefix: str) -> ParamSpec:
        """The node's ParamSpec of this parameter, named ``<prefix>.<name>``."""
        return ParamSpec(f'{prefix}.{self.name}', self.kind, self.description, self.unit,
                         self.low, self.high, self.choices, self.read_only, self.length)


@dataclass(frozen=True)
class CompensatorContext:
    """What a compensator is built from besides its own parameters.

    values: every friction_compensator parameter, validated, by its dotted name: the shared
    ``period``, ``model.*`` and ``design.*``, the built-ins' ``coulomb.*``, ``lugre.*``...
    and every plugin's ``<name>.<param>``. gain_L: the controller's L of u_bar = -L x
    (V/rad, V s/rad, V/rad, V s/rad).
    """

    values: Mapping[str, Any]
    gain_L: Sequence[float] | NDArray[np.float64]

    @property
    def period(self) -> float:
        """The sampling period h (s): step() is called once per h."""
        return float(_param(self.values, 'period'))

    def model(self) -> LinearModel:
        """The design model (2) at upright from ``model.*``."""
        from .model import LinearModel

        return LinearModel(a23=_param(self.values, 'model.a23'),
                           a43=_param(self.values, 'model.a43'),
                           b21=_param(self.values, 'model.b21'),
                           b41=_param(self.values, 'model.b41'))


class CompensatorFactory(Protocol):
    """What an entry point of the group ``furuta.compensators`` names: usually the class.

    ``parameters``: the compensator's own parameters; the node declares each as
    ``<entry-point name>.<parameter name>`` with its descriptor (the built-ins declare none
    this way: theirs are the node's own ``coulomb.*``, ``stiction.*``, ``lugre.*``).
    ``from_params(params, context)``: a new compensator in its reset state, from ``params``
    (its own parameters by their short names, validated against their declarations) and
    the shared ``context``; raise ParameterError (furuta_core.errors) with the reason for
    values that are wrong together. Called at start and on every accepted parameter
    change, never from the 1 kHz loop.
    """

    @property
    def parameters(self) -> Sequence[CompensatorParameter]:
        """The compensator's own parameters (may be empty)."""
        ...

    def from_params(self, params: Mapping[str, ParamValue], context: CompensatorContext
                    ) -> Compensator:
        """A new compensator in its reset state."""
        ...


class ContainedCompensator:
    """A plugin's compensator behind a guard: it never puts NaN on the actuator.

    The input is checked as the built-ins check it (InputError for a non-finite x or
    u_bar: the node commands 0 for that sample); the plugin then gets x as four floats.
    An exception from its ``step`` (counted in ``errors``) or a result that is not a
    finite number (``non_finite``) makes F_hat = 0 V for that sample, so u = u_bar: the
    linear control alone. ``last_error`` says what happened last, naming the plugin.
    """

    def __init__(self, inner: Compensator, name: str, version: str) -> None:
        self.inner = inner
        self.name = name
        self.version = version
        self.errors = 0
        self.non_finite = 0
        self.last_error = ''

    @property
    def failures(self) -> int:
        """Samples whose F_hat was replaced by 0 V."""
        return self.errors + self.non_finite

    def step(self, x: StateLike, u_bar: float) -> float:
        """The plugin's F_hat (V), or 0.0 if it raised or returned no finite number."""
        state = _state(x, u_bar)
        try:
            f_hat = self.inner.step(state, float(u_bar))
        except Exception as exc:  # noqa: BLE001 - a plugin's defect is contained, counted
            self.errors += 1
            self.last_error = f'{self.name}.step raised {type(exc).__name__}: {exc}'[:300]
            return 0.0
        try:
            value = float(f_hat)
        except (TypeError, ValueError):
            self.errors += 1
            self.last_error = f'{self.name}.step returned {f_hat!r:.80}, not a number'
            return 0.0
        if not _isfinite(value):
            self.non_finite += 1
            self.last_error = f'{self.name}.step returned {value}'
            return 0.0
        return value

    def reset(self) -> None:
        """The plugin's reset(); an exception from it is counted in ``errors``."""
        try:
            self.inner.reset()
        except Exception as exc:  # noqa: BLE001 - as in step
            self.errors += 1
            self.last_error = f'{self.name}.reset raised {type(exc).__name__}: {exc}'[:300]

    @property
    def observer_state(self) -> float | None:
        """The plugin's observer state if it is a finite number, else None."""
        try:
            value = self.inner.observer_state
            state = None if value is None else float(value)
        except Exception:  # noqa: BLE001 - diagnostics only
            return None
        return state if state is not None and _isfinite(state) else None


def _param(values: Mapping[str, Any], name: str) -> Any:
    try:
        return values[name]
    except KeyError:
        raise ParameterError(f'missing parameter {name!r}') from None
