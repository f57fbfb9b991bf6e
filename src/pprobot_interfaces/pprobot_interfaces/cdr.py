"""Raw CDR: the graph's high-rate messages read from and written to their serialized bytes.

At 2 kHz, rclpy's conversion between a Python message and its serialized form is a large part of
a loop's budget (bench/README.md has the figures).  The polled loops therefore take samples with
``take_message(..., raw=True)`` and publish pre-serialized bytes; this module is the only place
that knows the bytes:

- :func:`header_stamp_ns`: the ``header.stamp`` of any stamped message;
- :class:`RawJointState`: a ``sensor_msgs/JointState`` read by name, both byte orders, with a
  fast path for a publisher's fixed layout and ``deserialize_message`` for any layout the reader
  does not know (another encapsulation such as XCDR2);
- :func:`read_point_stamped`: a ``geometry_msgs/PointStamped``; :func:`read_image`: a
  ``sensor_msgs/Image`` (its pixels a view of the bytes);
- :class:`RawTemplate`: a message serialized once, whose stamp and float64 values are patched in
  place (:func:`joint_state_template`, :func:`point_template`);
- :class:`RawImage`: a mono8 ``sensor_msgs/Image`` serialized once, whose pixels are a numpy view
  of its bytes and whose stamp is patched in place (the camera's 200 Hz frames).

The readers return light objects with the attributes the validating readers of
:mod:`~pprobot_interfaces.joint_state` and :mod:`~pprobot_interfaces.point` read, so the
validation and its rejection reasons (:class:`~pprobot_interfaces.rejects.MessageRejected`) are
the contract's own.

Layout (XCDR1, as rclpy writes it): a 4-byte encapsulation header (``00 00`` big endian,
``00 01`` little endian), then the fields, each aligned to its size relative to the end of that
header; rclpy pads the buffer's end to a multiple of 4.
"""
from __future__ import annotations

import math
import struct
from array import array
from types import SimpleNamespace
from typing import Any, Callable, Sequence

from .contract import ROBOT_FRAME
from .joint_state import joint_state_to_array, make_joint_state
from .point import position_to_point
from .rejects import MessageRejected
from .stamps import check_stamp

__all__ = ['header_stamp_ns', 'RawJointState', 'read_point_stamped', 'RawTemplate',
           'joint_state_template', 'point_template', 'RawImage', 'read_image']

_NS = 1_000_000_000
_STAMP = {1: struct.Struct('<iI'), 0: struct.Struct('>iI')}
_U32 = {1: struct.Struct('<I'), 0: struct.Struct('>I')}
_FIELDS = ('position', 'velocity', 'effort')


def _order(raw) -> int | None:
    """1 for little-endian XCDR1, 0 for big-endian, None for another encapsulation."""
    if len(raw) < 4 or raw[0] != 0 or raw[1] > 1:
        return None
    return raw[1]


def _align(offset: int, n: int) -> int:
    """``offset`` rounded up to a multiple of ``n`` relative to the end of the 4-byte header."""
    return offset + (-(offset - 4) % n)


def header_stamp_ns(raw: bytes) -> int | None:
    """``header.stamp`` [ns] of a serialized message whose first field is a ``std_msgs/Header``
    (JointState, PointStamped, Image ...): the 8 bytes after the encapsulation header, in either
    byte order; None for another encapsulation, bytes too short or a stamp out of range."""
    little = _order(raw)
    if little is None or len(raw) < 12:
        return None
    sec, nanosec = _STAMP[little].unpack_from(raw, 4)
    if sec < 0 or nanosec >= _NS:
        return None
    return sec * _NS + nanosec


def _deserialized(raw: bytes, msg_type):
    """``deserialize_message``, an undecodable buffer as MessageRejected('wrong_length')."""
    from rclpy.serialization import deserialize_message
    try:
        return deserialize_message(bytes(raw), msg_type)
    except Exception as exc:          # rclpy raises RMWError / RuntimeError on bad bytes
        raise MessageRejected('wrong_length', f'undecodable {msg_type.__name__} ({exc})') from None


class RawJointState:
    """Reads a serialized ``sensor_msgs/JointState``: one field of the named joints and its stamp.

    Parameters
    ----------
    names : sequence of str
        The joints :meth:`read` returns, in order (e.g. ``ACTIVE_JOINTS``).
    field : str
        ``'position'`` (the encoders), ``'velocity'`` or ``'effort'`` (the torques).
    check_stamps : bool
        Refuse a zero, malformed stamp (``check_stamp``); False returns any stamp as it is.

    Attributes
    ----------
    fast, slow : int
        Messages read by the fast path and by the full parse.
    """

    @staticmethod
    def parse(raw: bytes, strict: bool = False, field: str = 'position') -> SimpleNamespace:
        """The fields of a serialized JointState, as a light message.

        XCDR1 in either byte order is read directly; any other encapsulation goes through
        ``deserialize_message``.  ``strict``: the ``field`` array whose length is not the number
        of names is refused before it is unpacked (a hostile 10^5-value array would otherwise
        cost milliseconds), and the other arrays of the wrong length are skipped.  The result has
        ``header.stamp.sec/nanosec``, ``name``, ``position``, ``velocity``, ``effort`` and
        ``values_at`` (offset of ``field``'s first value, None when read another way).

        Raises
        ------
        MessageRejected
            ``'wrong_length'`` for bytes that are no JointState, or a strict length mismatch.
        """
        little = _order(raw)
        if little is None:
            from sensor_msgs.msg import JointState
            m = _deserialized(raw, JointState)
            return SimpleNamespace(header=m.header, name=list(m.name), position=tuple(m.position),
                                   velocity=tuple(m.velocity), effort=tuple(m.effort),
                                   values_at=None)
        wanted = _FIELDS.index(field)
        try:
            u32 = _U32[little]
            sec, nanosec = _STAMP[little].unpack_from(raw, 4)
            pos = 12
            pos = _align(pos + 4 + u32.unpack_from(raw, pos)[0], 4)    # frame_id, NUL included
            count = u32.unpack_from(raw, pos)[0]
            pos += 4
            names = []
            for _ in range(count):
                pos = _align(pos, 4)
                n = u32.unpack_from(raw, pos)[0]
                names.append(bytes(raw[pos + 4:pos + 3 + n]).decode())
                pos += 4 + n
            arrays, values_at = [], None
            for i in range(3):
                pos = _align(pos, 4)
                n = u32.unpack_from(raw, pos)[0]
                pos += 4
                if n:
                    pos = _align(pos, 8)
                    if 8 * n > len(raw) - pos:
                        raise MessageRejected('wrong_length', f'{_FIELDS[i]}: {n} values in '
                                                              f'{len(raw) - pos} bytes')
                    if strict and n != count:
                        if i == wanted:
                            raise MessageRejected('wrong_length',
                                                  f'{n} {_FIELDS[i]} values for {count} names')
                        arrays.append(())
                    else:
                        if i == wanted:
                            values_at = pos
                        arrays.append(struct.unpack_from(f'{"<" if little else ">"}{n}d', raw, pos))
                    pos += 8 * n
                else:
                    arrays.append(())
        except (struct.error, IndexError, UnicodeDecodeError) as exc:
            raise MessageRejected('wrong_length', f'malformed JointState CDR ({exc})') from None
        stamp = SimpleNamespace(sec=sec, nanosec=nanosec)
        return SimpleNamespace(header=SimpleNamespace(stamp=stamp), name=names,
                               position=arrays[0], velocity=arrays[1], effort=arrays[2],
                               values_at=values_at)

    def __init__(self, names: Sequence[str], field: str = 'position', check_stamps: bool = True):
        if field not in _FIELDS:
            raise ValueError(f'field must be one of {_FIELDS}, got {field!r}')
        self.names = tuple(names)
        self.field = field
        self.check_stamps = check_stamps
        self._layout: tuple[int, bytes, int, struct.Struct] | None = None
        self.fast = self.slow = 0

    def read(self, raw: bytes) -> tuple[list[float], int]:
        """``field`` of :attr:`names` (e.g. [rad] or [N m]) and the stamp [ns] of a serialized
        JointState.

        Raises MessageRejected exactly as ``joint_state_to_array`` (and ``check_stamp``) do on
        the parsed message.  Fast path: once a valid message listed exactly :attr:`names`, in
        order, every message with the same byte order and the same bytes from ``frame_id`` to the
        values (same frame, names and lengths: the publisher's fixed layout) is read with one
        ``unpack``; anything unusual (another layout, a non-finite value, a bad stamp) takes the
        full path, which says why.
        """
        layout = self._layout
        if layout is not None:
            little, key, at, values_of = layout
            if len(raw) > 1 and raw[1] == little and raw.startswith(key, 12):
                sec, nanosec = _STAMP[little].unpack_from(raw, 4)
                values = values_of.unpack_from(raw, at)
                if sec >= 0 and 0 <= nanosec < _NS and (sec or nanosec or not self.check_stamps) \
                        and all(map(math.isfinite, values)):
                    self.fast += 1
                    return list(values), sec * _NS + nanosec
        self.slow += 1
        m = RawJointState.parse(raw, strict=True, field=self.field)
        values = joint_state_to_array(m, self.names, self.field).tolist()
        if self.check_stamps:
            stamp = check_stamp(m.header.stamp)
        else:
            stamp = m.header.stamp.sec * _NS + m.header.stamp.nanosec
        if tuple(m.name) == self.names and m.values_at is not None:
            little = raw[1]
            self._layout = (little, bytes(raw[12:m.values_at]), m.values_at,
                            struct.Struct(('<' if little else '>') + f'{len(self.names)}d'))
        return values, stamp


def read_point_stamped(raw: bytes) -> SimpleNamespace:
    """The fields of a serialized ``geometry_msgs/PointStamped``, as a light message.

    The result has ``header.stamp.sec/nanosec``, ``header.frame_id`` and ``point.x/y/z``, what
    :func:`~pprobot_interfaces.point.point_to_pixel` and ``check_stamp`` read.  XCDR1 in either
    byte order is read directly, any other encapsulation through ``deserialize_message``.

    Raises
    ------
    MessageRejected
        ``'wrong_length'`` for bytes that are no PointStamped.
    """
    little = _order(raw)
    if little is None:
        from geometry_msgs.msg import PointStamped
        return _deserialized(raw, PointStamped)
    try:
        o = '<' if little else '>'
        header, at = _header(raw, o)
        x, y, z = struct.unpack_from(o + '3d', raw, _align(at, 8))
    except (struct.error, IndexError, UnicodeDecodeError) as exc:
        raise MessageRejected('wrong_length', f'malformed PointStamped CDR ({exc})') from None
    return SimpleNamespace(header=header, point=SimpleNamespace(x=x, y=y, z=z))


def _header(raw: bytes, o: str) -> tuple[SimpleNamespace, int]:
    """The ``std_msgs/Header`` at the start of ``raw`` (byte order ``o``) as a light message,
    and the offset after its ``frame_id``."""
    sec, nanosec, n = struct.unpack_from(o + 'iII', raw, 4)
    frame_id = bytes(raw[16:15 + n]).decode()
    return SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec), frame_id=frame_id), 16 + n


def read_image(raw: bytes) -> SimpleNamespace:
    """The fields of a serialized ``sensor_msgs/Image``, as a light message.

    The result has ``header.stamp.sec/nanosec``, ``header.frame_id``, ``height``, ``width``,
    ``encoding``, ``is_bigendian``, ``step`` and ``data``, a memoryview of ``raw`` (no copy),
    what :func:`~pprobot_interfaces.image.image_to_array` and ``check_stamp`` read.  XCDR1 in
    either byte order is read directly, any other encapsulation through ``deserialize_message``.

    Raises
    ------
    MessageRejected
        ``'wrong_length'`` for bytes that are no Image (a count past the end included).
    """
    little = _order(raw)
    if little is None:
        from sensor_msgs.msg import Image
        return _deserialized(raw, Image)
    try:
        o = '<' if little else '>'
        header, at = _header(raw, o)
        at = _align(at, 4)
        height, width, m = struct.unpack_from(o + '3I', raw, at)
        encoding = bytes(raw[at + 12:at + 11 + m]).decode()
        at += 12 + m
        is_bigendian = raw[at]
        at = _align(at + 1, 4)
        step, count = struct.unpack_from(o + '2I', raw, at)
        at += 8
        if at + count > len(raw):
            raise ValueError(f'{count} data bytes announced, {len(raw) - at} present')
    except (struct.error, IndexError, UnicodeDecodeError, ValueError) as exc:
        raise MessageRejected('wrong_length', f'malformed Image CDR ({exc})') from None
    return SimpleNamespace(header=header, height=height, width=width, encoding=encoding,
                           is_bigendian=is_bigendian, step=step,
                           data=memoryview(raw)[at:at + count])


class RawTemplate:
    """A message serialized once, whose stamp and float64 fields are then patched in place.

    ``publish(bytes)`` skips rclpy's serialization of the message.  The layout is rclpy's own:
    the template is ``serialize_message`` of ``msg`` with sentinel values, located byte for byte,
    so it is exactly what rclpy would send (its trailing padding included).

    Parameters
    ----------
    msg : message with a ``header``
        Filled with the fixed fields (names, frame id); its stamp and values are overwritten.
    fields : callable(msg, values)
        Writes a tuple of ``n`` floats into ``msg`` (the fields patched at every fill).
    n : int
        Number of float64 values, contiguous in the serialized message.
    """

    def __init__(self, msg, fields: Callable[[Any, tuple], None], n: int):
        from rclpy.serialization import serialize_message
        sentinels = tuple(-1.2345678901234567e-300 * (i + 1) for i in range(n))
        fields(msg, sentinels)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0x5A5A1234, 0x3C3C5678
        raw = serialize_message(msg)
        order = '<' if raw[1] == 1 else '>'
        stamp = struct.pack(order + 'iI', 0x5A5A1234, 0x3C3C5678)
        values = struct.pack(order + f'{n}d', *sentinels)
        if raw.count(stamp) != 1 or raw.count(values) != 1:
            raise ValueError(f'cannot locate the stamp and {n} values in {type(msg).__name__}')
        self._buf = bytearray(raw)
        self._stamp_at, self._values_at = raw.index(stamp), raw.index(values)
        self._stamp = struct.Struct(order + 'iI')
        self._values = struct.Struct(order + f'{n}d')

    def fill(self, stamp_ns: int, values: Sequence[float]) -> bytes:
        """The serialized message with ``header.stamp`` = ``stamp_ns`` [ns] and ``values``."""
        sec, nanosec = divmod(stamp_ns, _NS)
        self._stamp.pack_into(self._buf, self._stamp_at, sec, nanosec)
        self._values.pack_into(self._buf, self._values_at, *values)
        return bytes(self._buf)


def joint_state_template(names: Sequence[str], field: str = 'position') -> RawTemplate:
    """A :class:`RawTemplate` of a JointState of ``names`` carrying only ``field``
    (``fill(stamp_ns, values)``): the encoders' ``position``, the torques' ``effort``."""
    if field not in _FIELDS:
        raise ValueError(f'field must be one of {_FIELDS}, got {field!r}')
    n = len(names)

    def set_field(msg, values):
        setattr(msg, field, list(values))

    return RawTemplate(make_joint_state(0, names, **{field: (0.0,) * n}), set_field, n)


def point_template(frame_id: str = ROBOT_FRAME) -> RawTemplate:
    """A :class:`RawTemplate` of a PointStamped in ``frame_id`` (``fill(stamp_ns, (x, y, z))``):
    the plant's ``ground_truth`` [m] in the robot frame, the tracker's ``end_effector_px`` [px]
    in the camera frame."""
    def set_point(msg, values):
        msg.point.x, msg.point.y, msg.point.z = values

    return RawTemplate(position_to_point((0.0, 0.0), 0, frame_id), set_point, 3)


class RawImage:
    """A mono8 ``sensor_msgs/Image`` serialized once: ``pixels`` is a writable view of its data
    bytes, :meth:`fill` patches the stamp and returns the bytes to publish.

    The layout is rclpy's own, located as :class:`RawTemplate` locates its fields: the image
    ``serialize_message`` writes for :func:`~pprobot_interfaces.image.make_image_buffer` with a
    sentinel stamp and sentinel pixels.

    Parameters
    ----------
    width, height : int
        Size [px].
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(self, width: int, height: int, frame_id: str):
        import numpy as np
        from rclpy.serialization import serialize_message

        from .image import make_image_buffer

        msg = make_image_buffer(width, height, frame_id)
        n = width * height
        sentinel = bytes((7 * i + 3) % 251 for i in range(n))
        msg.data = array('B', sentinel)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0x5A5A1234, 0x3C3C5678
        raw = serialize_message(msg)
        order = '<' if raw[1] == 1 else '>'
        stamp = struct.pack(order + 'iI', 0x5A5A1234, 0x3C3C5678)
        if raw.count(stamp) != 1 or raw.count(sentinel) != 1:
            raise ValueError(f'cannot locate the stamp and the pixels of a {width} x {height} Image')
        self._buf = bytearray(raw)
        self._stamp_at = raw.index(stamp)
        self._stamp = struct.Struct(order + 'iI')
        self.pixels = np.frombuffer(self._buf, dtype=np.uint8, count=n,
                                    offset=raw.index(sentinel)).reshape(height, width)
        self.pixels[...] = 0

    def fill(self, stamp_ns: int) -> bytes:
        """The serialized image with ``header.stamp`` = ``stamp_ns`` [ns] and the pixels as they
        are now."""
        self._stamp.pack_into(self._buf, self._stamp_at, *divmod(stamp_ns, _NS))
        return bytes(self._buf)
