"""Parameter specifications of every node, shared by the ROS nodes and the ROS-free tools.

A :class:`ParamSpec` says everything about a parameter once: type, default (the paper's
value, or this project's choice where the paper leaves it open), unit, range, choices,
read-only. Parameter files only override the defaults; ``furuta_bringup/config/paper.yaml``
restates them, generated from the specs (:func:`params_yaml`). The ROS wrappers turn specs
into ``ParameterDescriptor`` objects; ``validate`` gives the reason a value is refused.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cache
from pathlib import Path
from typing import Any

import yaml

from .errors import ParameterError

ParamValue = bool | int | float | str | list[float]

_KIND = {'bool': bool, 'int': int, 'float': float, 'str': str, 'float_array': list}


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    kind: 'bool' | 'int' | 'float' | 'str' | 'float_array'.
    low/high: inclusive bounds (numbers; for arrays, bounds of each element).
    choices: allowed strings for 'str'. read_only: structural, set at start only.
    default: the value a node declares; the one place defaults come from (parameter
    files, furuta_bringup/config/paper.yaml included, only override it).
    """

    name: str
    kind: str
    description: str
    unit: str = ''
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = False
    length: int | None = None
    #: the paper's value (or this project's choice where the paper leaves it open)
    default: ParamValue | None = None

    def range_text(self) -> str:
        """Human-readable allowed values, for descriptors, errors and the README."""
        if self.choices:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        if self.kind == 'bool':
            return 'true or false'
        if self.low is None and self.high is None:
            text = 'any finite value' if self.kind in ('float', 'float_array') else 'any'
        else:
            lo = '-inf' if self.low is None else _number_text(self.low, self.kind)
            hi = 'inf' if self.high is None else _number_text(self.high, self.kind)
            text = f'[{lo}, {hi}]'
        if self.kind == 'float_array':
            n = f'{self.length} values' if self.length else 'values'
            return f'{n}, each {text}' if self.length else f'empty, or {n} each {text}'
        return text

    def validate(self, value: Any) -> ParamValue:
        """Return ``value`` coerced to the spec's type, or raise ParameterError with the reason."""
        where = f'parameter {self.name!r}'
        if self.kind == 'bool':
            if not isinstance(value, bool):
                raise ParameterError(f'{where} must be true or false, got {value!r}')
            return value
        if self.kind == 'str':
            if not isinstance(value, str):
                raise ParameterError(f'{where} must be a string, got {value!r}')
            if self.choices and value not in self.choices:
                raise ParameterError(f'{where}={value!r} is not allowed: {self.range_text()}')
            return value
        if self.kind == 'float_array':
            if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
                raise ParameterError(f'{where} must be a list of numbers, got {value!r}')
            items = [self._number(f'{where}[{i}]', v) for i, v in enumerate(value)]
            if self.length is not None and len(items) not in (0, self.length):
                raise ParameterError(
                    f'{where} must be empty or have {self.length} values, got {len(items)}')
            return items
        number = self._number(where, value)
        if self.kind == 'int':
            if isinstance(value, bool) or not float(value).is_integer():
                raise ParameterError(f'{where} must be an integer, got {value!r}')
            return int(number)
        return number

    def _number(self, where: str, value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f'{where} must be a number, got {value!r}')
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f'{where} must be finite, got {v}')
        if (self.low is not None and v < self.low) or (self.high is not None and v > self.high):
            raise ParameterError(f'{where}={v:g} is outside the allowed range {self.range_text()}')
        return v


def _number_text(value: float, kind: str) -> str:
    return str(int(value)) if kind == 'int' else f'{value:g}'


def _f(name: str, description: str, unit: str = '', low: float | None = None,
       high: float | None = None, read_only: bool = False,
       default: float | None = None) -> ParamSpec:
    return ParamSpec(name, 'float', description, unit, low, high, read_only=read_only,
                     default=default)


# --- groups shared by several nodes -------------------------------------------------

MODEL = (
    _f('model.a23', 'a23 of the linear model (2) used for design', '1/s^2', -1e3, -1e-6, True,
       default=-11.0),
    _f('model.a43', 'a43 of the linear model (2) used for design', '1/s^2', 1e-6, 1e3, True,
       default=33.0),
    _f('model.b21', 'b21 of the linear model (2) used for design', 'rad/(V s^2)', 1e-6, 1e3,
       True, default=45.0),
    _f('model.b41', 'b41 of the linear model (2) used for design (the paper calls it b22)',
       'rad/(V s^2)', -1e3, -1e-6, True, default=-29.0),
)

DESIGN = (
    _f('design.omega1', 'omega1 of the closed-loop polynomial (5)', 'rad/s', 0.1, 100.0, True,
       default=7.0),
    _f('design.zeta1', 'zeta1 of the closed-loop polynomial (5)', '', 0.05, 2.0, True,
       default=0.7),
    _f('design.omega2', 'omega2 of the closed-loop polynomial (5)', 'rad/s', 0.1, 100.0, True,
       default=5.0),
    _f('design.zeta2', 'zeta2 of the closed-loop polynomial (5)', '', 0.05, 2.0, True,
       default=0.7),
)

PERIOD = _f('period', 'sampling period h', 's', 1e-4, 0.1, True, default=0.001)

#: Loop publishers (and, on the recorder, its loop subscriptions): one name on every node,
#: set together (a parameter file's /**), since a RELIABLE reader does not match a best-effort
#: writer. Off by default: see docs/analysis.md (Recording) for the measured cost.
RELIABLE_PUBLISHER = ParamSpec(
    'reliable_recording', 'bool', 'offer the loop topics this node publishes RELIABLE '
    '(keep last 2000: 2 s at 1 kHz) so a reliable recorder gets every sample; its own '
    'subscriptions stay best effort', read_only=True, default=False)
#: Loop publishers: hand the recorder every message published over a local socket as well
#: (furuta_ros.tap), so that no recorder subscription costs the loop; '' (off) by default,
#: set by furuta run on every loop node when it records a realtime run.
RECORD_TAP = ParamSpec(
    'record_tap', 'str', "Unix socket of a recorder's tap (its tap_path) to hand every loop "
    "message this node publishes to, besides DDS ('': off); never blocks the loop: what "
    'the recorder does not take in time is dropped and counted', read_only=True, default='')
RELIABLE_RECORDER = ParamSpec(
    'reliable_recording', 'bool', 'subscribe RELIABLE to the loop topics (every sample, '
    'also when this process falls behind); needs reliable_recording on every publishing '
    'node, else nothing matches and the recorder reports failed', read_only=True, default=False)

#: Real-time settings of a node's process (furuta_core.realtime), on every loop node and the
#: recorder; all off by default, applied to every thread of the process, skipped with a
#: warning if refused. Composed, the process takes the settings of the node built last
#: (the simulator or driver). ``furuta run --realtime`` sets them from realtime.preset().
REALTIME = (
    ParamSpec('realtime.sched_priority', 'int', 'SCHED_FIFO priority of the process (0: off, '
              'the normal scheduler; needs CAP_SYS_NICE or an rtprio limit)', low=0, high=99,
              read_only=True, default=0),
    ParamSpec('realtime.cpu_affinity', 'str', "CPUs the process may run on, e.g. '1' or "
              "'0,2-3' ('': off, all CPUs)", read_only=True, default=''),
    ParamSpec('realtime.timer_slack_ns', 'int', 'timer slack of its threads (0: off, the '
              'kernel default of 50 us; 1: the tightest wake-ups)', 'ns', low=0,
              high=1_000_000_000, read_only=True, default=0),
    ParamSpec('realtime.lock_memory', 'bool', 'mlockall(MCL_CURRENT|MCL_FUTURE|MCL_ONFAULT): '
              'its pages are never swapped out (needs CAP_IPC_LOCK or RLIMIT_MEMLOCK)',
              read_only=True, default=False),
)

# --- per node -----------------------------------------------------------------------

SIMULATOR = (
    ParamSpec('mode', 'str', 'time mode: lockstep publishes /clock and waits for each command',
              choices=('lockstep', 'realtime'), read_only=True, default='lockstep'),
    PERIOD,
    ParamSpec('substeps', 'int', 'plant integration sub-steps per sample', low=1, high=100,
              read_only=True, default=10),
    ParamSpec('seed', 'int', 'seed of the sensor-noise generator', low=0, high=2**31 - 1,
              read_only=True, default=0),
    ParamSpec('initial_state', 'float_array', 'initial (phi, phi_dot, theta, theta_dot)',
              'rad, rad/s', -10.0, 10.0, read_only=True, length=4, default=[0.0, 0.0, 0.02, 0.0]),
    ParamSpec('autostart', 'bool', 'start sampling by itself once its topics have matched '
              '(false: wait for the ~/start service)', read_only=True, default=True),
    _f('duration', 'stop sampling after this much sample time (0: run until stopped)', 's',
       0.0, 1e7, True, default=0.0),
    _f('disturbance_pulse', 'length of an arm torque pulse sent on the disturbance topic', 's',
       1e-3, 10.0, default=0.05),
    _f('lockstep_timeout', 'lockstep: wall time to wait for a command before a miss', 's',
       1e-4, 10.0, default=2.0),
    _f('command_timeout', 'a held command older than this is replaced by 0 (watchdog)', 's',
       1e-4, 1.0, default=0.005),
    _f('plant.a23', 'true plant a23', '1/s^2', -1e3, -1e-6, True, default=-11.0),
    _f('plant.a43', 'true plant a43', '1/s^2', 1e-6, 1e3, True, default=33.0),
    _f('plant.b21', 'true plant b21', 'rad/(V s^2)', 1e-6, 1e3, True, default=45.0),
    _f('plant.b41', 'true plant b41', 'rad/(V s^2)', -1e3, -1e-6, True, default=-29.0),
    ParamSpec('friction.law', 'str', 'plant friction law on the arm joint',
              choices=('none', 'coulomb', 'stiction', 'viscous', 'lugre'), read_only=True,
              default='stiction'),
    _f('friction.fc_pos', 'Coulomb level (LuGre alpha0) for phi_dot > 0', 'V', 0.0, 10.0, True,
       default=0.21),
    _f('friction.fc_neg', 'Coulomb level (LuGre alpha0) for phi_dot < 0', 'V', 0.0, 10.0, True,
       default=0.21),
    _f('friction.fs_pos', 'static level (LuGre alpha0 + alpha1) towards phi > 0', 'V', 0.0,
       10.0, True, default=0.25),
    _f('friction.fs_neg', 'static level (LuGre alpha0 + alpha1) towards phi < 0', 'V', 0.0,
       10.0, True, default=0.25),
    _f('friction.viscous_pos', 'viscous coefficient for phi_dot > 0', 'V s/rad', 0.0, 10.0, True,
       default=0.0),
    _f('friction.viscous_neg', 'viscous coefficient for phi_dot < 0', 'V s/rad', 0.0, 10.0, True,
       default=0.0),
    _f('friction.stribeck_velocity', 'Stribeck velocity vs of the plant LuGre law', 'rad/s',
       1e-5, 10.0, True, default=0.01),
    _f('friction.sigma0', 'LuGre bristle stiffness sigma0 of the plant', 'V/rad', 1e-3, 1e6,
       True, default=80.0),
    _f('friction.sigma1', 'LuGre bristle damping sigma1 of the plant', 'V s/rad', 0.0, 1e3, True,
       default=1.5),
    _f('friction.drift_amplitude', 'relative slow drift of all friction levels', '', 0.0, 0.9,
       True, default=0.0),
    _f('friction.drift_period', 'period of the friction drift', 's', 1e-3, 1e6, True,
       default=60.0),
    _f('sensors.theta_noise', 'potentiometer noise std before quantisation', 'rad', 0.0, 0.1,
       True, default=0.0002),
    _f('sensors.tach_noise', 'tachometer noise std', 'rad/s', 0.0, 10.0, True, default=0.02),
    _f('sensors.tach_gain', 'tachometer gain', 'V/(rad/s)', 1e-3, 100.0, True, default=1.0),
    _f('sensors.tach_offset', 'tachometer offset', 'V', -1.0, 1.0, True, default=0.0),
    RELIABLE_PUBLISHER,
    RECORD_TAP,
    *REALTIME,
)

THETA_FILTER = (
    PERIOD,
    _f('cutoff', 'natural frequency of the second-order theta low-pass', 'rad/s', 1.0, 2000.0,
       True, default=100.0),
    _f('damping', 'damping ratio of the theta low-pass', '', 0.1, 2.0, True, default=0.7),
    _f('limits.theta_reading', 'refuse (count) a joint state with theta beyond +-this: the '
       "potentiometer's range under the rig's calibration (furuta run derives it)", 'rad',
       0.01, 250.0, True, default=0.8854),
    _f('limits.phi_dot_reading', 'refuse (count) a joint state with phi_dot beyond +-this: the '
       "tachometer's +-10 V under the rig's calibration (furuta run derives it)", 'rad/s',
       0.01, 1e4, True, default=10.0),
    _f('limits.phi_reading', 'refuse (count) a joint state with phi beyond +-this: phi_limit '
       'plus a margin of one turn (furuta run derives it)', 'rad', 0.01, 1e4, True, default=9.79),
    RELIABLE_PUBLISHER,
    RECORD_TAP,
    *REALTIME,
)

SUPERVISOR = (
    ParamSpec('auto_arm', 'bool', 'start armed (waiting) instead of disarmed', default=True),
    _f('arm_theta', 'balance once |theta| stays below this', 'rad', 1e-4, 0.5, default=0.05),
    _f('arm_theta_dot', 'balance once |theta_dot| stays below this', 'rad/s', 1e-4, 10.0,
       default=0.5),
    _f('arm_hold', 'how long theta must stay small and still before balancing', 's', 0.0, 10.0,
       default=0.05),
    _f('theta_limit', 'fault when |theta| exceeds this (margin inside the +-pi/4 pot range)',
       'rad', 0.01, 0.785, default=0.7),
    _f('phi_limit', 'fault when |phi| exceeds this', 'rad', 0.01, 100.0, default=3.0),
    _f('stale_after', 'fault (while balancing) when the newest state is older than this; '
       'the driver and simulator refuse commands older than command_timeout', 's', 1e-4, 1.0,
       default=0.02),
)

EXCITATION = (
    _f('excitation.amplitude', 'PRBS added to u_bar while balancing, for identification '
       '(0: off)', 'V', 0.0, 5.0, default=0.0),
    _f('excitation.bit_period', 'duration of one PRBS bit', 's', 1e-4, 10.0, default=0.1),
    ParamSpec('excitation.seed', 'int', 'PRBS generator seed', low=1, high=2**15 - 1, default=1),
)

CONTROLLER = (PERIOD, *MODEL, *DESIGN,
              ParamSpec('gain', 'float_array', 'explicit L (empty: designed from design.*)',
                        '', -1e4, 1e4, read_only=True, length=4, default=[]),
              *SUPERVISOR, *EXCITATION, RELIABLE_PUBLISHER, RECORD_TAP, *REALTIME)

COMPENSATOR = (
    PERIOD, *MODEL, *DESIGN,
    ParamSpec('method', 'str', 'friction compensation method',
              choices=('none', 'coulomb', 'stiction', 'lugre', 'lugre_feedback'), default='none'),
    _f('coulomb.fc', 'Coulomb level Fc of (7) and (9)', 'V', 0.0, 10.0, default=0.21),
    _f('coulomb.delta_v', 'linear zone delta_v of (7)', 'rad/s', 1e-6, 10.0, default=0.05),
    _f('stiction.fs', 'stiction level Fs of (9)', 'V', 0.0, 10.0, default=0.25),
    _f('stiction.velocity_threshold', '|phi_dot| below this counts as phi_dot = 0 in (9)',
       'rad/s', 0.0, 10.0, default=0.05),
    _f('lugre.alpha0', 'alpha0 of g(v)', 'V', 1e-6, 10.0, default=0.21),
    _f('lugre.alpha1', 'alpha1 of g(v)', 'V', 0.0, 10.0, default=0.022),
    ParamSpec('coulomb.fc_dir', 'float_array', 'asymmetric Fc of (7) and (9): [towards +phi, '
              'towards -phi] (empty: coulomb.fc both ways)', 'V', 0.0, 10.0, length=2, default=[]),
    ParamSpec('stiction.fs_dir', 'float_array', 'asymmetric Fs of (9): [towards +phi, towards '
              '-phi] (empty: stiction.fs both ways)', 'V', 0.0, 10.0, length=2, default=[]),
    ParamSpec('lugre.alpha0_dir', 'float_array', 'asymmetric alpha0 of g(v): [v > 0, v < 0] '
              '(empty: lugre.alpha0 both ways)', 'V', 1e-6, 10.0, length=2, default=[]),
    ParamSpec('lugre.alpha1_dir', 'float_array', 'asymmetric alpha1 of g(v): [v > 0, v < 0] '
              '(empty: lugre.alpha1 both ways)', 'V', 0.0, 10.0, length=2, default=[]),
    _f('lugre.sigma0', 'bristle stiffness sigma0', 'V/rad', 1e-6, 1e6, default=80.0),
    _f('lugre.sigma1', 'bristle damping sigma1', 'V s/rad', 0.0, 1e3, default=1.5),
    _f('lugre.stribeck_velocity', 'Stribeck velocity vs of g(v)', 'rad/s', 1e-6, 10.0,
       default=0.1),
    _f('lugre.epsilon', 'regularisation epsilon of (11)', '1/s', 0.0, 1e4, default=0.0),
    _f('lugre.k', 'observer feedback gain k of (12)', '', 0.0, 1e4, default=1.0),
    ParamSpec('lugre.K', 'float_array', 'explicit K of e = K x (empty: designed SPR)', '',
              -1e6, 1e6, length=4, default=[]),
    _f('lugre.spr_zero', 'designed K: the free zero of G(s)', 'rad/s', 1e-3, 1e4, default=5.0),
    _f('lugre.spr_gain', 'designed K: K B, the high-frequency gain of G / sigma1', '', 1e-9,
       1e6, default=7.0),
    ParamSpec('lugre.spr_design', 'str', "designed K: 'robust' maximises the worst SPR margin "
              "over the lugre.spr_uncertainty box; 'cancel' cancels the fast pole pair "
              "(lugre.spr_zero)", choices=('robust', 'cancel'), default='robust'),
    _f('lugre.spr_uncertainty', 'designed K (robust): relative half-width of the box on a23, '
       'a43, b21, b41 of (2) in which G(s) must stay SPR', '', 0.0, 0.9, default=0.2),
    RELIABLE_PUBLISHER,
    RECORD_TAP,
    *REALTIME,
)

RECORDER = (
    PERIOD,
    ParamSpec('bag_path', 'str', 'directory of the rosbag2 bag to write', read_only=True,
              default='bags/run'),
    ParamSpec('storage', 'str', 'bag storage plugin', choices=('mcap', 'sqlite3'),
              read_only=True, default='mcap'),
    ParamSpec('overwrite', 'bool', 'replace an existing bag at bag_path', read_only=True,
              default=False),
    ParamSpec('run_info', 'str', 'JSON description of the run, stored in the bag',
              read_only=True, default=''),
    RELIABLE_RECORDER,
    ParamSpec('reader_thread', 'bool', "read the topics on a thread of the recorder's own, "
              "not on its executor's: beside the loop in one process, the loop's callbacks "
              'never wait for a batch, and its realtime.* settings apply to that thread '
              'only (furuta run: composed, realtime)', read_only=True, default=False),
    ParamSpec('tap_path', 'str', "Unix socket to take the loop topics from the loop nodes' "
              "taps (their record_tap) instead of subscribing to them ('': subscribe); "
              'the bag then holds what those nodes published, with the publish time',
              read_only=True, default=''),
    *REALTIME,
)

DRIVER = (
    PERIOD,
    ParamSpec('port', 'str', 'serial device of the board (a symlink works, e.g. the emulator '
              'link)', read_only=True, default='/dev/ttyACM0'),
    ParamSpec('baud', 'int', 'UART rate, 8N1 (ignored by USB CDC-ACM boards)', 'bit/s',
              low=1200, high=12_000_000, read_only=True, default=921600),
    ParamSpec('board_watchdog_ms', 'int', 'board watchdog requested in HELLO: no valid command '
              'for this long -> the board outputs 0 and latches WATCHDOG_TRIPPED', 'ms',
              low=2, high=1000, read_only=True, default=50),
    _f('command_timeout', 'PC-side watchdog: no fresh command for this long -> the driver '
       'sends 0 (counted)', 's', 1e-4, 1.0, default=0.005),
    _f('connect_timeout', 'at start, retry a missing, busy or silent port for this long '
       '(0: exit at once)', 's', 0.0, 1e6, True, default=0.0),
    ParamSpec('reconnect', 'bool', 'after an unplug, reconnect when the port returns (false: '
              'exit non-zero)', read_only=True, default=True),
    _f('retry_interval', 'time between attempts to reopen the port', 's', 0.05, 60.0, default=0.5),
    _f('sample_timeout', 'no sample for this long while streaming -> stalled; twice this -> '
       'new HELLO', 's', 0.005, 10.0, default=0.1),
    ParamSpec('calibration.counts_per_rev', 'int', 'arm encoder counts per revolution (250 '
              'pulses x4 quadrature); must match the board', 'counts', low=4, high=1_000_000,
              read_only=True, default=1000),
    ParamSpec('calibration.encoder_direction', 'int', 'sign of phi per encoder count: 1 or -1',
              low=-1, high=1, read_only=True, default=1),
    ParamSpec('calibration.encoder_zero', 'int', 'encoder count that reads phi = 0 (~/zero '
              'sets it)', 'counts', low=-2**31, high=2**31 - 1, default=0),
    _f('calibration.tach_gain', 'tachometer gain (negative: leads reversed); |gain| >= 1e-3',
       'V/(rad/s)', -100.0, 100.0, default=1.0),
    _f('calibration.tach_offset', 'tachometer voltage at rest', 'V', -1.0, 1.0, default=0.0),
    _f('calibration.pot_offset', 'potentiometer angle that reads theta = 0 (~/zero sets it)',
       'rad', -1.5, 1.5, default=0.0),
    _f('calibration.pot_gain', 'potentiometer gain, theta = gain (angle - offset); |gain| >= '
       '1e-3', '', -100.0, 100.0, default=1.0),
    _f('calibration.dac_scale', 'DAC volts per volt of command u (negative reverses the '
       'motor); |scale| >= 1e-3', 'V/V', -10.0, 10.0, True, default=1.0),
    _f('limits.u_max', 'commands are clamped to +-u_max', 'V', 0.0, 10.0, default=10.0),
    _f('limits.phi_max', 'driver cut-off: output 0 while |phi| exceeds this', 'rad', 0.01,
       1000.0, default=3.5),
    _f('limits.theta_max', 'driver cut-off: output 0 while |theta| exceeds this', 'rad', 0.01,
       0.79, default=0.78),
    *REALTIME,
    RELIABLE_PUBLISHER,
    RECORD_TAP,
)

VIEWER = (
    ParamSpec('host', 'str', "address the Foxglove WebSocket server binds to ('0.0.0.0': "
              'every interface; the default keeps the view on this host)', read_only=True,
              default='127.0.0.1'),
    ParamSpec('port', 'int', 'TCP port of the Foxglove WebSocket server (0: any free port, '
              'reported in the log and the diagnostics)', low=0, high=65535, read_only=True,
              default=8765),
    _f('rate', 'rate at which each loop topic and the transforms are forwarded, on the '
       "samples' stamps (the loop runs at 1/period)", 'Hz', 1.0, 1000.0, default=100.0),
    ParamSpec('urdf_path', 'str', "URDF served as robot_description ('': the rig's, "
              'furuta_bringup/urdf/furuta.urdf)', read_only=True, default=''),
)

#: The built-in specs of every node: what paper.yaml and docs/parameters.md document.
BUILTIN_NODE_SPECS: dict[str, tuple[ParamSpec, ...]] = {
    'simulator': SIMULATOR,
    'theta_filter': THETA_FILTER,
    'controller': CONTROLLER,
    'friction_compensator': COMPENSATOR,
    'recorder': RECORDER,
    'driver': DRIVER,
    'viewer': VIEWER,
}


@cache
def compensator_specs() -> tuple[ParamSpec, ...]:
    """The friction_compensator node's specs with the registered compensators: ``method``
    allows every registered name, and every plugin's ``<name>.<param>`` is declared."""
    from .plugins import registry

    reg = registry()
    return (*(replace(s, choices=reg.names()) if s.name == 'method' else s
              for s in COMPENSATOR), *reg.specs())


class _NodeSpecs(Mapping[str, tuple[ParamSpec, ...]]):
    """Every node's specs; the compensator plugins are looked up at the first access to
    'friction_compensator' (furuta_core.plugins), not at import."""

    def __getitem__(self, node: str) -> tuple[ParamSpec, ...]:
        if node == 'friction_compensator':
            return compensator_specs()
        return BUILTIN_NODE_SPECS[node]

    def __iter__(self) -> Iterator[str]:
        return iter(BUILTIN_NODE_SPECS)

    def __len__(self) -> int:
        return len(BUILTIN_NODE_SPECS)


#: node name -> its declared specs, the registered compensator plugins' included.
NODE_SPECS: Mapping[str, tuple[ParamSpec, ...]] = _NodeSpecs()


# --- parameter files (overrides of the declared defaults) ---------------------------


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested YAML mapping -> dotted parameter names, as ROS parameter files do."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, Mapping):
            out.update(flatten(value, name + '.'))
        else:
            out[name] = value
    return out


class _RosYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading numbers as the ROS 2 parameter parser does: ``1e3`` is a
    double there (PyYAML alone reads it as a string), ``100`` an integer."""


_RosYamlLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$'),
    list('-+0123456789.'))

#: what stands for every node in a parameter file's node key (as ``/**``)
ALL_NODES = '/**'

#: parameters rclpy declares on every node itself, with their kinds
ROS_OWNED = {'use_sim_time': 'bool', 'start_type_description_service': 'bool'}
ROS_OWNED_PREFIX = 'qos_overrides.'


def _load_params_yaml(path: str | Path) -> Mapping[Any, Any]:
    """The YAML document of a parameter file; ParameterError (one line) if unreadable."""
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise ParameterError(f'cannot read parameter file {path}: {exc.strerror}') from None
    try:
        doc = yaml.load(text, Loader=_RosYamlLoader) or {}  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(exc, 'problem', None) or type(exc).__name__
        raise ParameterError(f'parameter file {path} is not valid YAML{where}: '
                             f'{problem}') from None
    if not isinstance(doc, Mapping):
        raise ParameterError(f'parameter file {path} must map node names to ros__parameters')
    return doc


def node_of_key(key: Any) -> str:
    """A parameter file's node key -> the node name it addresses, or ALL_NODES.

    The namespace is dropped (``/rig1/controller``, ``rig1/sub/controller``); ``/**``,
    ``**`` and a last part ``*`` or ``**`` (``/rig1/*``) address every node.
    """
    parts = [p for p in str(key).split('/') if p]
    if not parts or parts[-1] in ('*', '**'):
        return ALL_NODES
    return parts[-1]


def _entries(path: str | Path, doc: Mapping[Any, Any]
             ) -> list[tuple[Any, str, dict[str, Any]]]:
    """(node key, node name or ALL_NODES, flattened values) of every entry of ``doc``."""
    out = []
    for key, body in doc.items():
        if (not isinstance(body, Mapping) or set(body) != {'ros__parameters'}
                or not isinstance(body['ros__parameters'] or {}, Mapping)):
            raise ParameterError(f'{path}: node {key!r} must hold exactly one mapping, '
                                 'ros__parameters')
        out.append((key, node_of_key(key), flatten(body['ros__parameters'] or {})))
    return out


def read_params_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """A ROS 2 parameter file -> {node name: {dotted name: value}}.

    ``/**`` (all nodes) entries are merged under each node's own entries.
    Node keys may carry a namespace (``/rig1/controller``); only the last part is kept.
    """
    common: dict[str, Any] = {}
    nodes: dict[str, dict[str, Any]] = {}
    for _key, node, values in _entries(path, _load_params_yaml(path)):
        if node == ALL_NODES:
            common.update(values)
        else:
            nodes.setdefault(node, {}).update(values)
    return {name: {**common, **values} for name, values in nodes.items()} | {ALL_NODES: common}


def node_overrides(paths: Iterable[str | Path]) -> dict[str, dict[str, Any]]:
    """What the parameter files ``paths`` give each node, later files winning: the node's own
    entries over the ``/**`` ones, only the parameters the node declares (a ``/**`` entry is
    for whichever nodes declare it). Each file is checked first (:func:`check_params_file`).
    """
    out: dict[str, dict[str, Any]] = {}
    for path in paths:
        check_params_file(path)
        tree = read_params_file(path)
        common = tree.get(ALL_NODES, {})
        for node, specs in NODE_SPECS.items():
            names = {s.name for s in specs}
            picked = {k: v for k, v in {**common, **tree.get(node, {})}.items() if k in names}
            if picked:
                out.setdefault(node, {}).update(picked)
    return out


def check_params_file(path: str | Path) -> None:
    """Refuse a parameter file a node would misread or silently ignore.

    ParameterError (one line naming the file, the node and the parameter, and what is
    allowed) for YAML the ROS parser rejects, an unknown node, a parameter the node does
    not declare (``/**``: that no node declares), or a value of the wrong type or out of
    range, including an integer where ROS needs a double (``100`` for ``100.0``).
    """
    for key, node, values in _entries(path, _load_params_yaml(path)):
        if node != ALL_NODES and node not in NODE_SPECS:
            raise ParameterError(f'{path}: unknown node {key!r}; the nodes are '
                                 f'{", ".join(NODE_SPECS)} (any namespace), or /** for all')
        specs = [s for n, group in NODE_SPECS.items() if node in (ALL_NODES, n)
                 for s in group]
        for name, value in values.items():
            where = f'{path}: node {key!r}'
            matching = [s for s in specs if s.name == name]
            if not matching and name in ROS_OWNED:
                matching = [ParamSpec(name, ROS_OWNED[name], 'rclpy')]
            if not matching and not name.startswith(ROS_OWNED_PREFIX):
                known = sorted({s.name for s in specs} | ROS_OWNED.keys())
                close = difflib.get_close_matches(name, known, n=1)
                hint = f' (did you mean {close[0]!r}?)' if close else ''
                if node in (ALL_NODES, 'friction_compensator'):
                    hint = _plugin_hint(name) or hint
                raise ParameterError(f'{where} has no parameter {name!r}{hint}; its parameters '
                                     f'are {", ".join(known)}')
            for spec in matching:
                check_file_value(spec, value, where)


def _plugin_hint(name: str) -> str:
    """Why ``name`` is unknown if a compensator plugin that did not load would declare it."""
    from .plugins import registry

    reason = registry().broken.get(name.split('.', 1)[0])
    return f' (the compensator plugin that would declare it cannot be used: {reason})' \
        if reason else ''


def check_file_value(spec: ParamSpec, value: Any, where: str) -> ParamValue:
    """``spec.validate(value)`` with the ROS parser's typing: no integer for a double, no
    double for an integer. ParameterError names ``where``, the parameter and what is allowed."""
    unit = f' {spec.unit}' if spec.unit else ''
    allowed = f'; allowed: {spec.range_text()}{unit}'
    items = value if isinstance(value, list) else [value]
    ints = [v for v in items if isinstance(v, int) and not isinstance(v, bool)]
    if spec.kind in ('float', 'float_array') and ints:
        raise ParameterError(f'{where}: parameter {spec.name!r}={value!r} is an integer; a '
                             f'double parameter needs a decimal point (e.g. '
                             f'{float(ints[0])!r}){allowed}')
    if spec.kind == 'int' and isinstance(value, float):
        raise ParameterError(f'{where}: parameter {spec.name!r}={value!r} must be an integer '
                             f'(no decimal point){allowed}')
    try:
        return spec.validate(value)
    except ParameterError as exc:
        raise ParameterError(f'{where}: {exc}{allowed}') from None


@cache
def paper_defaults() -> dict[str, dict[str, ParamValue]]:
    """Every node's defaults, validated: the values declared with its specs (the paper's;
    a compensator plugin's: its own declared ones). Every spec must declare one."""
    out: dict[str, dict[str, ParamValue]] = {}
    for node, specs in NODE_SPECS.items():
        missing = sorted(s.name for s in specs if s.default is None)
        if missing:
            raise ParameterError(f'node {node!r} declares no default for {missing}')
        out[node] = {s.name: s.validate(s.default) for s in specs}
    return out


def params_yaml() -> str:
    """furuta_bringup/config/paper.yaml: every default as a ROS 2 parameter file.

    Generated from the specs (``furuta params --yaml``), so it can never disagree with
    them; a parameter every node that declares it shares goes under ``/**``. Nothing
    needs it (the nodes declare these defaults themselves): it is the explicit form.
    """
    defaults = paper_defaults()
    owners: dict[str, list[str]] = {}
    for node, values in defaults.items():
        for name in values:
            owners.setdefault(name, []).append(node)
    shared = sorted(n for n, nodes in owners.items()
                    if len(nodes) > 1 and len({repr(defaults[m][n]) for m in nodes}) == 1)
    specs = {s.name: s for node_specs in NODE_SPECS.values() for s in node_specs}

    def block(node: str, names: Sequence[str]) -> list[str]:
        lines = [f'{node}:', '  ros__parameters:']
        for name in names:
            spec = specs[name] if node == ALL_NODES else next(
                s for s in NODE_SPECS[node] if s.name == name)
            value = defaults[owners[name][0]][name] if node == ALL_NODES else \
                defaults[node][name]
            unit = f' [{spec.unit}]' if spec.unit else ''
            lines.append(f'    {name}: {_yaml_value(value)}  # {spec.description}{unit}')
        return lines

    out = ["# Every node's defaults as a parameter file, generated from the parameter specs",
           '# (src/furuta_core/params.py) by `furuta params --yaml`; do not edit: the specs are',
           '# the one place defaults come from, and this file only restates them.',
           "# Equation numbers are the paper's (shared/paper). Units: rad, rad/s, V, s."]
    out += block(ALL_NODES, shared)
    plugin_prefixes = _plugin_prefixes()
    for node in NODE_SPECS:
        own = [s.name for s in NODE_SPECS[node] if s.name not in shared
               and not s.name.startswith(plugin_prefixes)]
        if own:
            out += [''] + block(node, own)
    return '\n'.join(out) + '\n'


def _plugin_prefixes() -> tuple[str, ...]:
    """Parameter prefixes of installed plugins that are not built-ins (not in paper.yaml)."""
    from .plugins import registry
    reg = registry()
    return tuple(f'{name}.' for name, c in reg.compensators.items() if not c.builtin)


def _yaml_value(value: ParamValue) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, str):
        plain = value.replace('_', '').replace('/', '').replace('.', '')
        return value if plain.isalnum() and not plain.isdigit() else repr(value)
    if isinstance(value, list):
        return '[' + ', '.join(repr(float(v)) for v in value) + ']'
    return repr(value)


def resolve(node: str, overrides: Mapping[str, Any] | None = None) -> dict[str, ParamValue]:
    """The declared defaults of ``node`` with ``overrides`` applied and validated."""
    specs = {s.name: s for s in NODE_SPECS[node]}
    values = dict(paper_defaults()[node])
    for name, value in (overrides or {}).items():
        if name not in specs:
            raise ParameterError(f'node {node!r} has no parameter {name!r}')
        values[name] = specs[name].validate(value)
    return values


# --- typed access to a resolved parameter dict (the frozen snapshot's building blocks) --

def get_float(values: Mapping[str, ParamValue], name: str) -> float:
    """values[name] as float (ParameterError if missing or not a number)."""
    value = values.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f'parameter {name!r} must be a number, got {value!r}')
    return float(value)


def get_int(values: Mapping[str, ParamValue], name: str) -> int:
    """values[name] as int."""
    value = get_float(values, name)
    if not value.is_integer():
        raise ParameterError(f'parameter {name!r} must be an integer, got {value!r}')
    return int(value)


def get_str(values: Mapping[str, ParamValue], name: str) -> str:
    """values[name] as str."""
    value = values.get(name)
    if not isinstance(value, str):
        raise ParameterError(f'parameter {name!r} must be a string, got {value!r}')
    return value


def get_bool(values: Mapping[str, ParamValue], name: str) -> bool:
    """values[name] as bool."""
    value = values.get(name)
    if not isinstance(value, bool):
        raise ParameterError(f'parameter {name!r} must be true or false, got {value!r}')
    return value


def get_floats(values: Mapping[str, ParamValue], name: str) -> list[float]:
    """values[name] as a list of floats (None, i.e. an unset array, reads as [])."""
    value = values.get(name)
    if value is None:
        return []
    if not isinstance(value, (list, tuple)):
        raise ParameterError(f'parameter {name!r} must be a list of numbers, got {value!r}')
    return [float(v) for v in value]


def params_markdown(plugins: bool = False) -> str:
    """The tables of docs/parameters.md, from the specs (defaults included).

    ``plugins``: the friction_compensator table as the node declares it, with the
    installed compensator plugins' ``method`` names and parameters (``furuta params``);
    else the built-in specs only, as docs/parameters.md documents them.
    """
    defaults = paper_defaults()
    lines: list[str] = []
    for node, specs in (NODE_SPECS if plugins else BUILTIN_NODE_SPECS).items():
        lines += [f'#### `{node}`', '',
                  '| parameter | default | allowed | unit | runtime | description |',
                  '|---|---|---|---|---|---|']
        for s in specs:
            default = defaults.get(node, {}).get(s.name, '')
            shown = 'true' if default is True else 'false' if default is False else default
            lines.append(f'| `{s.name}` | `{shown!s}` | {s.range_text()} | {s.unit} | '
                         f'{"read-only" if s.read_only else "yes"} | {s.description} |')
        lines.append('')
    return '\n'.join(lines)
