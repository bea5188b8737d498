"""A test fixture: a furuta_core Trajectory written as a bag with the node graph's schema.

Moved out of furuta_bringup.bagio (nothing shipped writes synthetic bags); the schema is
bagio's (its constants are imported, so reader and fixture cannot drift apart).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from furuta_bringup.bagio import (
    BAG_VERSION,
    CLOCK_TYPE,
    DIAGNOSTICS_TYPE,
    JOINT_STATE,
    RUN_INFO_KEY,
    RUN_INFO_TOPIC,
    STORAGES,
    STRING_TYPE,
    BagError,
    IntArray,
    _typestore,
    project_version,
)
from furuta_core.contract import JOINTS, LOOP_TOPICS


def _qos(reliable: bool, depth: int, transient: bool = False) -> Any:
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth,
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def write_trajectory_bag(traj: Any, path: str | Path, storage: str = 'mcap', *,
                         namespace: str = '', mode: str = 'lockstep',
                         run_info: Mapping[str, Any] | None | bool = True,
                         parameters: Mapping[str, Mapping[str, Any]] | None = None,
                         latency_ns: int | Sequence[int] | IntArray = 300_000,
                         wall_start_ns: int | None = None,
                         omit_topics: Iterable[str] = (),
                         drop: Mapping[str, Iterable[int]] | None = None,
                         diagnostics: bool = True, fault_reason: str = '',
                         inject: Mapping[str, Iterable[tuple[int, bytes]]] | None = None
                         ) -> Path:
    """Write a furuta_core Trajectory as a bag with the node graph's schema; returns the path.

    Per sample k (stamp t_k = 1 s + t[k] in lockstep, wall_start + t[k] in realtime):
    /joint_states (phi, theta raw (traj.meta['theta_raw'], else NaN), phi_dot, NaN),
    /ground_truth (true state at t_k; effort = friction and DAC-applied u of the interval
    that ended at t_k, the simulator node's convention), /clock (lockstep), /state,
    /linear_control (frame_id = supervisor state), /friction_estimate, /command (frame_id
    = supervisor state); /diagnostics of the four nodes once per s; /furuta/run_info
    once, and the same JSON in custom_data['furuta.run_info'].

    storage: 'mcap' | 'sqlite3'. namespace: prefix of the loop topics (e.g. '/rig1').
    run_info: True (built from traj.meta, ``parameters`` and ``mode``), a mapping (written
    as is) or None/False (none: like ``ros2 bag record``). latency_ns: command receive time
    minus stamp (scalar or per sample; earlier hops get fractions of it). omit_topics:
    relative names not to write. drop: {relative topic: sample indices} not to write.
    fault_reason: the controller's diagnostics fault_reason while the trajectory is in FAULT.
    inject: {relative topic: [(k, raw bytes), ...]}: messages written as they are after
    sample k's (malformed CDR, as a hostile publisher's would be recorded).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

    from furuta_core.closed_loop import STATE_CODES
    from furuta_core.sensors import Dac

    if storage not in STORAGES:
        raise BagError(f'storage {storage!r} is not allowed: one of {", ".join(STORAGES)}')
    if mode not in ('lockstep', 'realtime'):
        raise BagError(f"mode {mode!r} is not allowed: 'lockstep' or 'realtime'")
    path = Path(path)
    if path.exists():
        raise BagError(f'{path} exists already; a bag is never overwritten')
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    omit = set(omit_topics)
    unknown = omit - set(LOOP_TOPICS) - {'diagnostics', 'clock', RUN_INFO_TOPIC}
    if unknown:
        raise BagError(f'omit_topics {sorted(unknown)} are not topics of the schema')
    drops = {k: set(v) for k, v in (drop or {}).items()}
    injected: dict[int, list[tuple[str, bytes]]] = {}
    for name, items in (inject or {}).items():
        for k, raw in items:
            injected.setdefault(int(k), []).append((name, bytes(raw)))
    n = int(traj.t.shape[0])
    lat = np.broadcast_to(np.asarray(latency_ns, dtype=np.int64), (n,))
    wall0 = time.time_ns() if wall_start_ns is None else int(wall_start_ns)
    t_ns = np.rint(np.asarray(traj.t) * 1e9).astype(np.int64)
    stamp0 = 1_000_000_000 if mode == 'lockstep' else wall0
    stamps = stamp0 + t_ns
    wall = wall0 + t_ns
    names = {code: state.value for state, code in STATE_CODES.items()}
    theta_raw = traj.meta.get('theta_raw')
    theta_raw = (np.asarray(theta_raw, dtype=np.float64) if theta_raw is not None
                 else np.full(n, math.nan))
    dac = Dac()
    applied = np.array([dac.to_si(dac.to_raw(float(v))) for v in traj.u])

    info: dict[str, Any] | None
    if run_info is True:
        info = {'compensator': traj.meta.get('compensator'), 'mode': mode,
                'project_version': project_version(),
                'start_time': datetime.fromtimestamp(wall0 * 1e-9, UTC).isoformat(),
                'parameters': dict(parameters or traj.meta.get('parameters') or {}),
                'source': 'tests/analysis/trajectory_bag.py'}
        if 'excitation' in traj.meta:
            info['excitation'] = traj.meta['excitation']
    elif run_info is False or run_info is None:
        info = None
    else:
        info = dict(run_info)

    ts = _typestore()
    m = ts.types
    header = m['std_msgs/msg/Header']
    stamp_t = m['builtin_interfaces/msg/Time']

    def hdr(stamp: int, frame: str = '') -> Any:
        return header(stamp=stamp_t(sec=int(stamp // 1_000_000_000),
                                    nanosec=int(stamp % 1_000_000_000)), frame_id=frame)

    def joint(stamp: int, frame: str, names_: list[str], pos: Sequence[float],
              vel: Sequence[float], eff: Sequence[float]) -> Any:
        return m[JOINT_STATE](header=hdr(stamp, frame), name=names_,
                              position=np.asarray(pos, dtype=np.float64),
                              velocity=np.asarray(vel, dtype=np.float64),
                              effort=np.asarray(eff, dtype=np.float64))

    writer = Writer(path, version=BAG_VERSION, storage_plugin=(
        StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3))
    if info is not None:
        writer.set_custom_data(RUN_INFO_KEY, json.dumps(info))
    try:
        writer.open()
    except WriterError as exc:
        raise BagError(f'cannot create the bag {path}: {exc}') from None
    control = _qos(False, 5)
    conns: dict[str, Any] = {}
    for name in LOOP_TOPICS:
        if name not in omit:
            conns[name] = writer.add_connection(f'{ns}/{name}', JOINT_STATE, typestore=ts,
                                                offered_qos_profiles=[control])
    if mode == 'lockstep' and 'clock' not in omit:
        conns['clock'] = writer.add_connection('/clock', CLOCK_TYPE, typestore=ts,
                                               offered_qos_profiles=[_qos(True, 10)])
    if diagnostics and 'diagnostics' not in omit:
        conns['diagnostics'] = writer.add_connection(
            '/diagnostics', DIAGNOSTICS_TYPE, typestore=ts, offered_qos_profiles=[_qos(True, 10)])
    if info is not None and RUN_INFO_TOPIC not in omit:
        conns[RUN_INFO_TOPIC] = writer.add_connection(
            f'{ns}/{RUN_INFO_TOPIC}', STRING_TYPE, typestore=ts,
            offered_qos_profiles=[_qos(True, 1, transient=True)])

    def put(name: str, k: int, receive: int, msg: Any) -> None:
        if name in conns and k not in drops.get(name, ()):
            writer.write(conns[name], int(receive),
                         ts.serialize_cdr(msg, conns[name].msgtype))

    try:
        if RUN_INFO_TOPIC in conns:
            writer.write(conns[RUN_INFO_TOPIC], int(wall[0]) - 1,
                         ts.serialize_cdr(m[STRING_TYPE](data=json.dumps(info)), STRING_TYPE))
        period = float(np.median(np.diff(traj.t))) if n > 1 else 1e-3
        diag_every = max(1, int(round(1.0 / period)))
        for k in range(n):
            s = int(stamps[k])
            lk = int(lat[k])
            state = names[int(traj.supervisor[k])]
            x = traj.x[k]
            put('joint_states', k, wall[k] + lk // 4,
                joint(s, '', list(JOINTS), (x[0], theta_raw[k]), (x[1], math.nan), ()))
            prev_f = float(traj.friction[k - 1]) if k else 0.0
            prev_u = float(applied[k - 1]) if k else 0.0
            tr = traj.truth[k]
            put('ground_truth', k, wall[k] + lk // 4,
                joint(s, '', list(JOINTS), (tr[0], tr[2]), (tr[1], tr[3]), (prev_f, prev_u)))
            if 'clock' in conns:
                writer.write(conns['clock'], int(wall[k]),
                             ts.serialize_cdr(m[CLOCK_TYPE](clock=hdr(s).stamp), CLOCK_TYPE))
            put('state', k, wall[k] + lk // 2,
                joint(s, '', list(JOINTS), (x[0], x[2]), (x[1], x[3]), ()))
            put('linear_control', k, wall[k] + (3 * lk) // 4,
                joint(s, state, ['arm'], (), (), (traj.u_bar[k],)))
            put('friction_estimate', k, wall[k] + lk,
                joint(s, '', ['arm'], (), (), (traj.f_hat[k],)))
            put('command', k, wall[k] + lk, joint(s, state, ['arm'], (), (), (traj.u[k],)))
            for name, raw in injected.get(k, ()):
                writer.write(conns[name], int(wall[k]) + lk, raw)
            if 'diagnostics' in conns and (k + 1) % diag_every == 0:
                _write_diagnostics(writer, conns['diagnostics'], ts, hdr(s), int(wall[k]) + lk,
                                   ns, k + 1, state, fault_reason, mode)
    except BaseException:
        writer.close()
        raise
    writer.close()
    return path


def _write_diagnostics(writer: Any, conn: Any, ts: Any, header: Any, receive: int, ns: str,
                       samples: int, state: str, fault_reason: str, mode: str) -> None:
    m = ts.types
    kv = m['diagnostic_msgs/msg/KeyValue']
    status = m['diagnostic_msgs/msg/DiagnosticStatus']
    reports: dict[str, tuple[int, str, dict[str, Any]]] = {
        'simulator': (0, 'running', {'state': 'running', 'mode': mode, 'samples': samples,
                                     'commands': samples, 'dropped_commands': 0, 'misses': 0,
                                     'overruns': 0, 'watchdog_zeroed': 0,
                                     'rejected_non_finite': 0}),
        'theta_filter': (0, 'ok', {'received': samples, 'dropped': 0}),
        'controller': ({'balancing': 0, 'fault': 2}.get(state, 1), state,
                       {'state': state, 'fault_reason': fault_reason if state == 'fault' else '',
                        'received': samples, 'dropped': 0, 'overruns': 0}),
        'friction_compensator': (0, 'ok', {'states': samples, 'dropped_states': 0,
                                           'dropped_controls': 0}),
    }
    for i, (node, (level, message, values)) in enumerate(reports.items()):
        st = status(level=level, name=f'{ns}/{node}', message=message,
                    hardware_id=f'{ns}/{node}',
                    values=[kv(key=k, value=str(v)) for k, v in values.items()])
        msg = m[DIAGNOSTICS_TYPE](header=header, status=[st])     # one array per node
        writer.write(conn, receive + i, ts.serialize_cdr(msg, DIAGNOSTICS_TYPE))
