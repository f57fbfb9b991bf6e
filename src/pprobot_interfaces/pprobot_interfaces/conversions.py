"""Validated conversions between the graph's messages and numpy arrays.

Readers (``*_to_array``, ``point_to_*``, :func:`check_stamp`) validate what comes from the wire
and raise :class:`MessageRejected` with a short, stable ``reason`` key; a node catches it, counts
it with a :class:`RejectCounter` and drops the message. Nothing else escapes from bad wire
data. Writers (``make_*``, ``fill_*``, ``*_to_point``, ``array_to_image``) build or refill
messages; a wrong argument there is a programming error and raises a plain :class:`ValueError`.

The ``fill_*`` functions refill a preallocated message for the high-rate publishers (2 kHz joint
states and torques, 200 Hz images). rclpy copies a message into its C representation inside
``publish()``, so a message can be refilled as soon as ``publish()`` returns.

A ``stamp`` argument is an ``int`` of nanoseconds, a ``builtin_interfaces/Time`` or an
``rclpy.time.Time``.
"""

import math
import time
from array import array
from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from sensor_msgs.msg import Image, JointState

from .contract import CAMERA_FRAME, IMAGE_ENCODING, IMAGE_HEIGHT, IMAGE_WIDTH, NAMESPACE, \
    ROBOT_FRAME

__all__ = [
    'MessageRejected', 'REASONS',
    'joint_state_to_array', 'make_joint_state', 'fill_joint_state',
    'image_to_array', 'array_to_image', 'make_image_buffer', 'fill_image',
    'point_to_pixel', 'pixel_to_point', 'point_to_position', 'position_to_point', 'fill_point',
    'NS_PER_S', 'DEFAULT_STAMP_TOLERANCE_S', 'stamp_to_ns', 'ns_to_stamp', 'check_stamp',
    'RejectCounter',
    'DIAGNOSTIC_LEVELS', 'diagnostic_name', 'format_value', 'make_diagnostic_status',
    'make_diagnostic_array',
]

REASONS = frozenset({
    'non_finite',      # NaN or inf in a value that is used
    'wrong_length',    # JointState field length != number of names; Image data length
    'missing_name',    # a requested joint is absent from JointState.name
    'duplicate_name',  # a joint name appears twice in JointState.name
    'wrong_size',      # Image width/height differ from the expected ones
    'wrong_encoding',  # Image encoding is not mono8
    'wrong_step',      # Image step != width
    'wrong_frame',     # header.frame_id differs from the expected frame (when checked)
    'bad_stamp',       # zero, malformed, or too far from now
})
"""Every ``MessageRejected.reason`` this module raises."""


class MessageRejected(ValueError):
    """A message from the wire failed validation.

    Parameters
    ----------
    reason : str
        Short stable key, one of :data:`REASONS` (used to count rejections by cause).
    message : str
        Human-readable detail (which field, which values).
    """

    def __init__(self, reason: str, message: str):
        super().__init__(f'{reason}: {message}')
        self.reason = reason
        self.message = message


# --- stamps -----------------------------------------------------------------------------------

NS_PER_S = 1_000_000_000
DEFAULT_STAMP_TOLERANCE_S = 1.0
"""Default largest |stamp - now| accepted by :func:`check_stamp`, s."""

_INT32_MAX = 2**31 - 1


def stamp_to_ns(stamp: Time) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (``sec * 1e9 + nanosec``), int."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(ns: int) -> Time:
    """``builtin_interfaces/Time`` of ``ns`` nanoseconds (``nanosec`` in [0, 1e9)).

    Raises
    ------
    ValueError
        If the seconds do not fit the message's int32.
    """
    sec, nanosec = divmod(int(ns), NS_PER_S)
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ValueError(f'stamp {ns} ns does not fit builtin_interfaces/Time (int32 seconds)')
    return Time(sec=sec, nanosec=nanosec)


def _write_stamp(dst: Time, stamp) -> None:
    """Write ``stamp`` (int ns, Time message or rclpy Time) into the Time message ``dst``."""
    if isinstance(stamp, int):
        sec, nanosec = divmod(stamp, NS_PER_S)
    elif hasattr(stamp, 'nanosec'):
        sec, nanosec = stamp.sec, stamp.nanosec
    elif hasattr(stamp, 'nanoseconds'):
        sec, nanosec = divmod(stamp.nanoseconds, NS_PER_S)
    elif isinstance(stamp, np.integer):
        sec, nanosec = divmod(int(stamp), NS_PER_S)
    else:
        raise ValueError(f'not a stamp: {stamp!r} (expected int ns, Time message or rclpy Time)')
    if not -_INT32_MAX - 1 <= sec <= _INT32_MAX:
        raise ValueError(f'stamp {sec} s does not fit builtin_interfaces/Time (int32 seconds)')
    dst.sec = sec
    dst.nanosec = nanosec


def check_stamp(stamp: Time, now_ns: int | None = None,
                tolerance_s: float = DEFAULT_STAMP_TOLERANCE_S) -> int:
    """Validate a received ``header.stamp`` and return it in nanoseconds.

    Parameters
    ----------
    stamp : builtin_interfaces.msg.Time
        The stamp to check.
    now_ns : int, optional
        The receiver's clock now, ns. When given, a stamp further than ``tolerance_s`` from it
        (in either direction) is rejected.
    tolerance_s : float
        Largest accepted |stamp - now|, s.

    Returns
    -------
    int
        The stamp, ns.

    Raises
    ------
    MessageRejected
        reason ``'bad_stamp'``: zero (an unset header), negative, ``nanosec`` >= 1e9, or too
        far from ``now_ns``.
    """
    if stamp.sec < 0 or not 0 <= stamp.nanosec < NS_PER_S:
        raise MessageRejected(
            'bad_stamp', f'malformed stamp sec={stamp.sec} nanosec={stamp.nanosec}')
    ns = stamp.sec * NS_PER_S + stamp.nanosec
    if ns == 0:
        raise MessageRejected('bad_stamp', 'stamp is zero (header not set)')
    if now_ns is not None and abs(ns - now_ns) > tolerance_s * NS_PER_S:
        raise MessageRejected(
            'bad_stamp', f'stamp is {(ns - now_ns) / NS_PER_S:+.3f} s from now '
                         f'(tolerance {tolerance_s:g} s)')
    return ns


# --- joint states -----------------------------------------------------------------------------

_JOINT_FIELDS = ('position', 'velocity', 'effort')


def joint_state_to_array(msg: JointState, names: Sequence[str],
                         field: str = 'position') -> np.ndarray:
    """Values of ``field`` for the joints ``names``, picked by name.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Received message; its joints may be in any order and may include other joints.
    names : sequence of str, length n
        Wanted joints, in the wanted order (e.g. ``ACTIVE_JOINTS``), unique.
    field : {'position', 'velocity', 'effort'}
        Field to read: rad, rad/s or N·m for the pprobot joints.

    Returns
    -------
    np.ndarray, shape (n,), float64
        A new array, ``out[k]`` = value of joint ``names[k]``.

    Raises
    ------
    MessageRejected
        ``'wrong_length'`` if ``len(msg.<field>) != len(msg.name)`` (an absent field is
        length 0), ``'duplicate_name'``, ``'missing_name'``, or ``'non_finite'`` if a picked
        value is NaN or inf (values of other joints are not checked).
    ValueError
        If ``field`` is not one of the three fields (a programming error).
    """
    if field not in _JOINT_FIELDS:
        raise ValueError(f'field must be one of {_JOINT_FIELDS}, not {field!r}')
    msg_names = msg.name
    values = getattr(msg, field)
    if len(values) != len(msg_names):
        raise MessageRejected(
            'wrong_length',
            f'JointState.{field} has {len(values)} values for {len(msg_names)} names')
    names = tuple(names)
    if tuple(msg_names) == names:
        picked = values
    else:
        index = {}
        for i, name in enumerate(msg_names):
            if name in index:
                raise MessageRejected('duplicate_name', f'joint {name!r} appears twice')
            index[name] = i
        missing = [name for name in names if name not in index]
        if missing:
            raise MessageRejected(
                'missing_name', f'joints {missing} not in JointState.name {list(msg_names)}')
        picked = [values[index[name]] for name in names]
    # math.isfinite on a few Python floats is several times cheaper than np.isfinite
    for value in picked:
        if not math.isfinite(value):
            bad = [name for name, v in zip(names, picked) if not math.isfinite(v)]
            raise MessageRejected('non_finite', f'JointState.{field} not finite for {bad}')
    return np.array(picked, dtype=np.float64)


def _as_float_array(values, n: int, field: str) -> array:
    """``array('d')`` copy of ``values`` (list, tuple, array or 1-D ndarray), length ``n``."""
    if isinstance(values, np.ndarray):
        if values.ndim != 1:
            raise ValueError(f'{field} must be 1-D, got shape {values.shape}')
        if values.dtype != np.float64:
            values = values.astype(np.float64)
        out = array('d', values.tobytes())
    else:
        out = array('d', values)
    if len(out) != n:
        raise ValueError(f'{field} has {len(out)} values for {n} joint names')
    return out


def make_joint_state(stamp, names: Sequence[str], position=None, velocity=None,
                     effort=None, frame_id: str = '') -> JointState:
    """Build a ``sensor_msgs/JointState``.

    Parameters
    ----------
    stamp : int or Time
        ``header.stamp`` (int ns, Time message or rclpy Time).
    names : sequence of str, length n
        Joint names (e.g. ``ACTIVE_JOINTS``).
    position, velocity, effort : sequence of float or ndarray, shape (n,), optional
        rad, rad/s, N·m. An omitted field is left empty, as sensor_msgs documents.
    frame_id : str
        ``header.frame_id``.

    Returns
    -------
    sensor_msgs.msg.JointState
        Usable as the preallocated message of :func:`fill_joint_state`.

    Raises
    ------
    ValueError
        If a field's length differs from ``len(names)``.
    """
    msg = JointState()
    msg.header.frame_id = frame_id
    _write_stamp(msg.header.stamp, stamp)
    msg.name = list(names)
    n = len(msg.name)
    if position is not None:
        msg.position = _as_float_array(position, n, 'position')
    if velocity is not None:
        msg.velocity = _as_float_array(velocity, n, 'velocity')
    if effort is not None:
        msg.effort = _as_float_array(effort, n, 'effort')
    return msg


def fill_joint_state(msg: JointState, stamp, position=None, velocity=None,
                     effort=None) -> JointState:
    """Refill a preallocated JointState in place: stamp and the given fields.

    The fast path of the 2 kHz publishers: pass Python lists or tuples of floats (an ndarray
    also works, through one ``tobytes``); no numpy arithmetic is done. Fields not given keep
    their previous content. ``msg.name`` is not touched.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        Message to refill, typically from :func:`make_joint_state`.
    stamp : int or Time
        New ``header.stamp`` (int ns is the cheapest).
    position, velocity, effort : sequence of float, shape (len(msg.name),), optional
        rad, rad/s, N·m.

    Returns
    -------
    sensor_msgs.msg.JointState
        ``msg`` itself.

    Raises
    ------
    ValueError
        If a field's length differs from ``len(msg.name)``.
    """
    _write_stamp(msg.header.stamp, stamp)
    n = len(msg.name)
    if position is not None:
        msg.position = _as_float_array(position, n, 'position')
    if velocity is not None:
        msg.velocity = _as_float_array(velocity, n, 'velocity')
    if effort is not None:
        msg.effort = _as_float_array(effort, n, 'effort')
    return msg


# --- images -----------------------------------------------------------------------------------

def image_to_array(msg: Image, width: int = IMAGE_WIDTH,
                   height: int = IMAGE_HEIGHT) -> np.ndarray:
    """Pixels of a mono8 image as a read-only (height, width) uint8 view.

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        Received image.
    width, height : int
        Expected size, px.

    Returns
    -------
    np.ndarray, shape (height, width), uint8
        Zero-copy, read-only view of ``msg.data`` (row = y, column = x); copy it to modify it.
        While the view lives, ``msg.data`` cannot be resized.

    Raises
    ------
    MessageRejected
        ``'wrong_encoding'`` (not mono8), ``'wrong_size'`` (width or height),
        ``'wrong_step'`` (step != width: no row padding is accepted), ``'wrong_length'``
        (``len(data) != step * height``, e.g. truncated).
    """
    if msg.encoding != IMAGE_ENCODING:
        raise MessageRejected(
            'wrong_encoding', f'encoding {msg.encoding!r}, expected {IMAGE_ENCODING!r}')
    if msg.width != width or msg.height != height:
        raise MessageRejected(
            'wrong_size', f'image {msg.width}x{msg.height}, expected {width}x{height}')
    if msg.step != width:
        raise MessageRejected('wrong_step', f'step {msg.step}, expected {width}')
    data = msg.data
    if len(data) != width * height:
        raise MessageRejected(
            'wrong_length', f'{len(data)} data bytes, expected {width * height}')
    if isinstance(data, (array, bytes, bytearray, memoryview)):
        pixels = np.frombuffer(data, dtype=np.uint8)
    else:
        pixels = np.asarray(data, dtype=np.uint8)
    pixels = pixels.reshape(height, width)
    pixels.flags.writeable = False
    return pixels


def _check_image_array(arr: np.ndarray) -> None:
    if not isinstance(arr, np.ndarray) or arr.ndim != 2 or arr.dtype != np.uint8:
        raise ValueError(
            'image must be a 2-D uint8 ndarray (height, width), got '
            f'{getattr(arr, "dtype", type(arr).__name__)} {getattr(arr, "shape", "")}')


def array_to_image(arr: np.ndarray, stamp, frame_id: str = CAMERA_FRAME) -> Image:
    """Build a mono8 ``sensor_msgs/Image`` from pixels.

    Parameters
    ----------
    arr : np.ndarray, shape (height, width), uint8
        Pixels, row = y, column = x.
    stamp : int or Time
        ``header.stamp`` (the exposure time for the camera).
    frame_id : str
        ``header.frame_id``.

    Returns
    -------
    sensor_msgs.msg.Image
        mono8, ``is_bigendian = 0``, ``step = width``; ``data`` is a copy of ``arr``.

    Raises
    ------
    ValueError
        If ``arr`` is not a 2-D uint8 array.
    """
    _check_image_array(arr)
    height, width = arr.shape
    msg = Image(height=height, width=width, encoding=IMAGE_ENCODING, is_bigendian=0,
                step=width, data=array('B', arr.tobytes()))
    msg.header.frame_id = frame_id
    _write_stamp(msg.header.stamp, stamp)
    return msg


def make_image_buffer(width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT,
                      frame_id: str = CAMERA_FRAME) -> Image:
    """Preallocate a black mono8 image of ``width`` x ``height`` px for :func:`fill_image`."""
    msg = Image(height=height, width=width, encoding=IMAGE_ENCODING, is_bigendian=0,
                step=width, data=array('B', bytes(width * height)))
    msg.header.frame_id = frame_id
    return msg


def fill_image(msg: Image, arr: np.ndarray, stamp) -> Image:
    """Copy pixels into a preallocated image in place (the 200 Hz camera path).

    Parameters
    ----------
    msg : sensor_msgs.msg.Image
        From :func:`make_image_buffer` (or :func:`array_to_image`).
    arr : np.ndarray, shape (msg.height, msg.width), uint8
        Pixels.
    stamp : int or Time
        New ``header.stamp``.

    Returns
    -------
    sensor_msgs.msg.Image
        ``msg`` itself.

    Raises
    ------
    ValueError
        If ``arr`` is not uint8 of the message's shape.
    """
    _check_image_array(arr)
    if arr.shape != (msg.height, msg.width):
        raise ValueError(f'image shape {arr.shape}, buffer is {(msg.height, msg.width)}')
    if len(msg.data) != msg.height * msg.width:
        msg.data = array('B', arr.tobytes())
    else:
        np.frombuffer(msg.data, dtype=np.uint8).reshape(arr.shape)[...] = arr
    _write_stamp(msg.header.stamp, stamp)
    return msg


# --- points -----------------------------------------------------------------------------------

def _point_xy(msg: PointStamped, frame_id: str | None, unit: str) -> np.ndarray:
    x, y = msg.point.x, msg.point.y
    if not (math.isfinite(x) and math.isfinite(y)):
        raise MessageRejected('non_finite', f'point ({x}, {y}) {unit} is not finite')
    if frame_id is not None and msg.header.frame_id != frame_id:
        raise MessageRejected(
            'wrong_frame', f'frame_id {msg.header.frame_id!r}, expected {frame_id!r}')
    return np.array((x, y))


def point_to_pixel(msg: PointStamped, frame_id: str | None = None) -> np.ndarray:
    """Image position of a ``PointStamped`` in pixels.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        ``end_effector_px`` or ``reference_px``; ``point.z`` is ignored.
    frame_id : str, optional
        When given (e.g. ``CAMERA_FRAME``), ``header.frame_id`` must equal it.

    Returns
    -------
    np.ndarray, shape (2,), float64
        ``Xi = (x, y)`` px, x = column, y = row.

    Raises
    ------
    MessageRejected
        ``'non_finite'``, or ``'wrong_frame'`` when ``frame_id`` is given and differs.
    """
    return _point_xy(msg, frame_id, 'px')


def point_to_position(msg: PointStamped, frame_id: str | None = None) -> np.ndarray:
    """End-effector position of a ``ground_truth`` ``PointStamped`` in metres.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        ``ground_truth``; ``point.z`` is ignored.
    frame_id : str, optional
        When given (e.g. ``ROBOT_FRAME``), ``header.frame_id`` must equal it.

    Returns
    -------
    np.ndarray, shape (2,), float64
        ``X = (x, y)`` m in the robot frame.

    Raises
    ------
    MessageRejected
        ``'non_finite'``, or ``'wrong_frame'`` when ``frame_id`` is given and differs.
    """
    return _point_xy(msg, frame_id, 'm')


def fill_point(msg: PointStamped, xy, stamp) -> PointStamped:
    """Refill a PointStamped in place: ``point = (xy[0], xy[1], 0)`` and the stamp.

    Parameters
    ----------
    msg : geometry_msgs.msg.PointStamped
        Message to refill.
    xy : sequence of 2 floats or ndarray, shape (2,)
        px or m, as the topic says.
    stamp : int or Time
        New ``header.stamp``.

    Returns
    -------
    geometry_msgs.msg.PointStamped
        ``msg`` itself.
    """
    x, y = xy
    point = msg.point
    point.x = float(x)
    point.y = float(y)
    point.z = 0.0
    _write_stamp(msg.header.stamp, stamp)
    return msg


def pixel_to_point(Xi, stamp, frame_id: str = CAMERA_FRAME) -> PointStamped:
    """``PointStamped`` of the image position ``Xi`` = (column, row), px, z = 0."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    return fill_point(msg, Xi, stamp)


def position_to_point(X, stamp, frame_id: str = ROBOT_FRAME) -> PointStamped:
    """``PointStamped`` of the end-effector position ``X`` = (x, y), m, robot frame, z = 0."""
    msg = PointStamped()
    msg.header.frame_id = frame_id
    return fill_point(msg, X, stamp)


# --- rejection counting -----------------------------------------------------------------------

class RejectCounter:
    """Counts rejected messages by reason and throttles the matching warnings.

    Not thread-safe: one counter per node loop (or guard it with the node's lock).

    Parameters
    ----------
    throttle_s : float
        Smallest interval between two warnings for the same reason, s.
    clock : callable, optional
        Returns now in seconds (default ``time.monotonic``); injectable for tests.

    Examples
    --------
    In a subscription callback (``rejects = RejectCounter(throttle_s=5.0)`` built once)::

        try:
            theta = joint_state_to_array(msg, ACTIVE_JOINTS)
        except MessageRejected as exc:
            if rejects.record(exc):
                node.get_logger().warning(f'dropped joint_states: {exc}')
            return
    """

    def __init__(self, throttle_s: float = 5.0,
                 clock: Callable[[], float] = time.monotonic):
        if not throttle_s >= 0.0:
            raise ValueError(f'throttle_s must be >= 0, got {throttle_s}')
        self.throttle_s = float(throttle_s)
        self._clock = clock
        self._counts: dict[str, int] = {}
        self._last_warn_s: dict[str, float] = {}

    def record(self, rejection: MessageRejected | str) -> bool:
        """Count one rejection; return True if a warning should be logged now.

        Parameters
        ----------
        rejection : MessageRejected or str
            The exception, or its reason key.
        """
        reason = rejection.reason if isinstance(rejection, MessageRejected) else str(rejection)
        self._counts[reason] = self._counts.get(reason, 0) + 1
        return self.should_warn(reason)

    def should_warn(self, reason: str, now_s: float | None = None) -> bool:
        """True at most once per ``throttle_s`` for each reason (the first call is True).

        Parameters
        ----------
        reason : str
            Reason key.
        now_s : float, optional
            Now, s, on the counter's clock (default: read the clock).
        """
        now = self._clock() if now_s is None else now_s
        last = self._last_warn_s.get(reason)
        if last is not None and now - last < self.throttle_s:
            return False
        self._last_warn_s[reason] = now
        return True

    def count(self, reason: str) -> int:
        """Number of rejections with ``reason`` so far."""
        return self._counts.get(reason, 0)

    @property
    def counts(self) -> dict[str, int]:
        """Copy of the counts by reason (reasons never seen are absent)."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        """Number of rejections so far, all reasons."""
        return sum(self._counts.values())

    def as_diagnostic_values(self, prefix: str = 'rejected') -> dict[str, int]:
        """``{'<prefix>_total': n, '<prefix>_<reason>': n, ...}`` for a DiagnosticStatus."""
        values = {f'{prefix}_total': self.total}
        values.update((f'{prefix}_{reason}', n) for reason, n in sorted(self._counts.items()))
        return values

    def reset(self) -> None:
        """Forget every count and every throttle time."""
        self._counts.clear()
        self._last_warn_s.clear()


# --- diagnostics ------------------------------------------------------------------------------

DIAGNOSTIC_LEVELS = {
    'OK': DiagnosticStatus.OK,
    'WARN': DiagnosticStatus.WARN,
    'ERROR': DiagnosticStatus.ERROR,
    'STALE': DiagnosticStatus.STALE,
}
"""Level names accepted by :func:`make_diagnostic_status`, to the message's byte values."""


def diagnostic_name(node: str, part: str) -> str:
    """Status name of ``part`` of ``node``: ``diagnostic_name('plant', 'loop')`` is
    ``'pprobot/plant: loop'``."""
    return f'{NAMESPACE.strip("/")}/{node}: {part}'


def format_value(value) -> str:
    """A diagnostic value as a string: bools as true/false, floats with 6 significant digits."""
    if isinstance(value, (bool, np.bool_)):
        return 'true' if value else 'false'
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return f'{float(value):.6g}'
    return str(value)


def _level_byte(level) -> bytes:
    if isinstance(level, str):
        try:
            return DIAGNOSTIC_LEVELS[level.upper()]
        except KeyError:
            raise ValueError(
                f'diagnostic level {level!r} not in {sorted(DIAGNOSTIC_LEVELS)}') from None
    if isinstance(level, (bytes, bytearray)) and len(level) == 1:
        level = level[0]
    if isinstance(level, int) and 0 <= level <= 3:
        return bytes((level,))
    raise ValueError(f'diagnostic level must be OK/WARN/ERROR/STALE or 0..3, got {level!r}')


def make_diagnostic_status(name: str, level, values: Mapping[str, object] | None = None,
                           message: str = '', hardware_id: str = 'pprobot'
                           ) -> DiagnosticStatus:
    """Build a ``diagnostic_msgs/DiagnosticStatus``.

    Parameters
    ----------
    name : str
        Status name, e.g. ``diagnostic_name('plant', 'loop')`` = ``'pprobot/plant: loop'``.
    level : {'OK', 'WARN', 'ERROR', 'STALE'} or int 0..3 or bytes
        Severity.
    values : mapping of str to object, optional
        Key/values, in the mapping's order; each value goes through :func:`format_value`.
    message : str
        Summary; defaults to the level name.
    hardware_id : str
        ``hardware_id`` field.

    Returns
    -------
    diagnostic_msgs.msg.DiagnosticStatus
    """
    level_byte = _level_byte(level)
    if not message:
        message = next(k for k, v in DIAGNOSTIC_LEVELS.items() if v == level_byte)
    return DiagnosticStatus(
        level=level_byte, name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=str(k), value=format_value(v)) for k, v in (values or {}).items()])


def make_diagnostic_array(stamp, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    """``diagnostic_msgs/DiagnosticArray`` of ``statuses`` stamped ``stamp``."""
    msg = DiagnosticArray(status=list(statuses))
    _write_stamp(msg.header.stamp, stamp)
    return msg
