"""Sweeps of the ROS-free closed loop: every case over several seeds, mean and spread.

The closed loop (closed_loop.ClosedLoop) is the lockstep graph's reference, so a sweep
here predicts ``furuta run`` / ``furuta paper`` in lockstep sample for sample. Units as in
analysis.RunStats (rad, V, V/s).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .analysis import DEFAULT_SETTLE, RunStats, run_stats
from .closed_loop import STATE_CODES, simulate
from .errors import InputError, ParameterError
from .supervisor import SupervisorState

#: The statistics a case reports, each as mean and spread over its seeds.
FIELDS = ('sigma_phi', 'sigma_theta', 'sigma_u_bar', 'f_hat_total_variation_per_s')

Overrides = Mapping[str, Mapping[str, Any]]


@dataclass(frozen=True)
class CaseResult:
    """One case over its seeds. faults: runs in which the supervisor reported a fault (or
    that never balanced); their statistics are over the balancing window before it."""

    label: str
    seeds: tuple[int, ...]
    runs: tuple[RunStats | None, ...]
    faults: int

    def values(self, field: str) -> list[float]:
        """``field`` of every run that has statistics."""
        return [float(getattr(r, field)) for r in self.runs if r is not None]

    def mean(self, field: str) -> float:
        """Mean of ``field`` over the seeds (NaN if no run has statistics)."""
        v = self.values(field)
        return float(np.mean(v)) if v else math.nan

    def spread(self, field: str) -> float:
        """max - min of ``field`` over the seeds."""
        v = self.values(field)
        return float(np.ptp(v)) if v else math.nan

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: label, seeds, faults, and mean/spread/per-seed values of FIELDS."""
        out: dict[str, Any] = {'label': self.label, 'seeds': list(self.seeds),
                               'faults': self.faults}
        for f in FIELDS:
            out[f] = {'mean': _finite(self.mean(f)), 'spread': _finite(self.spread(f)),
                      'runs': self.values(f)}
        return out


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


def _with(base: Overrides, extra: Overrides) -> dict[str, dict[str, Any]]:
    out = {node: dict(values) for node, values in base.items()}
    for node, values in extra.items():
        out.setdefault(node, {}).update(values)
    return out


def run_case(label: str, overrides: Overrides, seeds: Sequence[int], duration: float,
             settle: float = DEFAULT_SETTLE) -> CaseResult:
    """Simulate ``overrides`` (per node, over the declared defaults) once per simulator seed."""
    if not seeds:
        raise ParameterError('a sweep case needs at least one seed')
    runs: list[RunStats | None] = []
    faults = 0
    fault_code = STATE_CODES[SupervisorState.FAULT]
    balancing_code = STATE_CODES[SupervisorState.BALANCING]
    for seed in seeds:
        traj = simulate(duration, _with(overrides, {'simulator': {'seed': int(seed)}}))
        balancing = traj.supervisor == balancing_code
        faulted = bool(np.any(traj.supervisor == fault_code)) or not bool(balancing.any())
        faults += faulted
        try:
            runs.append(run_stats(traj.t, traj.x[:, 0], traj.x[:, 2], traj.u_bar, traj.f_hat,
                                  balancing, settle=settle))
        except InputError:
            runs.append(None)
    return CaseResult(label=label, seeds=tuple(int(s) for s in seeds), runs=tuple(runs),
                      faults=faults)


@dataclass(frozen=True)
class GainSweep:
    """The K B k sweep of the feedback observer (12) against the open-loop observer (11).

    A gain is admissible when no run faults, mean sigma_u_bar <= u_ratio x the open-loop
    one and mean F_hat total variation <= tv_ratio x the open-loop one; ``chosen`` is the
    admissible gain of least mean sigma_phi (None when there is none, or when it does not
    beat the open-loop sigma_phi).
    """

    baseline: CaseResult
    cases: tuple[tuple[float, CaseResult], ...]
    u_ratio: float
    tv_ratio: float

    def admissible(self, case: CaseResult) -> bool:
        """True when ``case`` meets the sweep's bounds."""
        b = self.baseline
        return (case.faults == 0 and len(case.values('sigma_phi')) == len(case.seeds)
                and case.mean('sigma_u_bar') <= self.u_ratio * b.mean('sigma_u_bar')
                and case.mean('f_hat_total_variation_per_s')
                <= self.tv_ratio * b.mean('f_hat_total_variation_per_s'))

    @property
    def chosen(self) -> float | None:
        """The admissible K B k of least mean sigma_phi, if it beats the open loop."""
        ok = [(c.mean('sigma_phi'), g) for g, c in self.cases if self.admissible(c)]
        if not ok:
            return None
        best_phi, best = min(ok)
        return best if best_phi < self.baseline.mean('sigma_phi') else None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready result."""
        return {'u_ratio': self.u_ratio, 'tv_ratio': self.tv_ratio,
                'baseline': self.baseline.as_dict(), 'chosen_KB_k': self.chosen,
                'cases': [{'KB_k': g, 'admissible': self.admissible(c), **c.as_dict()}
                          for g, c in self.cases]}


def gain_sweep(base: Overrides, gains: Sequence[float], seeds: Sequence[int],
               duration: float, u_ratio: float = 1.5, tv_ratio: float = 2.0,
               settle: float = DEFAULT_SETTLE) -> GainSweep:
    """Open-loop LuGre (11), then lugre_feedback (12) with K B = each of ``gains`` and k = 1.

    ``base`` (per-node overrides, e.g. the paper-rig preset) applies to every run; K is
    the one lugre.spr_design gives, scaled by lugre.spr_gain.
    """
    for g in gains:
        if not (math.isfinite(g) and g > 0.0):
            raise ParameterError(f'gains must be finite and > 0, got {g!r}')
    baseline = run_case('lugre', _with(base, {'friction_compensator': {'method': 'lugre'}}),
                        seeds, duration, settle)
    cases = tuple((float(g), run_case(
        f'lugre_feedback K B k = {g:g}', _with(base, {'friction_compensator': {
            'method': 'lugre_feedback', 'lugre.spr_gain': float(g), 'lugre.k': 1.0}}),
        seeds, duration, settle)) for g in gains)
    return GainSweep(baseline=baseline, cases=cases, u_ratio=u_ratio, tv_ratio=tv_ratio)


def run_cases(base: Overrides, cases: Sequence[tuple[str, Overrides]], seeds: Sequence[int],
              duration: float, settle: float = DEFAULT_SETTLE) -> list[CaseResult]:
    """Each (label, overrides) case over ``base``, once per seed."""
    return [run_case(label, _with(base, extra), seeds, duration, settle)
            for label, extra in cases]


#: The friction levels of the plant (simulator friction.*), scaled together by off_nominal.
FRICTION_LEVELS = ('fc_pos', 'fc_neg', 'fs_pos', 'fs_neg', 'viscous_pos', 'viscous_neg')


def off_nominal_plants(simulator: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """The robustness cases: (label, simulator overrides) relative to ``simulator``'s values.

    nominal; b21 x 1.2; b41 x 0.8; every friction level x 1.3 and x 0.7; tachometer noise
    x 2. ``simulator`` holds the resolved simulator values of the base (e.g. the preset).
    """
    def scaled(names: Sequence[str], factor: float) -> dict[str, Any]:
        return {n: float(simulator[n]) * factor for n in names}

    levels = [f'friction.{n}' for n in FRICTION_LEVELS]
    return [('nominal', {}),
            ('b21 x 1.2', scaled(['plant.b21'], 1.2)),
            ('b41 x 0.8', scaled(['plant.b41'], 0.8)),
            ('friction x 1.3', scaled(levels, 1.3)),
            ('friction x 0.7', scaled(levels, 0.7)),
            ('tachometer noise x 2', scaled(['sensors.tach_noise'], 2.0))]
