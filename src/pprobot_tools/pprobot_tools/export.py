"""``pprobot export BAG --out FILE.parquet|.csv``: a recorded run as tables for analysis.

One table per topic, one row per message, in the bag's order (receive time), columns:

- ``stamp_ns``: ``header.stamp`` [ns]; ``receive_ns``: the bag's timestamp (when the recorder
  received it) [ns];
- ``sensor_msgs/JointState`` (``joint_states``, ``joint_states_absolute``, ``motor_torques``):
  a column per joint and field present: the position under the joint's name (``theta1`` ..
  ``theta3``, ``alpha1`` .. ``alpha3``) [rad], the velocity as ``<name>_dot`` [rad/s], the effort
  of joint ``theta<k>`` as ``tau<k>`` (else ``<name>_effort``) [N m];
- ``geometry_msgs/PointStamped``: ``x_px``, ``y_px``, ``z_px`` for the pixel topics
  (``end_effector_px``, ``reference_px``), ``x_m``, ``y_m``, ``z_m`` for ``ground_truth``, ``x``,
  ``y``, ``z`` for others;
- ``sensor_msgs/Image`` (``camera/image_raw``): not the pixels but the measurement of the
  ROS-free tracker (:class:`pprobot_vision.tracker.MarkerTracker`, configured from
  ``--vision``, fed every frame in order as tracker_node is): ``found``, ``x_px``, ``y_px`` (NaN
  when lost), ``area_px``, ``reason`` (``''``, a lost reason, or why the frame was refused);
- ``diagnostic_msgs/DiagnosticArray`` (``/diagnostics``): one row per status and key:
  ``status``, ``level`` (0 OK, 1 WARN, 2 ERROR, 3 STALE), ``message``, ``key``, ``value`` (text).

Files: with one topic, ``FILE`` itself; with several (the default: every topic of the bag of a
type above), one file per topic next to ``FILE``, named ``<FILE stem>_<topic>.<suffix>`` with the
topic relative to ``/pprobot`` and ``/`` replaced by ``_`` (``run1_joint_states.parquet``,
``run1_camera_image_raw.parquet``, ``run1_diagnostics.parquet``).  Existing files are replaced.
``--every N`` keeps every N-th message of each topic (the tracker still sees every frame).
``--resample HZ`` writes one wide table to ``FILE`` instead (:mod:`pprobot_tools.resample`).

Messages are decoded by rosbags' strict CDR deserializer after
:func:`~pprobot_tools.canonical.canonicalize`, so bags recorded before the recorder cut rclpy's
trailing bytes read the same.  An unclosed bag (killed recorder) is repaired first
(:func:`~pprobot_tools.bagfile.open_reader`) and exported up to its last intact checkpoint.  A
progress bar (tqdm) goes to stderr when it is a terminal.
"""
from __future__ import annotations

import shutil
import sys
from collections import defaultdict
from pathlib import Path

from .bagfile import open_reader
from .canonical import canonicalize
from .resample import topic_prefix, wide_table

__all__ = ['SUFFIXES', 'SUPPORTED_TYPES', 'TopicTable', 'read_tables', 'output_paths',
           'write_tables', 'wide_table', 'add_arguments', 'cmd_export']

SUFFIXES = ('.parquet', '.csv')
"""File formats of ``--out``."""
JOINT_STATE = 'sensor_msgs/msg/JointState'
POINT_STAMPED = 'geometry_msgs/msg/PointStamped'
IMAGE = 'sensor_msgs/msg/Image'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
SUPPORTED_TYPES = (JOINT_STATE, POINT_STAMPED, IMAGE, DIAGNOSTIC_ARRAY)
"""Message types :func:`read_tables` turns into tables."""


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _point_unit(topic: str) -> str:
    from pprobot_interfaces.contract import END_EFFECTOR_PX, GROUND_TRUTH, REFERENCE_PX, \
        resolve_topic

    if topic == resolve_topic(GROUND_TRUTH):
        return '_m'
    if topic in (resolve_topic(END_EFFECTOR_PX), resolve_topic(REFERENCE_PX)):
        return '_px'
    return ''


def _effort_column(name: str) -> str:
    if name.startswith('theta') and name[5:].isdigit():
        return f'tau{name[5:]}'
    return f'{name}_effort'


class TopicTable:
    """Rows of one topic, as columns of Python values, built message by message.

    Parameters
    ----------
    topic : str
        Fully qualified topic name.
    msgtype : str
        One of :data:`SUPPORTED_TYPES`.
    every : int
        Keep every ``every``-th message (the first, then every ``every``-th after it).
    tracker : pprobot_vision.tracker.MarkerTracker, optional
        Measures the images (required for ``sensor_msgs/msg/Image``).
    """

    def __init__(self, topic: str, msgtype: str, every: int = 1, tracker=None):
        if msgtype not in SUPPORTED_TYPES:
            raise ValueError(f'--topics: {topic} has type {msgtype}, which export does not '
                             f'support ({", ".join(SUPPORTED_TYPES)})')
        if msgtype == IMAGE and tracker is None:
            raise ValueError(f'{topic}: images need a tracker')
        self.topic, self.msgtype, self.every, self.tracker = topic, msgtype, every, tracker
        self.columns: dict[str, list] = defaultdict(list)
        self.rows = 0
        self.seen = 0
        self._unit = _point_unit(topic)

    def wants_next(self) -> bool:
        """True if the next message must be decoded (kept, or an image for the tracker)."""
        return self.msgtype == IMAGE or self.seen % self.every == 0

    def add(self, receive_ns: int, msg) -> None:
        """Account for the next message of the topic (decoded with rosbags), keeping it or not."""
        keep = self.seen % self.every == 0
        self.seen += 1
        if self.msgtype == IMAGE:
            row = self._image_row(msg)          # every frame, kept or not: the tracker's state
        elif not keep:
            return
        elif self.msgtype == JOINT_STATE:
            row = self._joint_state_row(msg)
        elif self.msgtype == POINT_STAMPED:
            u = self._unit
            row = {f'x{u}': float(msg.point.x), f'y{u}': float(msg.point.y),
                   f'z{u}': float(msg.point.z)}
        else:
            self._add_diagnostics(receive_ns, msg)
            return
        if keep:
            self._append(receive_ns, _stamp_ns(msg.header), row)

    def _append(self, receive_ns: int, stamp_ns: int, row: dict) -> None:
        cols = self.columns
        n = self.rows
        for key in ('stamp_ns', 'receive_ns'):
            cols.setdefault(key, [])
        cols['stamp_ns'].append(stamp_ns)
        cols['receive_ns'].append(receive_ns)
        for key, value in row.items():
            col = cols[key]
            if len(col) < n:                     # a column that appears late: earlier rows empty
                col.extend([None] * (n - len(col)))
            col.append(value)
        self.rows = n + 1
        for key, col in cols.items():
            if len(col) < self.rows:
                col.append(None)

    @staticmethod
    def _joint_state_row(msg) -> dict:
        row = {}
        names = list(msg.name)
        for values, column in ((msg.position, lambda n: n), (msg.velocity, lambda n: f'{n}_dot'),
                               (msg.effort, _effort_column)):
            if len(values) == 0:
                continue
            if len(values) != len(names):
                raise ValueError(f'JointState with {len(names)} names and {len(values)} values')
            for name, value in zip(names, values.tolist()):
                row[column(name)] = value
        return row

    def _image_row(self, msg) -> dict:
        from pprobot_interfaces import MessageRejected, image_to_array

        try:
            pixels = image_to_array(msg, width=int(msg.width), height=int(msg.height))
        except MessageRejected as exc:
            return {'found': False, 'x_px': float('nan'), 'y_px': float('nan'), 'area_px': 0,
                    'reason': exc.reason}
        r = self.tracker.update(pixels)
        return {'found': bool(r.found), 'x_px': float(r.x_px), 'y_px': float(r.y_px),
                'area_px': int(r.area_px), 'reason': r.reason}

    def _add_diagnostics(self, receive_ns: int, msg) -> None:
        stamp = _stamp_ns(msg.header)
        for status in msg.status:
            level = int(status.level)
            pairs = [(kv.key, kv.value) for kv in status.values] or [(None, None)]
            for key, value in pairs:
                self._append(receive_ns, stamp, {'status': status.name, 'level': level,
                                                 'message': status.message, 'key': key,
                                                 'value': value})

    def frame(self):
        """The table as a ``pandas.DataFrame`` (``stamp_ns`` and ``receive_ns`` int64)."""
        import pandas as pd

        df = pd.DataFrame(dict(self.columns)) if self.rows else pd.DataFrame(
            {'stamp_ns': [], 'receive_ns': []})
        return df.astype({'stamp_ns': 'int64', 'receive_ns': 'int64'})


def _tracker(vision_files):
    from pprobot_model.params import merge_params_files
    from pprobot_vision.tracker import MarkerTracker, TrackerConfig

    return MarkerTracker(TrackerConfig.from_params(merge_params_files(vision_files, 'tracker')))


def read_tables(bag, topics=None, every: int = 1, vision_files=(), progress: bool = False
                ) -> dict:
    """The tables of a bag, by fully qualified topic name, in the bag's topic order.

    Parameters
    ----------
    bag : str or Path
        Bag directory (an unclosed one is repaired first).
    topics : list of str, optional
        Topics to export (relative names are under ``/pprobot``); default: every topic of a
        supported type.
    every : int
        Keep every ``every``-th message of each topic (>= 1).
    vision_files : sequence of path
        Parameter files of the tracker (``/**/tracker`` section), applied in order.
    progress : bool
        Show a tqdm progress bar on stderr.

    Returns
    -------
    dict of str to pandas.DataFrame

    Raises
    ------
    ValueError
        ``--every`` below 1, a topic not in the bag or of an unsupported type.
    FileNotFoundError
        If ``bag`` is not a bag directory.
    """
    from rosbags.typesys import Stores, get_typestore
    from tqdm import tqdm

    from .recorder import resolve_topics

    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise ValueError(f'--every must be an integer >= 1, got {every!r}')
    typestore = get_typestore(Stores.ROS2_JAZZY)
    reader = open_reader(bag)
    try:
        types = {c.topic: c.msgtype for c in reader.connections}
        if topics:
            wanted = resolve_topics(topics)
            missing = [t for t in wanted if t not in types]
            if missing:
                raise ValueError(f'--topics: {", ".join(missing)} not in {bag} '
                                 f'(it has {", ".join(sorted(types))})')
        else:
            wanted = [t for t in types if types[t] in SUPPORTED_TYPES]
        tracker = None
        tables = {}
        for t in wanted:
            if types[t] == IMAGE and tracker is None:
                tracker = _tracker(vision_files)
            tables[t] = TopicTable(t, types[t], every, tracker)
        connections = [c for c in reader.connections if c.topic in tables]
        total = sum(c.msgcount for c in connections)
        # a terminal that reports no size (a bare pty) is taken as 80 x 24: tqdm would hide
        # its bar on a screen of 0 rows
        size = shutil.get_terminal_size((80, 24))
        with tqdm(total=total, unit='msg', desc='export', file=sys.stderr, leave=False,
                  disable=not (progress and sys.stderr.isatty()), mininterval=0.5,
                  ncols=size.columns, nrows=size.lines) as bar:
            for conn, receive_ns, data in reader.messages(connections=connections):
                table = tables[conn.topic]
                if table.wants_next():
                    msg = typestore.deserialize_cdr(canonicalize(data, conn.msgtype),
                                                    conn.msgtype)
                    table.add(receive_ns, msg)
                else:
                    table.seen += 1
                bar.update()
    finally:
        reader.close()
    return {t: table.frame() for t, table in tables.items()}


def output_paths(out, topics) -> dict:
    """``{topic: file}``: ``out`` for a single topic, else ``<stem>_<topic><suffix>`` beside it.

    Raises
    ------
    ValueError
        If ``out`` does not end in one of :data:`SUFFIXES`.
    """
    out = Path(out)
    if out.suffix not in SUFFIXES:
        raise ValueError(f'--out must end in {" or ".join(SUFFIXES)}, got {str(out)!r}')
    topics = list(topics)
    if len(topics) == 1:
        return {topics[0]: out}
    return {t: out.with_name(f'{out.stem}_{topic_prefix(t)}{out.suffix}') for t in topics}


def _write(df, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == '.parquet':
        df.to_parquet(path, engine='pyarrow', index=False)
    else:
        df.to_csv(path, index=False)


def write_tables(tables: dict, out) -> dict:
    """Write each table to its :func:`output_paths` file (parquet or csv by suffix); returns
    ``{topic: path}``.  Floats in csv keep every digit (they read back equal)."""
    paths = output_paths(out, tables)
    for topic, df in tables.items():
        _write(df, paths[topic])
    return paths


def add_arguments(p, default_vision: Path) -> None:
    """The ``pprobot export`` options."""
    p.add_argument('bag', help='bag directory')
    p.add_argument('--out', required=True, metavar='FILE.parquet|FILE.csv',
                   help='output file; with several topics one file per topic beside it, '
                        'FILE stem + _<topic>')
    p.add_argument('--topics', nargs='+', default=None, metavar='TOPIC',
                   help='topics to export; relative names are under /pprobot (default: every '
                        'topic of a supported type)')
    p.add_argument('--every', type=int, default=1, metavar='N',
                   help='keep every N-th message of each topic (default 1: all)')
    p.add_argument('--vision', nargs='+', default=[str(default_vision)], metavar='FILE',
                   help=f'tracker parameter file(s) for the images (default {default_vision})')
    p.add_argument('--resample', type=float, default=None, metavar='HZ',
                   help='one wide table in FILE instead: every topic (but /diagnostics) held at '
                        'a grid of HZ on stamp_ns, columns <topic>_<column>')


def cmd_export(a) -> int:
    """Run ``pprobot export``: write the tables, print one line per file; 0 on success."""
    import time

    if a.every < 1:
        raise ValueError(f'--every must be >= 1, got {a.every}')
    if a.resample is not None and not a.resample > 0:
        raise ValueError(f'--resample must be > 0 Hz, got {a.resample}')
    output_paths(a.out, ['a'])                 # a bad --out fails before the bag is read
    t0 = time.monotonic()
    tables = read_tables(a.bag, a.topics, a.every, a.vision, progress=True)
    if not tables:
        raise ValueError(f'{a.bag}: no topic of a supported type ({", ".join(SUPPORTED_TYPES)})')
    if a.resample is not None:
        wide = wide_table(tables, a.resample)
        _write(wide, Path(a.out))
        print(f'export {a.bag}: {len(wide.columns)} columns at {a.resample:g} Hz in '
              f'{time.monotonic() - t0:.1f} s')
        print(f'  {len(wide):8d} rows  {a.out} ({Path(a.out).stat().st_size / 1e6:.2f} MB)')
        return 0
    paths = write_tables(tables, a.out)
    print(f'export {a.bag}: {len(tables)} tables in {time.monotonic() - t0:.1f} s')
    for topic, path in paths.items():
        df = tables[topic]
        print(f'  {topic:40s} {len(df):8d} rows  {path} ({path.stat().st_size / 1e6:.2f} MB)')
    return 0
