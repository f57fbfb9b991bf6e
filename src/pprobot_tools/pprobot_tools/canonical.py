"""Serialized messages cut to their canonical CDR length, so that every reader accepts them.

rclpy's serializer (rmw_fastrtps' type support) reports a ``sensor_msgs/JointState`` with three
names and positions and empty ``velocity`` / ``effort`` as 108 bytes, where the message ends at
byte 100: its size estimate aligns each empty ``float64[]`` to 8 bytes.  The 8 bytes after the
last field belong to no field; they are whatever the serializer's buffer held (zeros, or leftover
memory: ``607f000060066ab2`` was seen).  DDS also pads every payload to a multiple of 4 bytes
(a DiagnosticArray whose last string ends anywhere arrives with up to 3 more zero bytes, which
every reader accepts).  rosbags' strict ``deserialize_cdr`` refuses a message
more than 3 bytes longer than its fields ("CDR message size mismatch"); rclpy's
``deserialize_message`` and ``mcap-ros2-support`` read the fields and ignore the rest.

:func:`canonical_length` walks the message's fields (the lengths of strings and sequences, their
alignment: nothing is decoded) and returns the offset after the last field, which is also the
length rosbags' own serializer writes.  The walk is rosbags' generated size walker of the type
(``getsize_cdr_to_ros1``), except for JointState and PointStamped (6 of the graph's 6.3 kHz),
which have their own, faster and tested equal to rosbags' on valid and on corrupted messages;
:class:`Canonicalizer` does not walk again a message of the layout it walked last.
:func:`canonicalize` cuts a message there when that is safe:

- little-endian plain CDR (encapsulation ``00 01 00 00``, what rclpy writes on x86_64); other
  encapsulations are returned unchanged;
- the walk ends inside the message (a malformed or truncated message is returned unchanged, for
  the readers to judge as they would have);
- at most :data:`MAX_SURPLUS_BYTES` follow the last field (more means the bytes are not this
  type's layout, and they are kept).

The bytes dropped are outside every field, so every reader decodes the same values from the cut
message as from the original (``tests/tools/test_canonical.py`` checks it field by field).  The
same function makes a bag recorded before the recorder cut its messages readable by rosbags:
``typestore.deserialize_cdr(canonicalize(data, msgtype), msgtype)``.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

from rosbags.serde import SerdeError

__all__ = ['MAX_SURPLUS_BYTES', 'canonical_length', 'rosbags_canonical_length', 'canonicalize',
           'Canonicalizer']

MAX_SURPLUS_BYTES = 64
"""Largest number of bytes after the last field that :func:`canonicalize` drops.

Seen: 8 (rclpy's JointState: 4 bytes of alignment for each of its two empty ``float64[]``) and
up to 3 (DDS's padding of the payload to 4 bytes)."""

_CDR_LE = b'\x00\x01\x00\x00'
_JOINT_STATE = 'sensor_msgs/msg/JointState'
_typestore = None
_walkers: dict = {}


_U32 = struct.Struct('<I')


def _string_end(raw: bytes, pos: int) -> int:
    """End of the CDR string at ``pos`` (length with its NUL, bytes, NUL); ValueError if the
    length is 0 or the last byte not NUL, as rosbags refuses it."""
    end = pos + 4 + _U32.unpack_from(raw, pos)[0]
    if end == pos + 4 or raw[end - 1] != 0:
        raise ValueError(f'string at {pos} not NUL-terminated')
    return end


def _joint_state_walk(raw: bytes) -> tuple[int, tuple[tuple[int, int], ...]]:
    """Offset after the last field of a little-endian CDR ``sensor_msgs/JointState`` [bytes], and
    the spans ``[start, stop)`` of the bytes the walk reads (frame id, names, sequence lengths).

    The same walk as rosbags' for this type (``tests/tools/test_canonical.py`` checks it on any
    JointState), in a third of its time: JointState is 4 kHz of the graph's 6.3 kHz.  Alignment
    is relative to the end of the 4-byte encapsulation header; an empty sequence has no element
    alignment.  The spans leave out the stamp and the float64 values, which the walk skips (see
    :class:`Canonicalizer`).  Raises struct.error or ValueError if the message is truncated or
    malformed.
    """
    u32 = _U32.unpack_from
    n = len(raw)
    pos = _string_end(raw, 12)                  # header: stamp (8 bytes), frame_id
    pos += -pos % 4
    count = u32(raw, pos)[0]
    pos += 4
    if 5 * count > n - pos:                     # every name takes >= 5 bytes
        raise ValueError(f'{count} names in {n} bytes')
    for _ in range(count):
        pos += -pos % 4
        pos = _string_end(raw, pos)
    spans = [(12, pos)]
    for _ in range(3):                          # position, velocity, effort
        pos += -pos % 4
        count = u32(raw, pos)[0]
        if pos - spans[-1][1] < 8:              # only alignment in between: one span
            spans[-1] = (spans[-1][0], pos + 4)
        else:
            spans.append((pos, pos + 4))
        pos += 4
        if count:
            pos += -(pos - 4) % 8
            pos += 8 * count
    return pos, tuple(spans)


def _point_stamped_walk(raw: bytes) -> tuple[int, tuple[tuple[int, int], ...]]:
    """:func:`_joint_state_walk` for a ``geometry_msgs/PointStamped`` (2 kHz of the graph: the
    ground truth): the header's frame id, then three float64 (tested equal to rosbags' walk on
    valid and on corrupted messages)."""
    pos = _string_end(raw, 12)                  # header: stamp (8 bytes), frame_id
    spans = ((12, pos),)
    pos += -(pos - 4) % 8                       # point: x, y, z
    return pos + 24, spans


_SHAPED_WALKS = {_JOINT_STATE: _joint_state_walk, 'geometry_msgs/msg/PointStamped': _point_stamped_walk}
"""The types with a walk of their own, which also says which bytes it read."""


def _walker(msgtype: str):
    """The CDR size walker of ``msgtype``: ``walk(raw) -> end``, raw with its CDR header
    (rosbags' ``getsize_cdr_to_ros1`` of the Jazzy store; JointState's own, faster)."""
    global _typestore
    walk = _walkers.get(msgtype)
    if walk is None:
        from rosbags.typesys import Stores, get_typestore

        if _typestore is None:
            _typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            rosbags_walk = _typestore.get_msgdef(msgtype).getsize_cdr_to_ros1
        except Exception as exc:  # rosbags raises TypesysError / KeyError for unknown types
            raise ValueError(f'message type {msgtype} unknown to the rosbags Jazzy type store: '
                             f'{exc}') from None

        def walk(raw, _walk=rosbags_walk, _store=_typestore):
            return 4 + _walk(memoryview(raw)[4:], 0, None, 0, _store)[0]

        shaped = _SHAPED_WALKS.get(msgtype)
        if shaped is not None:
            def walk(raw, _walk=shaped):
                return _walk(raw)[0]
        _walkers[msgtype] = walk
    return walk


def rosbags_canonical_length(data, msgtype: str) -> int | None:
    """:func:`canonical_length` by rosbags' generated walker for every type (the reference the
    faster JointState walk is tested against)."""
    _walker(msgtype)
    if len(data) < 4 or bytes(data[:4]) != _CDR_LE:
        return None
    try:
        end = 4 + _typestore.get_msgdef(msgtype).getsize_cdr_to_ros1(
            memoryview(data)[4:], 0, None, 0, _typestore)[0]
    except (struct.error, SerdeError, ValueError, IndexError):
        return None
    return end if end <= len(data) else None


def canonical_length(data, msgtype: str) -> int | None:
    """The offset after the last field of a serialized message [bytes], or None.

    Parameters
    ----------
    data : bytes or memoryview
        Serialized message with its 4-byte CDR encapsulation header.
    msgtype : str
        ROS type name, ``pkg/msg/Name``.

    Returns
    -------
    int or None
        ``4 +`` the length of the fields (what rosbags' serializer writes for the decoded
        message); None if ``data`` is not little-endian plain CDR or its fields do not fit in it.

    Raises
    ------
    ValueError
        If rosbags' Jazzy type store does not know ``msgtype``.
    """
    return _end(data, _walker(msgtype))


def _end(data, walk) -> int | None:
    """:func:`canonical_length` with the type's walker."""
    if data[:4] != _CDR_LE:
        return None
    try:
        end = walk(data)
    except (struct.error, SerdeError, ValueError, IndexError):
        return None
    return end if end <= len(data) else None


def canonicalize(data: bytes, msgtype: str) -> bytes:
    """``data`` cut after its last field when the surplus is at most :data:`MAX_SURPLUS_BYTES`.

    Returns ``data`` itself when nothing is cut (already canonical, another encapsulation,
    malformed, or too large a surplus).  See the module docstring.
    """
    end = canonical_length(data, msgtype)
    if end is None or end == len(data) or len(data) - end > MAX_SURPLUS_BYTES:
        return data
    return bytes(memoryview(data)[:end])


@dataclass
class Canonicalizer:
    """:func:`canonicalize` for one topic, with counts.

    Attributes
    ----------
    msgtype : str
        ROS type name of the topic.
    cut : int
        Messages shortened.
    bytes_dropped : int
        Bytes removed from them in total.
    nonzero_surplus : int
        Shortened messages whose dropped bytes were not all zero (uninitialised memory of the
        serializer's buffer: harmless, no reader reads it).
    kept : int
        Messages left as they were although not canonical (another encapsulation, malformed,
        or a surplus above :data:`MAX_SURPLUS_BYTES`).
    """

    msgtype: str
    cut: int = 0
    bytes_dropped: int = 0
    nonzero_surplus: int = 0
    kept: int = 0

    def __post_init__(self):
        self._walk = _walker(self.msgtype)     # an unknown type fails here, not per message
        self._shaped = _SHAPED_WALKS.get(self.msgtype)
        # the last message a shaped walk walked: (its length, its canonical length,
        # ((start, stop, bytes), ...) the bytes the walk read)
        self._shape = None

    def _length(self, data) -> int | None:
        """:func:`canonical_length` of ``data``.  A publisher sends one layout: a message of the
        previous one's length whose bytes the walk reads (encapsulation, frame id, names,
        sequence lengths) are the previous one's would be walked the same way to the same
        end, so it is not walked again (only the stamp and the values differ)."""
        n = len(data)
        shape = self._shape
        if shape is not None and shape[0] == n:
            for start, stop, read in shape[2]:
                if data[start:stop] != read:
                    break
            else:
                return shape[1]
        if self._shaped is None:
            return _end(data, self._walk)
        spans = []

        def walk(raw, _walk=self._shaped):      # the shaped walk, keeping the spans it read
            end, read = _walk(raw)
            spans.extend(read)
            return end

        end = _end(data, walk)
        if end is not None:
            self._shape = (n, end, tuple((a, b, bytes(data[a:b])) for a, b in [(0, 4)] + spans))
        return end

    def __call__(self, data: bytes) -> bytes:
        """The canonical form of ``data`` (see :func:`canonicalize`)."""
        end = self._length(data)
        n = len(data)
        if end == n:
            return data
        if end is None or n - end > MAX_SURPLUS_BYTES:
            self.kept += 1
            return data
        self.cut += 1
        self.bytes_dropped += n - end
        if any(data[end:]):
            self.nonzero_surplus += 1
        return bytes(data[:end])
