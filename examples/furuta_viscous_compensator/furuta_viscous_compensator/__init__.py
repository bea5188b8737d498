"""Viscous-plus-Coulomb friction compensation: an example ``furuta.compensators`` plugin.

F_hat = Fc sat(phi_dot / delta_v) + b phi_dot (V): the Coulomb level of the paper's (7),
linear inside |phi_dot| < delta_v so that F_hat has no jump at rest, plus a viscous term.
Registered in this package's pyproject.toml as ``viscous_coulomb``; its parameters are
``viscous_coulomb.fc``, ``viscous_coulomb.viscous`` and ``viscous_coulomb.delta_v`` on the
friction_compensator node (docs/compensators.md walks through this file).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from furuta_core.compensator_api import CompensatorContext, CompensatorParameter
from furuta_core.errors import check_range
from furuta_core.params import ParamValue, get_float

__version__ = '0.1.0'


class ViscousCoulombCompensator:
    """F_hat = fc sat(phi_dot / delta_v) + viscous phi_dot (V); memoryless.

    fc in V (>= 0), viscous in V s/rad (>= 0), delta_v in rad/s (> 0).
    """

    name = 'viscous_coulomb'

    #: declared on the node as viscous_coulomb.<name>, validated before from_params sees them
    parameters = (
        CompensatorParameter('fc', 'float', 0.21, 'Coulomb level Fc', 'V', 0.0, 10.0),
        CompensatorParameter('viscous', 'float', 0.02, 'viscous coefficient b',
                             'V s/rad', 0.0, 10.0),
        CompensatorParameter('delta_v', 'float', 0.05, 'linear zone of the Coulomb term',
                             'rad/s', 1e-6, 10.0),
    )

    def __init__(self, fc: float, viscous: float, delta_v: float) -> None:
        self.fc = check_range('fc', fc, low=0.0)
        self.viscous = check_range('viscous', viscous, low=0.0)
        self.delta_v = check_range('delta_v', delta_v, low=0.0, low_open=True)

    @classmethod
    def from_params(cls, params: Mapping[str, ParamValue], context: CompensatorContext
                    ) -> ViscousCoulombCompensator:
        """From its own parameters (short names); the shared context is not needed here."""
        return cls(get_float(params, 'fc'), get_float(params, 'viscous'),
                   get_float(params, 'delta_v'))

    def step(self, x: Sequence[float], u_bar: float) -> float:
        """F_hat (V) at v = phi_dot = x[1] (rad/s)."""
        v = x[1]
        if v > self.delta_v:
            coulomb = self.fc
        elif v < -self.delta_v:
            coulomb = -self.fc
        else:
            coulomb = self.fc * v / self.delta_v
        return coulomb + self.viscous * v

    def reset(self) -> None:
        """Nothing to reset: memoryless."""

    @property
    def observer_state(self) -> float | None:
        """None: no observer state."""
        return None
