"""A bag decoded by each of the common readers, independently, and the messages as plain values.

Readers (:data:`READERS`):

- ``'rosbags'``: ``rosbags.highlevel.AnyReader`` and its strict ``deserialize`` (the way rosbags'
  documentation reads a bag; mcap and sqlite3), with the type definitions stored in the bag;
- ``'mcap_ros2'``: the ``mcap`` reader with ``mcap_ros2``'s decoder (mcap bags only);
- ``'rclpy'``: ``rclpy.serialization.deserialize_message`` of the bytes read from the storage
  file by the ``mcap`` library or by ``sqlite3``, without rosbags.

:func:`plain` turns a message of any of them into nested dicts and lists of Python scalars, so
the readers' results can be compared field by field.  An unclosed bag is repaired first
(:func:`~pprobot_tools.bagfile.repair`), as :func:`~pprobot_tools.bagfile.open_reader` does.
"""
from __future__ import annotations

import array
import dataclasses
import sqlite3
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

from .bagfile import STATE_CLOSED, bag_state, msg_class_of, repair, storage_files

__all__ = ['READERS', 'readers_for', 'iter_decoded', 'plain', 'decode_counts_of',
           'decode_counts']

READERS = ('rosbags', 'mcap_ros2', 'rclpy')


def readers_for(bag) -> tuple[str, ...]:
    """The readers of :data:`READERS` that apply to ``bag`` (``mcap_ros2`` needs mcap files)."""
    files = storage_files(bag)
    return READERS if files and all(f.suffix == '.mcap' for f in files) else ('rosbags', 'rclpy')


def _raw_messages(bag: Path):
    """(topic, msgtype, log time ns, bytes) from the storage files, without rosbags."""
    from mcap.reader import make_reader

    for f in storage_files(bag):
        if f.suffix == '.mcap':
            with f.open('rb') as stream:
                for schema, channel, message in make_reader(stream).iter_messages(
                        log_time_order=False):
                    yield channel.topic, schema.name, message.log_time, message.data
        else:
            conn = sqlite3.connect(f'file:{f}?immutable=1', uri=True)
            try:
                rows = conn.execute('SELECT topics.name, topics.type, messages.timestamp, '
                                    'messages.data FROM messages JOIN topics '
                                    'ON messages.topic_id = topics.id ORDER BY messages.id')
                yield from rows
            finally:
                conn.close()


def iter_decoded(bag, reader: str):
    """``(topic, log time ns, message)`` of every message of ``bag`` decoded by ``reader``.

    A message that does not decode raises the reader's own exception.

    Raises
    ------
    ValueError
        If ``reader`` is not one of :func:`readers_for` ``(bag)``.
    """
    bag = Path(bag)
    if reader not in readers_for(bag):
        raise ValueError(f'reader {reader!r} not in {readers_for(bag)} for {bag}')
    if bag_state(bag) != STATE_CLOSED:
        repair(bag)
    if reader == 'rosbags':
        from rosbags.highlevel import AnyReader

        with AnyReader([bag]) as r:
            for conn, t_ns, data in r.messages():
                yield conn.topic, t_ns, r.deserialize(data, conn.msgtype)
    elif reader == 'mcap_ros2':
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        for f in storage_files(bag):
            with f.open('rb') as stream:
                decoded = make_reader(stream, decoder_factories=[DecoderFactory()])
                for _, channel, message, msg in decoded.iter_decoded_messages(
                        log_time_order=False):
                    if msg is None:
                        raise ValueError(f'{f}: a message of {channel.topic} did not decode')
                    yield channel.topic, message.log_time, msg
    else:
        from rclpy.serialization import deserialize_message

        classes = {}
        for topic, msgtype, t_ns, data in _raw_messages(bag):
            cls = classes.get(msgtype)
            if cls is None:
                cls = classes[msgtype] = msg_class_of(msgtype)
            yield topic, t_ns, deserialize_message(bytes(data), cls)


def plain(value):
    """A message of any reader as nested dicts / lists of ints, floats and strs.

    rclpy's ``byte`` fields (a 1-byte ``bytes``) become ints, as rosbags and mcap_ros2 give
    them; ``uint8[]`` (rclpy's ``array('B')``, rosbags' numpy ``uint8``, mcap_ros2's ``bytes``)
    becomes ``bytes``, other arrays lists.
    """
    if hasattr(value, 'get_fields_and_field_types'):          # rclpy message
        out = {}
        for name, kind in value.get_fields_and_field_types().items():
            v = getattr(value, name)
            out[name] = v[0] if kind in ('byte', 'octet') and isinstance(v, bytes) else plain(v)
        return out
    if dataclasses.is_dataclass(value) and not isinstance(value, type):   # rosbags message
        # ROS field names start with a lower-case letter; rosbags' dataclasses also carry
        # __msgtype__ and the constants (upper case)
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name[0].islower()}
    if isinstance(value, SimpleNamespace):                   # mcap_ros2 message (slots)
        names = getattr(type(value), '__slots__', None) or list(vars(value))
        return {k: plain(getattr(value, k)) for k in names}
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, array.array):
        return value.tobytes() if value.typecode == 'B' else value.tolist()
    if getattr(value, 'dtype', None) is not None and value.dtype == 'uint8' and value.ndim == 1:
        return value.tobytes()                                # rosbags' uint8[]
    if hasattr(value, 'tolist'):                              # numpy array or scalar
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    return value


def decode_counts_of(bag, reader: str) -> dict:
    """``{'decoded': {topic: n}, 'failed': {topic: n}, 'error': str}`` of one reader.

    rosbags decodes message by message (a failing message is counted, the others still are);
    another reader that raises stops there.  ``error`` is the first error, ``''`` if none.
    """
    decoded: dict = defaultdict(int)
    failed: dict = defaultdict(int)
    if reader == 'rosbags':
        error = _count_rosbags(Path(bag), decoded, failed)
    else:
        error = ''
        try:
            for topic, _, _ in iter_decoded(bag, reader):
                decoded[topic] += 1
        except Exception as exc:                   # report it, whatever the reader raised
            error = f'{type(exc).__name__}: {exc}'
    return {'decoded': dict(decoded), 'failed': dict(failed), 'error': error}


def decode_counts(bag) -> dict:
    """:func:`decode_counts_of` for every reader of :func:`readers_for` ``(bag)``."""
    return {reader: decode_counts_of(bag, reader) for reader in readers_for(bag)}


def _count_rosbags(bag: Path, decoded: dict, failed: dict) -> str:
    """rosbags per message: one failing message does not stop the count of the others."""
    from rosbags.highlevel import AnyReader

    if bag_state(bag) != STATE_CLOSED:
        repair(bag)
    first_error = ''
    with AnyReader([bag]) as r:
        for conn, _, data in r.messages():
            try:
                r.deserialize(data, conn.msgtype)
                decoded[conn.topic] += 1
            except Exception as exc:               # rosbags' SerdeError and the like
                failed[conn.topic] += 1
                first_error = first_error or f'{type(exc).__name__}: {exc}'
    return first_error
