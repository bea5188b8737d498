"""Reading rosbag2 bags of the Furuta loop.

``load_run(path)`` reads any rosbag2 bag of the loop topics: a bag directory with
``metadata.yaml`` (MCAP or SQLite3 storage, as written by our recorder or by
``ros2 bag record``), a bare ``.mcap`` / ``.db3`` file, or a bag directory whose recorder
was killed before it wrote ``metadata.yaml`` (its one storage file is read directly).
Messages are decoded with rosbags' ROS 2 Jazzy type store (or the definitions the bag
carries).

Samples: one sample is a /state message and the /linear_control message with the same
header stamp (the Table 1 signals); every other loop topic is aligned to those stamps by
its header stamp, NaN (or '') where it has no message for a sample. ``t`` is the stamp
minus the first sample's stamp, in s. Drops are counted from the stamps of each topic
on the sampling grid (furuta_core.analysis.stamp_gaps / loop_drops), not from the
recorder's receive times; the receive times (the bag's record timestamps, wall clock) are
kept per topic for latency.

The topic names may carry a namespace (``/rig1/state``): the prefix in front of the
known names is detected; /diagnostics and /clock are looked up under it and at the root.
Run metadata is the JSON of the bag's ``custom_data['furuta.run_info']`` or, failing
that, of the /furuta/run_info message; a bag without it (``ros2 bag record``) still
loads, with what is unknown listed in ``RunData.unknowns``.

(The recorder writes the bags: recorder_node.py and bagwriter.py; tests write synthetic
ones with tests/analysis/trajectory_bag.py.)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import struct
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from numpy.typing import NDArray

from furuta_core.analysis import StampGaps, align_to, loop_drops, stamp_gaps
from furuta_core.contract import DRIVE, LOOP_TOPICS
from furuta_core.errors import FurutaError
from furuta_ros.cdr import decode_joint_state as _decode

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Loop topics (relative to the namespace) and their message type.
JOINT_STATE = 'sensor_msgs/msg/JointState'
DIAGNOSTICS_TYPE = 'diagnostic_msgs/msg/DiagnosticArray'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
STRING_TYPE = 'std_msgs/msg/String'
RUN_INFO_TOPIC = 'furuta/run_info'
RUN_INFO_KEY = 'furuta.run_info'
SUMMARY_KEY = 'furuta.recorder_summary'
STATUS_CHECK_KEY = 'furuta.status_check'         # recorder_node.STATUS_CHECK_KEY
NODE_PARAMETERS_KEY = 'furuta.node_parameters'   # recorder_node.NODE_PARAMETERS_KEY
STATUS_MAC_KEY = 'run.mac'                       # furuta_ros.diagnostics.STATUS_MAC_KEY
MAC_TAG_LENGTH = 16                              # furuta_ros.diagnostics.MAC_TAG_LENGTH
#: What ``load_run`` needs by default: the Table 1 signals.
REQUIRED = ('state', 'linear_control')
STORAGES = ('mcap', 'sqlite3')
BAG_VERSION: Literal[9] = 9
DEFAULT_PERIOD_NS = 1_000_000


class BagError(FurutaError):
    """A bag cannot be used: the message says what is wrong and what is expected."""


def _typestore() -> Any:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


# --- reading ----------------------------------------------------------------------------

@dataclass(frozen=True)
class DiagStatus:
    """One DiagnosticStatus of a /diagnostics message (times in ns)."""

    receive_ns: int
    stamp_ns: int
    name: str
    level: int
    message: str
    values: dict[str, str]
    #: passed the recorder's check under the run's token (None: the bag has no verdicts)
    authentic: bool | None = None


@dataclass
class RunData:
    """One recorded run, aligned per sample (rad, rad/s, V; t in s from the first sample)."""

    path: Path
    storage: str                        # 'mcap' | 'sqlite3'
    namespace: str                      # '' or e.g. '/rig1'
    stamps_ns: IntArray                 # header stamp t_k of each sample
    t: FloatArray
    phi: FloatArray                     # /state: the state x the controller used
    phi_dot: FloatArray
    theta: FloatArray                   # filtered
    theta_dot: FloatArray               # filtered
    phi_raw: FloatArray                 # /joint_states (encoder)
    phi_dot_raw: FloatArray             # /joint_states (tachometer)
    theta_raw: FloatArray               # /joint_states (potentiometer)
    u_bar: FloatArray                   # /linear_control
    supervisor: NDArray[np.str_]        # /linear_control frame_id
    f_hat: FloatArray                   # /friction_estimate
    u: FloatArray                       # /command (after clamp and gating)
    truth: dict[str, FloatArray] | None     # /ground_truth: phi, theta, phi_dot, theta_dot,
    #                                         friction, applied_u (simulator only)
    receive_ns: dict[str, IntArray]     # per loop topic: record time per sample (-1: none)
    topic_stamps: dict[str, IntArray]   # per loop topic: every header stamp, arrival order
    topic_receive: dict[str, IntArray]  # per loop topic: every record time, arrival order
    topics: dict[str, tuple[str, int]]  # every topic of the bag: (type, message count)
    period_ns: int
    drops: dict[str, StampGaps]         # per loop topic present
    dropped: int                        # samples missing from some loop topic (overlap span)
    diagnostics: list[DiagStatus]
    run_info: dict[str, Any] | None
    mode: str | None                    # 'lockstep' | 'realtime' | None (unknown)
    compensator: str | None
    unknowns: list[str] = field(default_factory=list)
    recorder_summary: dict[str, Any] | None = None     # the recorder's own tally, if any
    undecodable: dict[str, int] = field(default_factory=dict)  # topic -> messages skipped
    #: the recorder's verdicts on /diagnostics (STATUS_CHECK_KEY), None if it made none
    status_check: dict[str, Any] | None = None
    #: node -> {parameter: value} the run used: what each node reported when the recorder
    #: asked (NODE_PARAMETERS_KEY), over run_info's (what the launcher meant to give)
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: changes the nodes announced during the run: {stamp_ns, node, name, value}
    parameter_changes: list[dict[str, Any]] = field(default_factory=list)

    @property
    def samples(self) -> int:
        """Number of aligned samples."""
        return int(self.t.shape[0])

    @property
    def balancing(self) -> NDArray[np.bool_]:
        """Per sample: the supervisor state was the one that drives (contract.DRIVE)."""
        out: NDArray[np.bool_] = self.supervisor == DRIVE
        return out

    @property
    def label(self) -> str:
        """A short name: the bag directory (or file stem)."""
        return self.path.stem if self.path.is_file() else self.path.name


@dataclass
class _Topic:
    stamps: list[int] = field(default_factory=list)
    receive: list[int] = field(default_factory=list)
    rows: list[tuple[float, ...]] = field(default_factory=list)
    frames: list[str] = field(default_factory=list)


def _storage_target(path: Path) -> tuple[Path, str, Path | None]:
    """(what rosbags opens, storage name, metadata.yaml or None) for a user path."""
    if not path.exists():
        raise BagError(f'{path}: no such file or directory; expected a rosbag2 bag '
                       '(a directory with metadata.yaml, or a .mcap / .db3 file)')
    suffix_storage = {'.mcap': 'mcap', '.db3': 'sqlite3'}
    if path.is_file():
        if path.name == 'metadata.yaml':
            return _storage_target(path.parent)
        if path.suffix in suffix_storage:
            return path, suffix_storage[path.suffix], None
        raise BagError(f'{path} is not a rosbag2 bag: expected a bag directory with '
                       'metadata.yaml, or a .mcap / .db3 storage file')
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            doc = yaml.safe_load(meta.read_text()) or {}
            ident = doc['rosbag2_bagfile_information']['storage_identifier']
        except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
            raise BagError(f'{meta} is not a valid rosbag2 metadata file ({exc}); expected '
                           'rosbag2_bagfile_information with a storage_identifier') from None
        if ident not in STORAGES:
            raise BagError(f'{path}: storage {ident!r} is not supported; allowed: '
                           f'{", ".join(STORAGES)}')
        return path, str(ident), meta
    files = sorted(p for p in path.iterdir() if p.suffix in suffix_storage)
    if len(files) == 1:
        return files[0], suffix_storage[files[0].suffix], None
    if not files:
        raise BagError(f'{path} is not a rosbag2 bag: no metadata.yaml and no .mcap or .db3 '
                       'file in it')
    raise BagError(f'{path} has no metadata.yaml and {len(files)} storage files '
                   f'({", ".join(p.name for p in files)}); give one of them')


def _custom_data(meta: Path | None, key: str) -> str | None:
    if meta is None:
        return None
    try:
        doc = yaml.safe_load(meta.read_text()) or {}
        custom = doc['rosbag2_bagfile_information'].get('custom_data') or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError):
        return None
    value = custom.get(key) if isinstance(custom, Mapping) else None
    return value if isinstance(value, str) else None


def _detect_namespace(topics: Mapping[str, Any], require: Sequence[str],
                      namespace: str | None, path: Path) -> str:
    if namespace is not None:
        ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
        missing = [f'{ns}/{n}' for n in require if f'{ns}/{n}' not in topics]
        if missing:
            raise BagError(f'{path}: the bag has no {", ".join(missing)} (namespace {ns or "/"}); '
                           f'its topics: {", ".join(sorted(topics)) or "none"}')
        return ns
    prefixes: set[str] = set()
    for topic in topics:
        for name in LOOP_TOPICS:
            if topic.endswith('/' + name):
                prefixes.add(topic[:-len(name) - 1])
    complete = sorted(p for p in prefixes if all(f'{p}/{n}' in topics for n in require))
    if len(complete) == 1:
        return complete[0]
    if len(complete) > 1:
        raise BagError(f'{path}: the bag holds the loop of several namespaces '
                       f'({", ".join(p or "/" for p in complete)}); choose one with --namespace')
    need = ', '.join('/' + n for n in require) or '(any loop topic)'
    found = ', '.join(sorted(topics)) or 'none'
    raise BagError(f'{path}: the bag lacks the needed topics {need} (under any namespace); '
                   f'its topics: {found}')


def _joint_index(names: Sequence[str], joint: str, position: int) -> int:
    try:
        return list(names).index(joint)
    except ValueError:
        return position


def _pick(values: Any, index: int) -> float:
    try:
        return float(values[index])
    except (IndexError, TypeError):
        return math.nan


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def load_run(path: str | Path, *, namespace: str | None = None,
             require: Sequence[str] = REQUIRED, fast_cdr: bool = True) -> RunData:
    """Read and align one bag (see the module docstring); BagError if it cannot be used.

    namespace: the loop's namespace ('' for none; None: detect). require: loop topics
    (relative names) the caller needs; their absence is an error naming them. fast_cdr:
    decode JointState with :func:`decode_joint_state` (False: rosbags' deserializer only).
    """
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag2 import ReaderError

    path = Path(path)
    target, storage, meta = _storage_target(path)
    unknowns: list[str] = []
    if meta is None and target != path:
        unknowns.append(f'metadata.yaml is missing (recorder killed?): read {target.name} '
                        'directly')
    with _rosbag2_path(target) as openable:
        try:
            reader = AnyReader([openable], default_typestore=_typestore())
            reader.open()
        except (AnyReaderError, ReaderError, OSError, ValueError, KeyError) as exc:
            raise BagError(f'{path} cannot be read as a rosbag2 bag: {exc}') from None
        try:
            return _read(reader, path, storage, meta, namespace, require, unknowns, fast_cdr)
        finally:
            reader.close()


@contextlib.contextmanager
def _rosbag2_path(target: Path) -> Iterator[Path]:
    """``target``, or a link to it that rosbags opens as rosbag2.

    rosbags' AnyReader takes any path whose name ends in ``.bag`` for a ROS 1 bag file, so
    a rosbag2 directory named so (``furuta run --bag run.bag``, as ``ros2 bag record -o``
    allows) failed with 'Is a directory'; a link of another name in a temporary directory
    opens it as the rosbag2 bag it is.
    """
    if not (target.is_dir() and target.suffix == '.bag'):
        yield target
        return
    with tempfile.TemporaryDirectory(prefix='furuta-bag-') as tmp:
        link = Path(tmp) / target.stem
        link.symlink_to(target.resolve(), target_is_directory=True)
        yield link


def _read(reader: Any, path: Path, storage: str, meta: Path | None, namespace: str | None,
          require: Sequence[str], unknowns: list[str], fast_cdr: bool) -> RunData:
    topics = {c.topic: c.msgtype for c in reader.connections}
    counts: dict[str, int] = {}
    for c in reader.connections:
        counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
    ns = _detect_namespace(topics, require, namespace, path)
    wanted: dict[str, str] = {}
    for name in LOOP_TOPICS:
        topic = f'{ns}/{name}'
        if topic in topics:
            if topics[topic] != JOINT_STATE:
                raise BagError(f'{path}: {topic} has type {topics[topic]}; expected '
                               f'{JOINT_STATE}')
            wanted[topic] = name
    for name, typ in (('diagnostics', DIAGNOSTICS_TYPE), ('clock', CLOCK_TYPE),
                      (RUN_INFO_TOPIC, STRING_TYPE)):
        for topic in dict.fromkeys((f'{ns}/{name}', f'/{name}')):
            if topics.get(topic) == typ:
                wanted[topic] = name
                break

    data = {name: _Topic() for name in LOOP_TOPICS}
    diagnostics: list[DiagStatus] = []
    clock_count = 0
    run_info_text = _custom_data(meta, RUN_INFO_KEY)
    run_info_topic_text: str | None = None
    undecodable: dict[str, int] = {}
    conns = [c for c in reader.connections if c.topic in wanted]
    try:
        for conn, timestamp, raw in reader.messages(connections=conns):
            name = wanted[conn.topic]
            try:
                js = decode_joint_state(raw) if fast_cdr and name in data else None
                if js is None:
                    msg = reader.deserialize(raw, conn.msgtype)
                    if name in data:
                        js = _joint_fields(msg)
            except Exception:  # noqa: BLE001 - anyone on the domain may publish garbage
                # the recorder stores what arrived, undecodable or not: skipped, counted
                undecodable[conn.topic] = undecodable.get(conn.topic, 0) + 1
                continue
            if js is not None:
                _append(data[name], name, js, int(timestamp))
                continue
            if name == 'diagnostics':
                stamp = _stamp_ns(msg.header)
                for st in msg.status:
                    diagnostics.append(DiagStatus(
                        int(timestamp), stamp, str(st.name), int(st.level), str(st.message),
                        {str(kv.key): str(kv.value) for kv in st.values}))
                continue
            if name == 'clock':
                clock_count += 1
                continue
            if name == RUN_INFO_TOPIC:
                if run_info_topic_text is None:
                    run_info_topic_text = str(msg.data)
    except Exception as exc:  # rosbags raises many types for truncated or corrupt data
        from rosbags.highlevel import AnyReaderError
        from rosbags.rosbag2 import ReaderError
        if isinstance(exc, (AnyReaderError, ReaderError, ValueError, KeyError, EOFError,
                            OSError)):
            raise BagError(f'{path}: cannot decode the messages ({exc}); expected standard '
                           'CDR messages of the loop topics') from None
        raise

    # --- run info ---------------------------------------------------------------------
    run_info: dict[str, Any] | None = None
    for source, text in (('metadata custom_data', run_info_text),
                         (f'{ns}/{RUN_INFO_TOPIC}', run_info_topic_text)):
        if text is None:
            continue
        try:
            parsed = json.loads(text)
        except ValueError:
            unknowns.append(f'run_info in {source} is not valid JSON: ignored')
            continue
        if isinstance(parsed, dict):
            run_info = parsed
            break
        unknowns.append(f'run_info in {source} is not a JSON object: ignored')
    if run_info is None:
        unknowns.append('no run_info in the bag (not recorded by furuta run --bag?): '
                        'compensator, mode, parameters and project version are unknown')

    # --- samples ----------------------------------------------------------------------
    for name in require:
        if not data[name].stamps:
            raise BagError(f'{path}: {ns}/{name} has no messages; the analysis needs '
                           f'{", ".join(f"{ns}/{n}" for n in require)}')
    arrays = {name: _arrays(d) for name, d in data.items() if d.stamps}
    # the samples are those of the state and linear control, else of the first topic
    # required, else (nothing required) of the first loop topic that has messages
    ref_names = ([n for n in REQUIRED if n in arrays] or list(require[:1])
                 or [n for n in LOOP_TOPICS if n in arrays][:1])
    if not ref_names:
        raise BagError(f'{path}: no loop topic ({", ".join(f"{ns}/{n}" for n in LOOP_TOPICS)}) '
                       'has messages: nothing to analyse')
    ref = arrays[ref_names[0]][0]
    ref = np.unique(ref)
    for name in ref_names[1:]:
        ref = np.intersect1d(ref, arrays[name][0])
    if ref.size == 0:
        raise BagError(f'{path}: {" and ".join(f"{ns}/{n}" for n in ref_names)} have no '
                       'header stamp in common: no complete sample')

    def col(name: str, j: int) -> FloatArray:
        if name not in arrays:
            return np.full(ref.size, math.nan)
        stamps, _, rows, _ = arrays[name]
        out: FloatArray = align_to(ref, stamps, rows[:, j])
        return out

    def frames(name: str) -> NDArray[np.str_]:
        if name not in arrays:
            return np.full(ref.size, '', dtype='<U16')
        stamps, _, _, fr = arrays[name]
        out: NDArray[np.str_] = align_to(ref, stamps, fr, fill='')
        return out

    receive = {}
    for name, (stamps, rec, _, _) in arrays.items():
        receive[name] = align_to(ref, stamps, rec, fill=-1)
    truth = None
    if 'ground_truth' in arrays:
        truth = {k: col('ground_truth', j) for j, k in enumerate(
            ('phi', 'theta', 'phi_dot', 'theta_dot', 'friction', 'applied_u'))}

    # --- mode, period, drops ----------------------------------------------------------
    mode = run_info.get('mode') if run_info else None
    if mode not in ('lockstep', 'realtime'):
        if mode is not None:
            unknowns.append(f'run_info mode {mode!r} is not lockstep or realtime: ignored')
        if clock_count:
            mode = 'lockstep'
            unknowns.append('mode not recorded: lockstep inferred from /clock messages')
        else:
            mode = None
            unknowns.append('mode not recorded (no /clock: realtime or unknown)')
    reported = _summary(meta, NODE_PARAMETERS_KEY)
    parameters = _parameters(run_info, reported, unknowns)
    period_ns = _period_ns({'parameters': parameters} if parameters else run_info, arrays,
                           unknowns)
    drops = {f'{ns}/{name}': stamp_gaps(stamps, period_ns)
             for name, (stamps, _, _, _) in arrays.items()}
    loop_names = [n for n in ('state', 'linear_control', 'friction_estimate', 'command')
                  if n in arrays]
    dropped = loop_drops([arrays[n][0] for n in loop_names], period_ns)
    for name in ('friction_estimate', 'command', 'joint_states'):
        if name not in arrays:
            unknowns.append(f'{ns}/{name} is not in the bag: its signals are NaN')

    compensator = None
    reported_method = (parameters.get('friction_compensator') or {}).get('method')
    if isinstance(reported_method, str) and reported and 'friction_compensator' in (
            reported.get('at_start') or {}):
        compensator = reported_method
    elif run_info:
        comp = run_info.get('compensator')
        if comp is None:
            comp = (parameters.get('friction_compensator') or {}).get('method')
        compensator = str(comp) if comp is not None else None
    if compensator is None and run_info is not None:
        unknowns.append('run_info names no compensator')

    return RunData(
        path=path, storage=storage, namespace=ns, stamps_ns=ref,
        t=(ref - ref[0]).astype(np.float64) * 1e-9,
        phi=col('state', 0), theta=col('state', 1), phi_dot=col('state', 2),
        theta_dot=col('state', 3),
        phi_raw=col('joint_states', 0), theta_raw=col('joint_states', 1),
        phi_dot_raw=col('joint_states', 2),
        u_bar=col('linear_control', 0), supervisor=frames('linear_control'),
        f_hat=col('friction_estimate', 0), u=col('command', 0), truth=truth,
        receive_ns=receive,
        topic_stamps={n: a[0] for n, a in arrays.items()},
        topic_receive={n: a[1] for n, a in arrays.items()},
        topics={t: (typ, counts.get(t, 0)) for t, typ in sorted(topics.items())},
        period_ns=period_ns, drops=drops, dropped=dropped, diagnostics=diagnostics,
        run_info=run_info, mode=mode, compensator=compensator, unknowns=unknowns,
        recorder_summary=_summary(meta), undecodable=undecodable,
        status_check=_mark_authentic(diagnostics, _summary(meta, STATUS_CHECK_KEY)),
        parameters=parameters,
        parameter_changes=[c for c in (reported or {}).get('changes') or []
                           if isinstance(c, dict)])


#: at most this many disagreements between run_info and the nodes are listed
MAX_DISAGREEMENTS = 10


def _parameters(run_info: Mapping[str, Any] | None, reported: Mapping[str, Any] | None,
                unknowns: list[str]) -> dict[str, dict[str, Any]]:
    """Every node's parameters: run_info's, with what each node reported over them; a
    reported value that differs from run_info's is noted (the node's is the truth)."""
    meant = (run_info or {}).get('parameters')
    out: dict[str, dict[str, Any]] = {
        str(n): dict(v) for n, v in (meant.items() if isinstance(meant, Mapping) else ())
        if isinstance(v, Mapping)}
    at_start = (reported or {}).get('at_start')
    if not isinstance(at_start, Mapping):
        return out
    differ = []
    for node, values in at_start.items():
        if not isinstance(values, Mapping):
            continue
        mine = out.setdefault(str(node), {})
        for name, value in values.items():
            # an empty array parameter is reported as not set
            if name in mine and mine[name] != value and not (value is None and mine[name] == []):
                differ.append(f'{node}.{name}: reported {value!r}, run_info {mine[name]!r}')
            mine[name] = value
    if differ:
        unknowns.append("the nodes ran with other values than run_info says (the nodes' "
                        'are used): ' + '; '.join(differ[:MAX_DISAGREEMENTS])
                        + (f' and {len(differ) - MAX_DISAGREEMENTS} more'
                           if len(differ) > MAX_DISAGREEMENTS else ''))
    for node in (reported or {}).get('unanswered') or ():
        unknowns.append(f"{node} did not report its parameters: run_info's are used")
    return out


def _mark_authentic(statuses: list[DiagStatus], check: dict[str, Any] | None
                    ) -> dict[str, Any] | None:
    """Set ``authentic`` on every status from the recorder's verdicts; the verdicts.

    A status is authentic if its MAC's tag is one the recorder accepted, once: a copy
    replayed into the bag later carries the same tag and is not.
    """
    if check is None or not check.get('checked'):
        return check
    tags = check.get('authentic_tags')
    remaining = {str(t) for t in tags} if isinstance(tags, list) else set()
    for i, status in enumerate(statuses):
        tag = status.values.get(STATUS_MAC_KEY, '')[:MAC_TAG_LENGTH]
        statuses[i] = dataclasses.replace(status, authentic=bool(tag) and tag in remaining)
        remaining.discard(tag)
    return check


def _summary(meta: Path | None, key: str = SUMMARY_KEY) -> dict[str, Any] | None:
    text = _custom_data(meta, key)
    try:
        value = json.loads(text) if text else None
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


_Joint = tuple[int, str, list[str], Sequence[float], Sequence[float], Sequence[float]]


def decode_joint_state(raw: bytes | memoryview) -> _Joint | None:
    """(stamp ns, frame_id, name, position, velocity, effort) of a little-endian CDR
    sensor_msgs/JointState, or None if ``raw`` is not one (the caller then falls back to
    the generic deserializer). The loop nodes' decoder (furuta_ros.cdr), strict as
    rosbags' deserializer is; about 10x faster than it for the 1 kHz loop topics."""
    try:
        js = _decode(bytes(raw), names=True, strict=True)
    except (ValueError, struct.error):
        return None
    return (js.stamp_ns, js.frame_id, list(js.name), js.position, js.velocity, js.effort)


def _joint_fields(msg: Any) -> _Joint:
    return (_stamp_ns(msg.header), str(msg.header.frame_id), [str(x) for x in msg.name],
            msg.position, msg.velocity, msg.effort)


def _append(d: _Topic, name: str, js: _Joint, receive: int) -> None:
    stamp, frame, names, pos, vel, eff = js
    d.stamps.append(stamp)
    d.receive.append(receive)
    if names == ['arm', 'pendulum']:
        ia, ip = 0, 1
    else:
        ia = _joint_index(names, 'arm', 0)
        ip = _joint_index(names, 'pendulum', 1)
    if name == 'state':
        row: tuple[float, ...] = (_pick(pos, ia), _pick(pos, ip), _pick(vel, ia),
                                  _pick(vel, ip))
    elif name == 'joint_states':
        row = (_pick(pos, ia), _pick(pos, ip), _pick(vel, ia))
    elif name == 'ground_truth':   # effort is (friction, applied u), not per joint
        row = (_pick(pos, ia), _pick(pos, ip), _pick(vel, ia), _pick(vel, ip),
               _pick(eff, 0), _pick(eff, 1))
    else:
        row = (_pick(eff, ia),)
    d.rows.append(row)
    d.frames.append(frame)


def _arrays(d: _Topic) -> tuple[IntArray, IntArray, FloatArray, NDArray[np.str_]]:
    return (np.asarray(d.stamps, dtype=np.int64), np.asarray(d.receive, dtype=np.int64),
            np.asarray(d.rows, dtype=np.float64), np.asarray(d.frames, dtype='<U16'))


def _period_ns(run_info: Mapping[str, Any] | None,
               arrays: Mapping[str, tuple[IntArray, IntArray, FloatArray, Any]],
               unknowns: list[str]) -> int:
    params = (run_info or {}).get('parameters')
    if isinstance(params, Mapping):
        for node in ('simulator', 'driver', 'theta_filter', 'controller', '/**'):
            value = (params.get(node) or {}).get('period') \
                if isinstance(params.get(node), Mapping) else None
            if isinstance(value, (int, float)) and value > 0:
                return int(round(float(value) * 1e9))
    for name in ('joint_states', 'state', 'linear_control'):
        if name in arrays:
            diffs = np.diff(np.unique(arrays[name][0]))
            if diffs.size:
                est = int(np.median(diffs))
                unknowns.append(f'sampling period not recorded: {est * 1e-6:.4g} ms estimated '
                                f'from the /{name} stamps')
                return max(est, 1)
    unknowns.append('sampling period unknown: 1 ms assumed')
    return DEFAULT_PERIOD_NS


# --- versions ---------------------------------------------------------------------------

def project_version() -> str:
    """The installed furuta_bringup version, or 'unknown'."""
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version('furuta_bringup')
    except PackageNotFoundError:
        return 'unknown'
