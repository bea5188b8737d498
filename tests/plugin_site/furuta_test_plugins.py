"""Compensator plugins that misbehave on purpose (see README.md beside this file)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from furuta_core.compensator_api import CompensatorContext, CompensatorParameter
from furuta_core.params import ParamValue


class _Base:
    name = 'test'
    parameters: tuple[CompensatorParameter, ...] = ()

    @classmethod
    def from_params(cls, params: Mapping[str, ParamValue], context: CompensatorContext
                    ) -> _Base:
        return cls(params)

    def __init__(self, params: Mapping[str, ParamValue]) -> None:
        self.params = dict(params)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    @property
    def observer_state(self) -> float | None:
        return float(self.k)


class RaisesInBuild(_Base):
    """from_params raises a RuntimeError (not a ParameterError)."""

    @classmethod
    def from_params(cls, params: Mapping[str, ParamValue], context: CompensatorContext
                    ) -> _Base:
        raise RuntimeError('cannot build: the plugin is broken on purpose')


class RaisesInStep(_Base):
    """0.1 V, but raises on every sample from the ``from_sample``-th on (counted from 0)."""

    parameters = (CompensatorParameter('from_sample', 'int', 0, 'first sample that raises',
                                       '', 0, 1_000_000),)

    def step(self, x: Sequence[float], u_bar: float) -> float:
        self.k += 1
        if self.k > int(self.params['from_sample']):  # type: ignore[call-overload]
            raise ZeroDivisionError('step fails on purpose')
        return 0.1


class ReturnsNonFinite(_Base):
    """NaN, +inf, -inf and 0.05 V in turn; ``every`` = 1 makes every result non-finite."""

    parameters = (CompensatorParameter('level', 'float', 0.05, 'the finite result', 'V',
                                       0.0, 1.0),)

    def step(self, x: Sequence[float], u_bar: float) -> float:
        self.k += 1
        return (math.nan, math.inf, -math.inf, float(self.params['level']))[  # type: ignore[arg-type]
            (self.k - 1) % 4]


class BadDefault(_Base):
    """Declares a default outside its own range: refused at discovery."""

    parameters = (CompensatorParameter('gain', 'float', 20.0, 'a gain', '', 0.0, 10.0),)

    def step(self, x: Sequence[float], u_bar: float) -> float:
        return 0.0
