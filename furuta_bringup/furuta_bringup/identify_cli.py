"""``furuta identify BAG [--out params.yaml]``: the paper's 5.1 least squares from a bag.

Reads a run recorded with excitation (a PRBS on u_bar while balancing; see
furuta_core.identify for the method), estimates a23, a43, b21, b41 of the linear model (2)
and the arm's Coulomb level Fc (and a breakaway level Fs when the arm stuck often enough),
prints them with 95 % confidence half-widths, R^2 and residual std per equation, and
writes a ROS 2 parameter file the graph runs with: ``model.*`` under ``/**`` (the design
model of the controller and the compensator), ``coulomb.fc``, ``stiction.fs``,
``lugre.alpha0`` = Fc and ``lugre.alpha1`` = Fs - Fc under ``friction_compensator``.
The simulator's ``plant.*`` (the true plant) is not touched. The levels are also estimated
per direction (towards +phi / -phi, paper 5.6) with 95 % intervals (Fc: delta method on
the joint Newey-West covariance of both regressions; Fs: bootstrap over the stuck
stretches); ``--dir-out FILE`` writes them as ``coulomb.fc_dir``, ``stiction.fs_dir``,
``lugre.alpha0_dir`` and ``lugre.alpha1_dir``, a fragment to load after ``--out``.

Signals used: phi and the tachometer phi_dot from /joint_states, the raw potentiometer
theta from /joint_states (the filtered theta of /state lags and would bias the fit), u
from /command, balancing samples only. Without --out the parameter file is printed after
the report; an existing --out file is replaced only with --force. Exit code 2 when the
bag or the data cannot be used (the message says why), 0 otherwise.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from furuta_core.errors import FurutaError, ParameterError
from furuta_core.params import NODE_SPECS

from .analyze import window_arg
from .bagio import RunData, load_run

if TYPE_CHECKING:
    from furuta_core.identify import Identification

ESTIMATES = (('a23', '1/s^2'), ('a43', '1/s^2'), ('b21', 'rad/(V s^2)'),
             ('b41', 'rad/(V s^2)'), ('fc', 'V'))


def identify_run(run: RunData, window: tuple[float | None, float | None] | None = None,
                 **options: Any) -> Identification:
    """Identification of one loaded bag (``options`` go to furuta_core.identify.identify)."""
    # scipy: imported here, not while building furuta's parser
    from furuta_core.identify import identify

    notes: list[str] = []
    theta = run.theta_raw
    if not np.isfinite(theta).any():
        theta = run.theta
        notes.append('no raw theta (/joint_states): the filtered theta of /state is used; '
                     'its filter lag biases a23 and a43')
    phi = run.phi_raw if np.isfinite(run.phi_raw).any() else run.phi
    phi_dot = run.phi_dot_raw if np.isfinite(run.phi_dot_raw).any() else run.phi_dot
    valid = run.balancing.copy()
    if window is not None:
        lo = -math.inf if window[0] is None else window[0]
        hi = math.inf if window[1] is None else window[1]
        valid &= (run.t >= lo) & (run.t <= hi)
    notes += excitation_notes(run)
    result = identify(run.t, phi, phi_dot, theta, run.u, valid, **options)
    result.notes[:0] = notes
    return result


def excitation_notes(run: RunData) -> list[str]:
    """What the bag says about the excitation of the run (empty when it was on)."""
    if run.run_info is None:
        return ['no run_info: whether the run had excitation is unknown']
    params = run.run_info.get('parameters')
    controller = params.get('controller') if isinstance(params, dict) else None
    amp = controller.get('excitation.amplitude') if isinstance(controller, dict) else None
    if amp is None:
        return ['run_info has no controller excitation.amplitude: excitation unknown']
    if not isinstance(amp, (int, float)) or amp <= 0:
        return ['the run had no excitation (controller excitation.amplitude = 0): the fit '
                'relies on whatever input variation the run had']
    return []


def check_parameters(ident: Identification, per_direction: bool = False) -> None:
    """ParameterError (with the reason) if a value would be refused by the nodes
    (the ``*_dir`` values too with ``per_direction``)."""
    specs = {s.name: s for specs in NODE_SPECS.values() for s in specs}
    trees: list[dict[str, Any]] = [ident.parameters()]
    if per_direction:
        trees.append(ident.direction_parameters())
    for tree in trees:
        for node, values in tree.items():
            for name, value in values.items():
                spec = specs.get(name)
                if spec is None:
                    raise ParameterError(f'{node}: {name} is not a parameter of any node')
                try:
                    spec.validate(value)
                except ParameterError as exc:
                    raise ParameterError(
                        f'the identified {name}={value} would be refused by the nodes '
                        f'({exc}); the data do not support a usable model: record a longer '
                        'run with more excitation') from None


def print_report(ident: Identification, out: Any = None) -> None:
    """Estimates, confidence and fit quality as text."""
    out = out or sys.stdout
    print('identified (95 % confidence half-width):', file=out)
    for name, unit in ESTIMATES:
        value = getattr(ident, name)
        half = ident.ci95[name]
        print(f'  {name:<4} {value:>10.5g} +- {half:<9.3g} {unit}  '
              f'({100.0 * half / abs(value):.2g} %)', file=out)
    print(f'  fs   {ident.fs:>10.5g}  V  (breakaway level; {ident.stuck_stretches} stuck '
          'stretches)', file=out)
    print(f'  fv   {ident.fv:>10.5g} +- {ident.ci95["fv"]:<9.3g} V s/rad (viscous; reported, '
          'not written: no compensator uses it)', file=out)
    print(f'  theta offset {ident.theta_offset:.3g} rad', file=out)
    d = ident.per_direction
    if d:
        print('per direction (towards +phi / towards -phi; 95 % intervals: Fc from the joint '
              'Newey-West covariance by the delta method, Fs by a bootstrap over the stuck '
              'stretches):', file=out)
        for key, word in (('pos', '+'), ('neg', '-')):
            fc, fs = d['fc'][key], d['fs'][key]
            print(f'  fc{word}  {fc["value"]:>10.5g}  [{fc["ci95"][0]:.5g}, {fc["ci95"][1]:.5g}] V'
                  f';  breakaway {fs["breakaway_level"]:.4g} [{fs["breakaway_ci95"][0]:.4g}, '
                  f'{fs["breakaway_ci95"][1]:.4g}] V over {fs["stretches"]} stretches: fs{word} '
                  f'{fs["value"]:.5g} V' + ('' if fs['resolved'] else ' (= fc, not resolved)'),
                  file=out)
        a = d['fc_asymmetry']
        verdict = ('significant' if a['significant']
                   else 'not significant: the interval holds 0')
        print(f'  fc+ - fc- {a["value"]:.4g} V [{a["ci95"][0]:.4g}, {a["ci95"][1]:.4g}]: '
              f'{verdict}', file=out)
    print(f"fit: R^2 phi'' {ident.r2_phi:.5f}, theta'' {ident.r2_theta:.5f}; residual std "
          f'{ident.residual_std_phi:.3g}, {ident.residual_std_theta:.3g} rad/s^2; '
          f'{ident.samples_used} of {ident.samples} balancing samples used', file=out)
    s = ident.settings
    print(f'  (filter {s["cutoff_hz"]:g} Hz, stuck below {s["stick_velocity"]:g} rad/s '
          f'+- {s["margin_s"]:.3g} s, tachometer gain {s["tach_gain"]:.4f} offset '
          f'{s["tach_offset"]:.2g} rad/s vs the encoder)', file=out)
    for note in ident.notes:
        print(f'  note: {note}', file=out)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add ``identify`` to the ``furuta`` subcommands; sets ``func=run``."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        'identify', help='least-squares model and friction identification from a bag (5.1)',
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('bag', metavar='BAG', help='rosbag2 bag of a run with excitation')
    p.add_argument('--out', metavar='FILE', help='write the ROS 2 parameter file here')
    p.add_argument('--dir-out', metavar='FILE',
                   help='also write the per-direction levels (coulomb.fc_dir, stiction.fs_dir, '
                   'lugre.alpha0_dir, lugre.alpha1_dir) as a parameter file fragment, to load '
                   'after --out: furuta run --params OUT --params FILE')
    p.add_argument('--force', action='store_true', help='replace existing --out/--dir-out files')
    p.add_argument('--json', action='store_true', help='print the result as JSON')
    p.add_argument('--window', type=window_arg, metavar='START:END',
                   help='use only samples in this window (s from the first sample)')
    p.add_argument('--cutoff', type=float, default=15.0, metavar='HZ',
                   help='zero-phase low-pass applied to every signal (default 15 Hz)')
    p.add_argument('--stick-velocity', type=float, default=0.02, metavar='RAD_S',
                   help='|phi_dot| below this counts as stuck (default 0.02 rad/s)')
    p.add_argument('--linear', action='store_true',
                   help='plain linear regression (no correction for the nonlinear terms)')
    p.add_argument('--namespace', metavar='NS', help='the loop namespace (default: detected)')
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Identify, report, write the parameter file; 0 on success, 2 on unusable input."""
    from furuta_core.identify import direction_params_yaml, json_ready, params_yaml
    out = Path(args.out) if args.out else None
    dir_out = Path(args.dir_out) if args.dir_out else None
    for path in (out, dir_out):
        if path is not None and path.exists() and not args.force:
            print(f'furuta identify: {path} exists; use --force to replace it', file=sys.stderr)
            return 2
    try:
        data = load_run(args.bag, namespace=args.namespace,
                        require=('state', 'linear_control', 'command'))
        ident = identify_run(data, args.window, cutoff=args.cutoff,
                             stick_velocity=args.stick_velocity, nonlinear=not args.linear)
        check_parameters(ident, per_direction=dir_out is not None)
        text = params_yaml(ident, source=str(args.bag))
        dir_text = direction_params_yaml(ident, str(args.bag)) if dir_out is not None else ''
    except FurutaError as exc:
        print(f'furuta identify: {args.bag}: {exc}', file=sys.stderr)
        return 2
    for path, content in ((out, text), (dir_out, dir_text)):
        if path is None:
            continue
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(content)
        except OSError as exc:
            print(f'furuta identify: cannot write {path}: {exc}', file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps({'bag': str(args.bag), **ident.as_dict(),
                          'parameters': ident.parameters(),
                          'parameters_per_direction': json_ready(
                              ident.direction_parameters()),
                          'out': None if out is None else str(out),
                          'dir_out': None if dir_out is None else str(dir_out)}, indent=2,
                         allow_nan=False))
        return 0
    print_report(ident)
    if dir_out is not None:
        print(f'per-direction fragment written: {dir_out}')
    if out is not None:
        tail = f' --params {dir_out}' if dir_out is not None else ''
        print(f'parameter file written: {out}  (run with: furuta run --params {out}{tail})')
    else:
        print('\n# parameter file (use --out FILE to write it):')
        print(text, end='')
    return 0
