"""rosbag2 directories written and read through the ``rosbags`` library, safe against SIGKILL.

:class:`CheckpointWriter` is :class:`rosbags.rosbag2.Writer` with one more method,
:meth:`~CheckpointWriter.checkpoint`, that makes everything written so far durable *and readable*
without closing the bag:

- mcap: the pending chunk is closed and written, followed by a complete summary section and
  footer, with one ``pwrite`` at the end of the data section; the next checkpoint overwrites that
  summary with the new chunks and a new summary.  Between checkpoints the file on disk is always a
  finished MCAP file (readable by rosbags, by the ``mcap`` library's seeking reader, by
  ``ros2 bag``), the messages since the last checkpoint are in memory only.
- sqlite3: the open transaction is committed (``synchronous=OFF``: durable against a killed
  process, not against a power cut); dirty pages are never spilled to the database file between
  commits, so a read-only reader sees the last commit.
- both: ``metadata.yaml`` is rewritten atomically (temporary file + rename) with the counts so far
  and ``custom_data`` ``pprobot.state: recording`` (``closed`` after :meth:`close`), its text (and
  the storage's copy) the one rosbags' ``Writer.close`` dumps, filled into a template instead of
  dumped at every checkpoint (:class:`_MetadataTexts`).

After a SIGKILL the bag therefore holds everything up to the last checkpoint.  The one unsafe
instant is a kill during the checkpoint's write itself (about a millisecond every checkpoint): the
mcap file may then end in a torn chunk, the sqlite file hold half a commit.  :func:`repair`
(called by :func:`open_reader`) cuts such an mcap file after its last intact chunk and gives it a
footer, and rolls back a hot sqlite journal, so the bag reads up to the checkpoint before.

Helpers: QoS conversion between rclpy and rosbags (:func:`qos_to_bag`, :func:`qos_from_bag`), ROS
type names (:func:`msgtype_of`, :func:`msg_class_of`) and message definitions from the rosbags
Jazzy type store (:func:`msgdef_of`).
"""
from __future__ import annotations

import importlib
import io
import os
import re
import sqlite3
import struct
from collections import defaultdict
from pathlib import Path

from rosbags.interfaces import ConnectionExtRosbag2, Qos, QosDurability, QosHistory, \
    QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer, WriterError
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.metadata import dump_qos_v8, dump_qos_v9
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from ruamel.yaml import YAML

__all__ = [
    'STATE_KEY', 'STATE_RECORDING', 'STATE_CLOSED', 'CheckpointWriter', 'storage_plugin',
    'qos_to_bag', 'qos_from_bag', 'msgtype_of', 'msg_class_of', 'msgdef_of', 'storage_files',
    'repair', 'open_reader', 'bag_state',
]

STATE_KEY = 'pprobot.state'
"""``custom_data`` key of ``metadata.yaml`` saying whether the recorder closed the bag."""
STATE_RECORDING = 'recording'
STATE_CLOSED = 'closed'

_MCAP_MAGIC = b'\x89MCAP0\r\n'
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_DATA_END = 0x06, 0x07, 0x0F


class _OffsetBuffer(io.BytesIO):
    """In-memory bytes that will land at file offset ``base``: ``tell()`` is the file offset."""

    def __init__(self, base: int):
        super().__init__()
        self.base = base
        self.value = b''

    def tell(self) -> int:
        return self.base + super().tell()

    def close(self) -> None:
        # McapWriter.close() closes its stream last: keep what was written
        self.value = self.getvalue()
        super().close()


_WRITE_SLICE = 1 << 16
"""The most one system call writes [bytes].  On a kernel built without preemption (this
project's VM: ``preempt=none``) a write of megabytes holds its CPU for milliseconds in the page
cache, and a SCHED_FIFO loop woken on that CPU meanwhile waits for it to return: an empty 2 kHz
loop beside a writer of 1 MiB blocks had 233 periods over 1 ms in 20 000, beside 64 KiB blocks 8
(bench/README.md, "Where the controller's overruns come from").  A checkpoint writes everything
since the last one, about 2 MB of the rig's bag every 0.5 s."""


def _pwrite_all(fd: int, data: bytes, offset: int) -> None:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view[:_WRITE_SLICE], offset)
        view, offset = view[n:], offset + n


_MESSAGE_RECORD = struct.Struct('<BQHIQQ')
"""An MCAP Message record before its data: opcode, record length, channel id, sequence, log time,
publish time (what rosbags' ``McapWriter.write`` writes field by field)."""
_CHUNK_LIMIT = 2**20
"""rosbags closes a chunk once its records pass this many bytes."""


class _McapCheckpointStorage(McapWriter):
    """rosbags' MCAP storage whose file is a complete MCAP file after every checkpoint."""

    def write_many(self, items) -> None:
        """``write(connection, timestamp, data)`` for each of ``items``, in order: the same
        bytes, chunks and indexes as one call each, with one record header ``pack`` a message
        and one buffer write per chunk."""
        parts: list = []
        start = end = None
        pos = self.chunk.bio.tell()
        msgs, stats, pack = self.chunk.msgs, self.channel_stats, _MESSAGE_RECORD.pack
        for connection, timestamp, data in items:
            cid = connection.id
            stats[cid] += 1
            msgs[cid].append((timestamp, pos))
            if start is None:
                start = end = timestamp
            elif timestamp < start:
                start = timestamp
            elif timestamp > end:
                end = timestamp
            n = len(data)
            parts.append(pack(_OP_MESSAGE, 22 + n, cid, 0, timestamp, timestamp))
            parts.append(data)
            pos += 31 + n
            if pos > _CHUNK_LIMIT:
                self._append(parts, start, end)
                self.close_chunk()
                parts, start, end = [], None, None
                pos = self.chunk.bio.tell()
                msgs = self.chunk.msgs
        if parts:
            self._append(parts, start, end)

    def _append(self, parts: list, start: int, end: int) -> None:
        chunk = self.chunk
        chunk.bio.write(b''.join(parts))
        self.message_start_time = min(start, self.message_start_time)
        self.message_end_time = max(end, self.message_end_time)
        chunk.message_start_time = min(start, chunk.message_start_time)
        chunk.message_end_time = max(end, chunk.message_end_time)

    def __init__(self, path: Path, compression):
        super().__init__(path, compression)
        self._file = self.bio
        self._file.flush()
        self._fd = self._file.fileno()
        self._data_end = self._file.tell()    # end of the chunks written to the file
        self._file_end = self._data_end
        self.bio = _OffsetBuffer(self._data_end)
        self.checkpointing = False

    def _sync(self, version: int, metadata: str, final: bool) -> None:
        if self.chunk.msgs:
            self.close_chunk()                 # into self.bio, i.e. memory
        body = self.bio.getvalue()
        tail = _OffsetBuffer(self._data_end + len(body))
        self.bio = tail
        pending = self.chunk
        if not final:
            # a chunk holding only schema/channel records stays pending (the summary lists the
            # channels); on the final close McapWriter.close() writes it into the tail
            self.chunk = type(pending)(2**63 - 1, 0, io.BytesIO(), defaultdict(list))
        McapWriter.close(self, version, metadata)  # DataEnd, summary, footer, magic -> tail
        self.chunk = pending
        data = body + tail.value
        _pwrite_all(self._fd, data, self._data_end)
        end = self._data_end + len(data)
        if end < self._file_end:
            os.ftruncate(self._fd, end)
        self._file_end = end
        self._data_end += len(body)
        if final:
            self._file.close()
        else:
            self.bio = _OffsetBuffer(self._data_end)

    def close(self, version: int, metadata: str) -> None:
        """Write the pending chunk and the summary; close the file unless checkpointing."""
        self._sync(version, metadata, final=not self.checkpointing)

    def abort(self) -> None:
        """Close the file as it is (the last checkpoint stays readable)."""
        self._file.close()


class _Sqlite3CheckpointStorage(Sqlite3Writer):
    """rosbags' sqlite3 storage committing at every checkpoint."""

    def __init__(self, path: Path, compression):
        super().__init__(path, compression)
        self.conn.execute('PRAGMA synchronous=OFF')  # durable against a kill, not a power cut
        # the database file changes only at a commit (no dirty pages spilled in between), so a
        # reader opening it read-only (rosbags: immutable=1) after a kill sees the last commit
        self.conn.execute('PRAGMA cache_spill=OFF')
        self.conn.execute('PRAGMA cache_size=-262144')   # KiB: 256 MiB, far above a checkpoint
        self.checkpointing = False

    def close(self, version: int, metadata: str) -> None:
        """Commit; write the metadata row and close only when not checkpointing."""
        if self.checkpointing:
            self.conn.commit()
        else:
            super().close(version, metadata)


_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def storage_plugin(name: str) -> StoragePlugin:
    """The rosbags storage plugin called ``name`` (``'mcap'`` or ``'sqlite3'``)."""
    try:
        return _PLUGINS[name]
    except KeyError:
        raise ValueError(f'storage {name!r} not in {sorted(_PLUGINS)}') from None


class _MetadataTexts:
    """The two metadata texts of rosbags' ``Writer.close`` (``metadata.yaml`` and the storage's
    copy) without dumping YAML at every checkpoint.

    ``Writer.close`` dumps the bag's metadata with ruamel twice (8 ms a checkpoint hot, 22 ms in
    the graph, most of the recorder's checkpoint, bench/README.md).  Between two checkpoints only integers change
    (the counts, the start and the duration).  So the texts are dumped once for each set of
    connections, custom data and storage file, with a sentinel integer in place of each of
    those, in the layout ``Writer.close`` builds; a checkpoint then writes the integers into
    the gaps.  ``texts`` returns None when a sentinel does not appear as often as it was put
    in (the caller then lets ``Writer.close`` dump); tests compare the bags byte for byte with
    that path.
    """

    _SENTINEL = 7_919_000_000_000_000_000
    """The first sentinel (19 digits; the i-th is this + i)."""
    _TOKEN = re.compile(r'(?<![0-9])7919[0-9]{15}(?![0-9])')

    def __init__(self):
        self._key = None
        self._parts = None

    def texts(self, writer: Writer) -> tuple[str, str] | None:
        """``(storage text, metadata.yaml text)`` of ``writer``'s current state, or None."""
        conns = [c for c in writer.connections if isinstance(c.ext, ConnectionExtRosbag2)]
        key = (writer.version, writer.storage_plugin, writer.storage.path.name,
               tuple((c.id, c.topic, c.msgtype, c.ext.serialization_format,
                      repr(c.ext.offered_qos_profiles), c.digest) for c in conns),
               tuple(writer.custom_data.items()))
        if key != self._key:
            self._parts = self._template(writer, conns)
            self._key = key
        if self._parts is None:
            return None
        count = sum(writer.counts.values())
        values = [max(0, writer.max_timestamp - writer.min_timestamp), writer.min_timestamp,
                  count] + [writer.counts[c.id] for c in conns]
        return tuple(''.join(p if isinstance(p, str) else str(values[p]) for p in parts)
                     for parts in self._parts)

    def _template(self, writer: Writer, conns: list) -> tuple[list, list] | None:
        S = self._SENTINEL
        duration, start, count = S, S + 1, S + 2
        dump_qos = dump_qos_v9 if writer.version >= 9 else dump_qos_v8
        name = writer.storage.path.name
        info = {
            'version': writer.version,
            'storage_identifier': writer.storage_plugin.name.lower(),
            'relative_file_paths': [name],
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                    'serialization_format': c.ext.serialization_format,
                                    'offered_qos_profiles': dump_qos(c.ext.offered_qos_profiles),
                                    'type_description_hash': c.digest},
                 'message_count': S + 3 + i}
                for i, c in enumerate(conns)],
            'compression_format': '',
            'compression_mode': '',
            'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': dict(writer.custom_data) or None,
            'ros_distro': 'rosbags',
        }
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        texts = []
        for tree in (info, {'rosbag2_bagfile_information': info}):
            out = io.StringIO()
            yaml.dump(tree, out)
            texts.append(out.getvalue())
        texts[0] = texts[0].strip()
        expected = {S: 2, S + 1: 2, S + 2: 2, **{S + 3 + i: 1 for i in range(len(conns))}}
        parts = []
        for text in texts:
            found = [int(t) for t in self._TOKEN.findall(text)]
            if {v: found.count(v) for v in set(found)} != expected:
                return None
            pieces = self._TOKEN.split(text)
            filled = [pieces[0]]                 # text, value index, text, ...
            for token, piece in zip(found, pieces[1:]):
                filled += [token - S, piece]
            parts.append(filled)
        return parts[0], parts[1]


class CheckpointWriter(Writer):
    """A rosbags rosbag2 writer (format version 9) whose bag is readable after every checkpoint.

    Parameters
    ----------
    path : str or Path
        Bag directory; must not exist (the writer never overwrites).
    storage : {'mcap', 'sqlite3'}
        Storage plugin.

    Raises
    ------
    rosbags.rosbag2.WriterError
        If ``path`` exists.
    """

    STORAGE_PLUGINS = {
        StoragePlugin.SQLITE3: _Sqlite3CheckpointStorage,
        StoragePlugin.MCAP: _McapCheckpointStorage,
    }

    def __init__(self, path, storage: str = 'mcap'):
        super().__init__(path, version=9, storage_plugin=storage_plugin(storage))
        self._metadata = _MetadataTexts()

    def write_many(self, items) -> None:
        """:meth:`write` of each ``(connection, timestamp [ns], data)`` of ``items``, in order
        (the same bag; mcap builds the records in one pass, sqlite3 writes them one by one).

        Raises
        ------
        rosbags.rosbag2.WriterError
            If the bag is not open or a connection is not the bag's.
        """
        storage = self.storage
        batch = getattr(storage, 'write_many', None)
        if batch is None or self.compression_mode == CompressionMode.MESSAGE:
            for connection, timestamp, data in items:
                self.write(connection, timestamp, data)
            return
        if not items:
            return
        known = {id(c) for c in self.connections}
        for connection in {id(c): c for c, _, _ in items}.values():
            if id(connection) not in known and connection not in self.connections:
                raise WriterError(f'Tried to write to unknown connection {connection!r}.')
        counts = self.counts
        for connection, _, _ in items:
            counts[connection.id] += 1
        batch(items)
        # the storage's span covers every message it holds: the bag's, as write keeps it
        self.min_timestamp = min(storage.message_start_time, self.min_timestamp)
        self.max_timestamp = max(storage.message_end_time, self.max_timestamp)

    def open(self) -> None:
        """Create the bag directory and storage file, and write a first (empty) checkpoint."""
        super().open()
        self.set_custom_data(STATE_KEY, STATE_RECORDING)
        self.checkpoint()

    def checkpoint(self) -> None:
        """Make every message written so far durable and readable; the bag stays open."""
        storage = self.storage
        if storage is None:
            raise RuntimeError(f'bag {self.path} is not open')
        storage.checkpointing = True
        try:
            self._close()                      # storage checkpoint, then metadata.yaml (atomic)
        finally:
            storage.checkpointing = False
            self.storage = storage

    def close(self) -> None:
        """Write everything, mark the bag closed and close it."""
        self.set_custom_data(STATE_KEY, STATE_CLOSED)
        self._close()

    def _close(self) -> None:
        """rosbags' ``Writer.close``, its metadata texts from :class:`_MetadataTexts` (the
        same bytes); ``Writer.close`` itself with compression or when the template fails."""
        texts = (self._metadata.texts(self) if self.storage is not None
                 and self.compression_mode == CompressionMode.NONE else None)
        if texts is None:
            super().close()
            return
        info, full = texts
        self.storage.close(self.version, info)
        self.storage = None
        tmp = self.metapath.with_suffix('.yaml.tmp')
        tmp.write_text(full, 'utf8')
        tmp.replace(self.metapath)


# --- QoS and types ----------------------------------------------------------------------------

def _time_to_bag(duration) -> QosTime:
    ns = int(duration.nanoseconds)
    sec, nsec = divmod(ns, 1_000_000_000)
    return QosTime(sec, nsec)


def qos_to_bag(profile) -> Qos:
    """The rosbags :class:`~rosbags.interfaces.Qos` of an rclpy ``QoSProfile``.

    The enum values of rclpy and rosbags are both rmw's, so they map by value.
    """
    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=_time_to_bag(profile.deadline),
        lifespan=_time_to_bag(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=_time_to_bag(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


def qos_from_bag(qos: Qos, min_depth: int = 1):
    """An rclpy ``QoSProfile`` from a recorded offered profile (history, depth, reliability,
    durability; deadline, lifespan and liveliness are left at their defaults, as ``ros2 bag play``
    does).  Unknown or system-default policies fall back to keep-last / reliable / volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    history = HistoryPolicy.KEEP_ALL if qos.history == QosHistory.KEEP_ALL \
        else HistoryPolicy.KEEP_LAST
    reliability = ReliabilityPolicy.BEST_EFFORT if qos.reliability == QosReliability.BEST_EFFORT \
        else ReliabilityPolicy.RELIABLE
    durability = DurabilityPolicy.TRANSIENT_LOCAL \
        if qos.durability == QosDurability.TRANSIENT_LOCAL else DurabilityPolicy.VOLATILE
    return QoSProfile(history=history, depth=max(int(qos.depth), min_depth),
                      reliability=reliability, durability=durability)


def msgtype_of(msg_class) -> str:
    """``'sensor_msgs/msg/Image'`` for ``sensor_msgs.msg.Image``."""
    package = msg_class.__module__.split('.')[0]
    return f'{package}/msg/{msg_class.__name__}'


def msg_class_of(msgtype: str):
    """The rclpy message class of ``'pkg/msg/Name'``.

    Raises
    ------
    ValueError
        If the name is malformed or the package is not importable.
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or not all(parts):
        raise ValueError(f'not a ROS 2 type name: {msgtype!r} (expected pkg/msg/Name)')
    try:
        module = importlib.import_module(f'{parts[0]}.{parts[1]}')
        return getattr(module, parts[2])
    except (ImportError, AttributeError) as exc:
        raise ValueError(f'message type {msgtype} is not importable: {exc}') from None


_typestore = None


def msgdef_of(msgtype: str) -> tuple[str, str]:
    """``(message definition text, RIHS01 hash)`` of ``msgtype`` from rosbags' Jazzy type store.

    Raises
    ------
    ValueError
        If the type store does not know the type.
    """
    global _typestore
    from rosbags.typesys import Stores, get_typestore

    if _typestore is None:
        _typestore = get_typestore(Stores.ROS2_JAZZY)
    try:
        msgdef, _ = _typestore.generate_msgdef(msgtype, ros_version=2)
        return msgdef, _typestore.hash_rihs01(msgtype)
    except Exception as exc:  # rosbags raises KeyError/TypesysError for unknown types
        raise ValueError(f'message type {msgtype} unknown to the rosbags Jazzy type store: '
                         f'{exc}') from None


# --- reading, repair --------------------------------------------------------------------------

def storage_files(path) -> list[Path]:
    """The storage files (``*.mcap``, ``*.db3``) of bag directory ``path``."""
    path = Path(path)
    return sorted(p for p in path.iterdir() if p.suffix in ('.mcap', '.db3'))


def bag_state(path) -> str | None:
    """``custom_data['pprobot.state']`` of the bag's ``metadata.yaml`` (None if absent)."""
    from ruamel.yaml import YAML

    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        return None
    info = YAML(typ='safe').load(meta.read_text()).get('rosbag2_bagfile_information', {})
    return (info.get('custom_data') or {}).get(STATE_KEY)


def _u64(b: bytes, at: int) -> int:
    return struct.unpack_from('<Q', b, at)[0]


def _u32(b: bytes, at: int) -> int:
    return struct.unpack_from('<I', b, at)[0]


def _chunk_ok(rec: bytes) -> bool:
    """True if an uncompressed chunk record body parses exactly into schema/channel/message
    records (a torn or overwritten chunk does not)."""
    if len(rec) < 40:
        return False
    uncompressed = _u64(rec, 16)
    n = _u32(rec, 28)
    at = 32 + n
    if n != 0 or len(rec) < at + 8:           # rosbags writes no compression for our bags
        return False
    size = _u64(rec, at)
    at += 8
    if size != uncompressed or at + size != len(rec):
        return False
    end = at + size
    while at < end:
        if at + 9 > end or rec[at] not in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
            return False
        at += 9 + _u64(rec, at + 1)
    return at == end


def _mcap_intact_end(data: bytes) -> int:
    """Offset after the last intact record of the data section (header, chunks, indexes)."""
    if not data.startswith(_MCAP_MAGIC) or len(data) < 17 or data[8] != _OP_HEADER:
        raise ValueError('not an MCAP file (bad magic or header)')
    at = 8
    good = None
    while at + 9 <= len(data):
        op, length = data[at], _u64(data, at + 1)
        end = at + 9 + length
        if end > len(data):
            break
        if op == _OP_HEADER and at == 8:
            pass
        elif op == _OP_CHUNK:
            if not _chunk_ok(data[at + 9:end]):
                break
        elif op == _OP_MESSAGE_INDEX:
            if length < 6 or 6 + _u32(data, at + 11) != length:
                break
        elif op not in (_OP_SCHEMA, _OP_CHANNEL):
            break
        good = end
        at = end
    if good is None:
        raise ValueError('MCAP file has no intact header')
    return good


def _mcap_footer_ok(path: Path) -> bool:
    with path.open('rb') as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < 8 + 37:
            return False
        f.seek(size - 37)
        tail = f.read(37)
        if tail[-8:] != _MCAP_MAGIC or tail[0] != _OP_FOOTER:
            return False
        summary_start = _u64(tail, 9)
        if summary_start == 0:
            return True
        if summary_start >= size - 37:
            return False
        f.seek(summary_start)
        return f.read(1)[0] in (_OP_SCHEMA, _OP_CHANNEL, 0x08, 0x0D, 0x0B, 0x0E, _OP_FOOTER)


def _repair_mcap(path: Path) -> bool:
    if _mcap_footer_ok(path):
        return False
    data = path.read_bytes()
    good = _mcap_intact_end(data)
    # no summary: readers scan the data section (summary_start = 0 in the footer)
    data_end = bytes([_OP_DATA_END]) + struct.pack('<QI', 4, 0)
    footer = bytes([_OP_FOOTER]) + struct.pack('<QQQI', 20, 0, 0, 0)
    with path.open('r+b') as f:
        f.seek(good)
        f.write(data_end + footer + _MCAP_MAGIC)
        f.truncate()
    return True


def _repair_sqlite(path: Path) -> bool:
    journal = path.with_name(path.name + '-journal')
    if not journal.exists():
        return False
    conn = sqlite3.connect(str(path))          # read-write: rolls the hot journal back
    try:
        conn.execute('SELECT count(*) FROM messages').fetchone()
    finally:
        conn.close()
    return True


def repair(path) -> list[str]:
    """Make an unclosed bag (recorder killed) readable; no-op on a closed or intact bag.

    An mcap file whose footer or summary is torn is cut after its last intact chunk and given a
    footer without summary (readers then scan it); a hot sqlite journal is rolled back.

    Returns
    -------
    list of str
        Names of the files repaired.
    """
    repaired = []
    for f in storage_files(path):
        fixed = _repair_mcap(f) if f.suffix == '.mcap' else _repair_sqlite(f)
        if fixed:
            repaired.append(f.name)
    return repaired


def open_reader(path) -> Reader:
    """An open :class:`rosbags.rosbag2.Reader` of bag directory ``path``, after :func:`repair`.

    Raises
    ------
    FileNotFoundError
        If ``path`` or its ``metadata.yaml`` does not exist.
    """
    path = Path(path)
    if not (path / 'metadata.yaml').is_file():
        raise FileNotFoundError(f'{path}: not a rosbag2 directory (no metadata.yaml)')
    if bag_state(path) != STATE_CLOSED:
        repair(path)
    reader = Reader(path)
    reader.open()
    return reader
