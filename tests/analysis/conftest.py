"""Synthetic runs with known statistics, written as bags with the node graph's schema."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from furuta_core.closed_loop import STATE_CODES, Trajectory
from furuta_core.supervisor import SupervisorState

from .trajectory_bag import write_trajectory_bag

#: The synthetic run: 6 s at 1 kHz, waiting for 1 s, then balancing; with the default
#: 2 s settling the balancing window is 3..5.999 s.
N = 6_000
H = 1e-3
BALANCE_FROM = 1_000
AMPLITUDE = 0.1           # rad, phi = A sin(2 pi t / T)
PERIOD = 0.75             # s; the default window holds 4 periods
SIGMA_THETA = 0.01        # rad
U_AMPLITUDE = 0.2         # V, u_bar = U cos(2 pi t / T)
FC = 0.21                 # V, F_hat = FC sign(phi_dot): 2 switches per period


def synthetic_trajectory(n: int = N, balance_from: int = BALANCE_FROM,
                         fault_at: int | None = None, seed: int = 3) -> Trajectory:
    """A Trajectory whose statistics are known in closed form."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    w = 2.0 * math.pi / PERIOD
    phi = AMPLITUDE * np.sin(w * t)
    phi_dot = AMPLITUDE * w * np.cos(w * t)
    theta = rng.normal(0.0, SIGMA_THETA, n)
    u_bar = U_AMPLITUDE * np.cos(w * t)
    f_hat = FC * np.sign(phi_dot)
    sup = np.full(n, STATE_CODES[SupervisorState.BALANCING], dtype=np.int64)
    sup[:balance_from] = STATE_CODES[SupervisorState.WAITING]
    if fault_at is not None:
        sup[fault_at:] = STATE_CODES[SupervisorState.FAULT]
    x = np.column_stack([phi, phi_dot, theta, np.gradient(theta, H)])
    return Trajectory(t=t, x=x, u_bar=u_bar, f_hat=f_hat, u=u_bar + f_hat, truth=x.copy(),
                      friction=f_hat.copy(), supervisor=sup,
                      meta={'compensator': 'coulomb', 'theta_raw': theta + 1e-4})


_DEFAULT_TRAJECTORY: list[Trajectory] = []


def default_trajectory() -> Trajectory:
    """synthetic_trajectory(), computed once."""
    if not _DEFAULT_TRAJECTORY:
        _DEFAULT_TRAJECTORY.append(synthetic_trajectory())
    return _DEFAULT_TRAJECTORY[0]


@pytest.fixture(scope='session')
def make_bag(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Path]:
    """make_bag(name, traj=None, **write_trajectory_bag options) -> bag path.

    Bags are written once per session and name (tests must not modify them); the
    default trajectory is :func:`synthetic_trajectory`.
    """
    root = tmp_path_factory.mktemp('bags')

    def make(name: str = 'run', traj: Trajectory | None = None, **options: Any) -> Path:
        path = root / name
        if path.exists():
            return path
        options.setdefault('wall_start_ns', 1_700_000_000_000_000_000)
        options.setdefault('parameters', {'simulator': {'period': H},
                                          'friction_compensator': {'method': 'coulomb'}})
        return write_trajectory_bag(traj if traj is not None else default_trajectory(),
                                    path, **options)
    return make


def furuta(*argv: str) -> int:
    """Run ``furuta <argv>`` through a parser wired like cli.py wires these commands."""
    import argparse

    from furuta_bringup import analyze, identify_cli

    parser = argparse.ArgumentParser(prog='furuta')
    sub = parser.add_subparsers(dest='command', required=True)
    analyze.add_parser(sub)
    identify_cli.add_parser(sub)
    args = parser.parse_args(list(argv))
    return int(args.func(args))
