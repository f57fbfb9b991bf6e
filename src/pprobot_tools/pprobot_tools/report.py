"""``pprobot report BAG --out DIR``: response metrics, plots and loop statistics of a recorded run.

From the bag (docs/ARCHITECTURE.md §6):

- the true image position: ``ground_truth`` (metres, robot frame) projected by the camera model
  of ``--rig`` (:func:`pprobot_model.camera.project`);
- the measured image position ``end_effector_px`` (stamped with the exposure time), the
  reference ``reference_px`` (held until the next change) and ``motor_torques``;
- the analysis window: the closed loop, from the controller's first ``motor_torques`` (the
  ``t = 0`` of the offline experiment, and of the reference with its default
  ``start_on_first_command``; ``warmup_s`` counts from there) to the last ``motor_torques``
  stamp plus one control period (after it the controller has stopped and the plant drifts).
  The origin is the controller's own ``loop_start_stamp_ns`` (/diagnostics) when the bag has
  it, else the first ``motor_torques`` recorded: DDS discovery can take seconds, and a recorder
  that matched the controller late misses its first torques (not its later diagnostics); the
  controller publishes nothing before it has a reference, so the loop cannot start earlier.
  All times are the messages' header stamps (the nodes' clocks); the plots show the whole bag
  on the same time axis.

Writes ``DIR/metrics.json``: the metrics of :func:`pprobot_model.metrics.compute_metrics`, plus
``streams`` (per topic: messages, first/last receive time, rate, the contract's nominal rate and
the fraction of ``rate x duration`` received, counted on the header stamps: the graph's own clock,
which is simulated time in a lockstep bag, where the receive times are wall time and span
1 / (real-time factor) as long), ``diagnostics`` (per ``/diagnostics`` status:
level counts and, per numeric key, last / min / median / max over the run) and
``controller_loop`` (the same for the controller's statuses); and the plots ``positions.png``
(Fig. 12: desired and measured x_i, y_i), ``errors.png`` (Fig. 13: x~_i, y~_i from the measured
positions), ``errors_true.png`` (from the true positions) and ``torques.png``; and the rig's
pictures ``robot.png`` and ``robot.gif`` (:mod:`pprobot_tools.robot_pictures`, with the recorded
camera images).

``--verify-mcap`` also decodes every message of an mcap bag with the independent ``mcap`` +
``mcap_ros2`` reader and records the per-topic counts (``bag_check``), failing if they differ
from rosbags'.
"""
from __future__ import annotations

import json
import math
import struct
from collections import defaultdict
from pathlib import Path

import numpy as np

from .bagfile import open_reader, storage_files

__all__ = ['BagSeries', 'HEADER_TYPES', 'raw_stamp_ns', 'read_series', 'loop_start_ns',
           'diagnostics_summary', 'stream_summary', 'verify_with_mcap', 'make_report',
           'add_arguments', 'cmd_report']


class BagSeries:
    """The time series of a bag that the report needs (all stamps in ns, header stamps).

    Attributes
    ----------
    gt_ns, gt_m : (n,), (n, 2)
        ``ground_truth`` stamps and positions [m].
    meas_ns, meas_px : (m,), (m, 2)
        ``end_effector_px`` stamps (exposure) and positions [px].
    ref_ns, ref_px : (k,), (k, 2)
        ``reference_px`` stamps and set points [px].
    tau_ns, tau_nm : (p,), (p, 3)
        ``motor_torques`` stamps and efforts [N m].
    diagnostics : list of (int, DiagnosticArray)
        ``/diagnostics`` messages with their stamps.
    receive_ns : dict of str to ndarray
        Bag (receive) timestamps of every topic.
    stamp_ns : dict of str to ndarray
        Header stamps of every topic whose type starts with a ``std_msgs/Header``
        (:data:`HEADER_TYPES`), in bag order.
    msgtypes : dict of str to str
        Type of every topic.
    """

    def __init__(self):
        self.gt_ns = self.meas_ns = self.ref_ns = self.tau_ns = np.zeros(0, dtype=np.int64)
        self.gt_m = self.meas_px = self.ref_px = np.zeros((0, 2))
        self.tau_nm = np.zeros((0, 3))
        self.diagnostics = []
        self.receive_ns = {}
        self.stamp_ns = {}
        self.msgtypes = {}


def _stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


HEADER_TYPES = frozenset({'sensor_msgs/msg/JointState', 'sensor_msgs/msg/Image',
                          'geometry_msgs/msg/PointStamped', 'diagnostic_msgs/msg/DiagnosticArray'})
"""The graph's message types (every topic of the contract) whose first field is a
``std_msgs/Header``: their stamp is the 8 bytes after the 4-byte CDR encapsulation."""

_STAMP = {b'\x00\x01': struct.Struct('<iI'), b'\x00\x00': struct.Struct('>iI')}


def raw_stamp_ns(data) -> int | None:
    """``header.stamp`` [ns] of a serialized message of a :data:`HEADER_TYPES` type, read from
    its bytes (nothing is deserialized); None for another encapsulation or a message too short."""
    layout = _STAMP.get(bytes(data[:2]))
    if layout is None or len(data) < 12:
        return None
    sec, nanosec = layout.unpack_from(data, 4)
    return sec * 1_000_000_000 + nanosec


def read_series(bag) -> BagSeries:
    """Read and deserialise (``rclpy.serialization``) the report's topics of ``bag``."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PointStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from pprobot_interfaces.contract import ACTIVE_JOINTS, DIAGNOSTICS, END_EFFECTOR_PX, \
        GROUND_TRUTH, MOTOR_TORQUES, REFERENCE_PX, resolve_topic

    wanted = {
        resolve_topic(GROUND_TRUTH): ('gt', PointStamped),
        resolve_topic(END_EFFECTOR_PX): ('meas', PointStamped),
        resolve_topic(REFERENCE_PX): ('ref', PointStamped),
        resolve_topic(MOTOR_TORQUES): ('tau', JointState),
        resolve_topic(DIAGNOSTICS): ('diag', DiagnosticArray),
    }
    out = BagSeries()
    rows = defaultdict(list)
    stamps = defaultdict(list)
    receive = defaultdict(list)
    header_stamps = defaultdict(list)
    reader = open_reader(bag)
    try:
        out.msgtypes = {c.topic: c.msgtype for c in reader.connections}
        for conn, t_ns, data in reader.messages():
            receive[conn.topic].append(t_ns)
            if conn.msgtype in HEADER_TYPES:
                stamp = raw_stamp_ns(data)
                if stamp is not None:
                    header_stamps[conn.topic].append(stamp)
            if conn.topic not in wanted:
                continue
            kind, cls = wanted[conn.topic]
            msg = deserialize_message(data, cls)
            if kind == 'diag':
                out.diagnostics.append((_stamp_ns(msg.header), msg))
                continue
            if kind == 'tau':
                index = [list(msg.name).index(j) for j in ACTIVE_JOINTS] \
                    if list(msg.name) != list(ACTIVE_JOINTS) else [0, 1, 2]
                rows[kind].append([msg.effort[i] for i in index])
            else:
                rows[kind].append([msg.point.x, msg.point.y])
            stamps[kind].append(_stamp_ns(msg.header))
    finally:
        reader.close()
    for kind, width in (('gt', 2), ('meas', 2), ('ref', 2), ('tau', 3)):
        t = np.asarray(stamps[kind], dtype=np.int64)
        v = np.asarray(rows[kind], dtype=float).reshape(-1, width)
        order = np.argsort(t, kind='stable')
        setattr(out, f'{kind}_ns', t[order])
        setattr(out, {'gt': 'gt_m', 'meas': 'meas_px', 'ref': 'ref_px', 'tau': 'tau_nm'}[kind],
                v[order])
    out.receive_ns = {k: np.asarray(v, dtype=np.int64) for k, v in receive.items()}
    out.stamp_ns = {k: np.asarray(v, dtype=np.int64) for k, v in header_stamps.items()}
    return out


def _numeric(value: str):
    try:
        x = float(value)
    except ValueError:
        return None
    return x if math.isfinite(x) else None


def loop_start_ns(diagnostics) -> int | None:
    """The earliest ``loop_start_stamp_ns`` the controller reported (its first ``motor_torques``
    stamp [ns]), or None.  Exact where the bag's own first torque is not: a recorder that
    discovered the controller late misses the first torques, never the later diagnostics."""
    from pprobot_interfaces.contract import CONTROLLER_NODE
    from pprobot_interfaces import diagnostic_name

    name = diagnostic_name(CONTROLLER_NODE, 'loop')
    found = []
    for _, array in diagnostics:
        for status in array.status:
            if status.name == name:
                for kv in status.values:
                    if kv.key == 'loop_start_stamp_ns' and kv.value.isdigit() and int(kv.value) > 0:
                        found.append(int(kv.value))
    return min(found) if found else None


def diagnostics_summary(diagnostics) -> dict:
    """Per status name: ``messages``, ``levels`` (count per level name), ``message`` (last) and
    ``values``: per key, the last value and, for numeric keys, ``min``, ``median``, ``max``."""
    levels = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
    by_name: dict = {}
    for _, array in diagnostics:
        for status in array.status:
            entry = by_name.setdefault(status.name, {'messages': 0, 'levels': defaultdict(int),
                                                      'message': '', '_values': defaultdict(list),
                                                      '_last': {}})
            entry['messages'] += 1
            level = status.level[0] if isinstance(status.level, (bytes, bytearray)) \
                else int(status.level)
            entry['levels'][levels.get(level, str(level))] += 1
            entry['message'] = status.message
            for kv in status.values:
                entry['_last'][kv.key] = kv.value
                x = _numeric(kv.value)
                if x is not None:
                    entry['_values'][kv.key].append(x)
    out = {}
    for name, entry in by_name.items():
        values = {}
        for key, last in entry['_last'].items():
            series = entry['_values'].get(key)
            if series:
                a = np.asarray(series)
                values[key] = {'last': _numeric(last), 'min': float(a.min()),
                               'median': float(np.median(a)), 'max': float(a.max())}
            else:
                values[key] = {'last': last}
        out[name] = {'messages': entry['messages'], 'levels': dict(entry['levels']),
                     'message': entry['message'], 'values': values}
    return out


def stream_summary(receive_ns: dict, msgtypes: dict, stamp_ns: dict | None = None) -> dict:
    """Per topic: ``count``, ``msgtype``, ``first_s``/``last_s`` (receive times relative to the
    bag's first message), ``rate_hz`` (messages per second of receive time), ``nominal_hz``
    (contract; none for ``/diagnostics``, which every node publishes), ``clock`` and
    ``fraction_of_nominal``.

    The fraction is counted on the graph's own clock: for a topic with header stamps in
    ``stamp_ns`` it is (distinct stamps) / (nominal x (last - first stamp) + 1), so a lockstep
    bag (stamps in simulated time, receive times in wall time) scores its ticks, not its
    real-time factor, and a tick sent twice counts once; ``stamp_span_s`` is that span.  Without
    stamps (``clock`` ``'receive times'``) it is count / (nominal x (last - first receive) + 1).
    """
    from pprobot_interfaces.contract import TOPICS

    from pprobot_interfaces.contract import EVERY_NODE

    # a topic every node publishes (/diagnostics) has no single nominal rate
    nominal = {spec.full_name: spec.rate_hz for spec in TOPICS.values()
               if spec.publisher != EVERY_NODE}
    stamp_ns = stamp_ns or {}
    t0 = min((int(t[0]) for t in receive_ns.values() if len(t)), default=0)
    out = {}
    for topic in sorted(msgtypes):
        t = receive_ns.get(topic, np.zeros(0, dtype=np.int64))
        span = (int(t[-1]) - int(t[0])) / 1e9 if len(t) > 1 else 0.0
        nom = nominal.get(topic)
        entry = {
            'msgtype': msgtypes[topic], 'count': int(len(t)),
            'first_s': (int(t[0]) - t0) / 1e9 if len(t) else None,
            'last_s': (int(t[-1]) - t0) / 1e9 if len(t) else None,
            'rate_hz': (len(t) - 1) / span if span > 0 else None,
            'nominal_hz': nom,
        }
        stamps = stamp_ns.get(topic)
        if stamps is not None and len(stamps) == len(t) and len(t):
            distinct = np.unique(stamps)
            stamp_span = (int(distinct[-1]) - int(distinct[0])) / 1e9
            entry.update(clock='header stamps', distinct_stamps=int(len(distinct)),
                         stamp_span_s=stamp_span,
                         fraction_of_nominal=len(distinct) / (nom * stamp_span + 1.0)
                         if nom and stamp_span > 0 else None)
        else:
            entry.update(clock='receive times',
                         fraction_of_nominal=len(t) / (nom * span + 1.0) if nom and span > 0
                         else None)
        out[topic] = entry
    return out


def verify_with_mcap(bag) -> dict:
    """Decode every message of an mcap bag with ``mcap`` + ``mcap_ros2``; counts per topic.

    Raises
    ------
    ValueError
        If the bag has no mcap file.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    files = [f for f in storage_files(bag) if f.suffix == '.mcap']
    if not files:
        raise ValueError(f'{bag}: no mcap file to verify')
    counts: dict = defaultdict(int)
    for f in files:
        with f.open('rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            for _, channel, _, decoded in reader.iter_decoded_messages():
                if decoded is None:
                    raise ValueError(f'{f}: a message of {channel.topic} did not decode')
                counts[channel.topic] += 1
    return dict(counts)


def _clean(d):
    if isinstance(d, dict):
        return {k: _clean(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_clean(v) for v in d]
    if isinstance(d, (float, np.floating)):
        return float(d) if math.isfinite(d) else None
    if isinstance(d, np.integer):
        return int(d)
    return d


def make_report(bag, out_dir, rig_files, warmup_s: float = 5.0,
                verify_mcap: bool = False, pictures: bool = True) -> tuple[dict, list[Path]]:
    """Compute the metrics of ``bag``, write ``metrics.json`` and the plots into ``out_dir``.

    Parameters
    ----------
    bag : str or Path
        Bag directory.
    out_dir : str or Path
        Output folder (created).
    rig_files : list of str or Path
        Parameter files of the rig (camera model), applied in order.
    warmup_s : float
        Segments beginning earlier (from the time origin) are not scored, s.
    verify_mcap : bool
        Decode the bag with the independent mcap reader too (``bag_check``).
    pictures : bool
        Also draw ``robot.png`` and ``robot.gif`` (the slow part of a report).

    Returns
    -------
    (dict, list of Path)
        The metrics written and the plot files.

    Raises
    ------
    ValueError
        If the bag lacks ground truth or reference, or the mcap check disagrees.
    """
    from pprobot_interfaces.contract import CONTROLLER_NODE, GROUND_TRUTH, NAMESPACE, \
        REFERENCE_PX
    from pprobot_model.camera import project
    from pprobot_model.metrics import hold_at, metrics_from_stamps
    from pprobot_model.rig import Rig

    from .plots import plot_errors, plot_positions, plot_torques

    if not warmup_s >= 0:
        raise ValueError(f'--warmup must be >= 0 s, got {warmup_s}')
    rig = Rig.from_file(*rig_files)
    s = read_series(bag)
    for kind, topic in (('gt', GROUND_TRUTH), ('ref', REFERENCE_PX)):
        if len(getattr(s, f'{kind}_ns')) == 0:
            raise ValueError(f'{bag}: no {topic} messages, cannot compute the metrics')
    # the closed loop runs from the controller's first torque (it needs a reference to start) to
    # its last torque (held one control period); outside it the plant is not controlled
    # (start-up, shutdown) and the metrics would score the drift, not the controller
    reported = loop_start_ns(s.diagnostics)
    if reported is not None and (not len(s.tau_ns) or reported <= int(s.tau_ns[0])):
        t0_ns = reported
        origin = 'closed-loop start: the controller\'s loop_start_stamp_ns (its first motor_torques)'
        end_ns = (int(s.tau_ns[-1]) if len(s.tau_ns) else int(s.gt_ns[-1])) + \
            int(round(rig['timing.control_period_s'] * 1e9))
    elif len(s.tau_ns):
        t0_ns = int(s.tau_ns[0])
        origin = 'closed-loop start: the first motor_torques stamp'
        end_ns = int(s.tau_ns[-1]) + int(round(rig['timing.control_period_s'] * 1e9))
    else:
        t0_ns, origin = int(s.ref_ns[0]), 'first reference_px stamp (no motor_torques)'
        end_ns = int(s.gt_ns[-1])

    def rel(t_ns):
        return (np.asarray(t_ns, dtype=np.int64) - t0_ns) / 1e9

    true_px = project(rig, s.gt_m)
    metrics = metrics_from_stamps(t0_ns, end_ns, s.ref_ns, s.ref_px, s.gt_ns, true_px,
                                  s.meas_ns, s.meas_px, s.tau_ns,
                                  s.tau_nm if len(s.tau_nm) else None, warmup_s)
    t_true, t_ref, t_meas, t_tau = rel(s.gt_ns), rel(s.ref_ns), rel(s.meas_ns), rel(s.tau_ns)
    diag = diagnostics_summary(s.diagnostics)
    prefix = f'{NAMESPACE.strip("/")}/{CONTROLLER_NODE}'
    metrics.update({
        'bag': str(bag), 'rig_files': [str(f) for f in rig_files],
        'time_origin': origin, 'time_origin_ns': t0_ns,
        'streams': stream_summary(s.receive_ns, s.msgtypes, s.stamp_ns),
        'controller_loop': {k: v for k, v in diag.items() if k.startswith(prefix)},
        'diagnostics': diag,
    })
    if verify_mcap:
        counts = verify_with_mcap(bag)
        expected = {t: v['count'] for t, v in metrics['streams'].items()}
        metrics['bag_check'] = {'reader': 'mcap + mcap_ros2', 'decoded': counts,
                                'agrees_with_rosbags': counts == {t: n for t, n in
                                                                  expected.items() if n}}
        if not metrics['bag_check']['agrees_with_rosbags']:
            raise ValueError(f'mcap reader decoded {counts}, rosbags read {expected}')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'metrics.json').write_text(json.dumps(_clean(metrics), indent=2) + '\n')
    name = Path(bag).name
    plots = []
    if len(t_meas):
        ref_at_meas = hold_at(t_ref, s.ref_px, t_meas)
        plots.append(plot_positions(out / 'positions.png', t_ref, s.ref_px, t_meas, s.meas_px,
                                    f'{name}: desired and measured image position (Fig. 12)'))
        plots.append(plot_errors(out / 'errors.png', t_meas, ref_at_meas - s.meas_px,
                                 f'{name}: image position errors, measured (Fig. 13)'))
    step = max(1, len(t_true) // 20000)
    plots.append(plot_errors(out / 'errors_true.png', t_true[::step],
                             (hold_at(t_ref, s.ref_px, t_true) - true_px)[::step],
                             f'{name}: image position errors, true position'))
    if len(t_tau):
        step = max(1, len(t_tau) // 20000)
        plots.append(plot_torques(out / 'torques.png', t_tau[::step], s.tau_nm[::step],
                                  f'{name}: active joint torques'))
    if pictures:
        plots += _robot_pictures(bag, out, rig, t_true, s, t_meas, t_ref, t0_ns,
                                 (end_ns - t0_ns) / 1e9)
    return metrics, plots


def _robot_pictures(bag, out: Path, rig, t_true, s: BagSeries, t_meas, t_ref, t0_ns: int,
                    t_end: float) -> list:
    """robot.png and robot.gif of the run up to the loop's end
    (:func:`pprobot_tools.robot_pictures.report_pictures`)."""
    from .robot_pictures import report_pictures

    files, _ = report_pictures(bag, out, rig, t_true, s.gt_m, t_meas, s.meas_px, t_ref, s.ref_px,
                               t0_ns, t_end)
    return files


def add_arguments(p, default_rig: Path) -> None:
    """The ``pprobot report`` options."""
    p.add_argument('bag', help='bag directory')
    p.add_argument('--out', required=True, help='output folder for metrics.json and the plots')
    p.add_argument('--rig', nargs='+', default=[str(default_rig)], metavar='FILE',
                   help=f'rig parameter file(s), applied in order (default {default_rig})')
    p.add_argument('--warmup', type=float, default=5.0,
                   help='segments starting earlier are not scored [s] (default 5)')
    p.add_argument('--no-pictures', action='store_true',
                   help='skip robot.png and robot.gif (the metrics and time plots only)')
    p.add_argument('--verify-mcap', action='store_true',
                   help='also decode every message with the mcap + mcap_ros2 reader')


def cmd_report(a, summary_lines) -> int:
    """Run ``pprobot report``: print the metrics and the files written."""
    metrics, plots = make_report(a.bag, a.out, a.rig, a.warmup, a.verify_mcap,
                                 pictures=not a.no_pictures)
    print(f'report {a.bag}:')
    print('\n'.join(summary_lines(_clean(metrics))))
    for topic, st in metrics['streams'].items():
        frac = st['fraction_of_nominal']
        frac_s = (f'{100 * frac:6.2f} % of nominal (by {st["clock"]})' if frac is not None
                  else '')
        print(f'  stream {topic:38s} {st["count"]:8d}  {frac_s}')
    if 'bag_check' in metrics:
        print(f'  mcap reader decoded {sum(metrics["bag_check"]["decoded"].values())} messages '
              f'(agrees with rosbags: {metrics["bag_check"]["agrees_with_rosbags"]})')
    print(f'  metrics: {Path(a.out) / "metrics.json"}')
    for p in plots:
        print(f'  plot:    {p}')
    return 0
