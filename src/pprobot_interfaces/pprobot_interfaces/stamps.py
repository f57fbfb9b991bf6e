"""``header.stamp`` values: nanoseconds <-> ``builtin_interfaces/Time``, and the check of a
received stamp.

A ``stamp`` argument of the writers is an ``int`` of nanoseconds, a ``builtin_interfaces/Time``
or an ``rclpy.time.Time``.
"""

import time

import numpy as np
from builtin_interfaces.msg import Time

from .rejects import MessageRejected

__all__ = ['NS_PER_S', 'DEFAULT_STAMP_TOLERANCE_S', 'stamp_to_ns', 'ns_to_stamp', 'check_stamp',
           'write_stamp', 'node_clock_ns']


NS_PER_S = 1_000_000_000
DEFAULT_STAMP_TOLERANCE_S = 1.0
"""Default largest |stamp - now| accepted by :func:`check_stamp`, s."""

_INT32_MAX = 2**31 - 1


def node_clock_ns(node):
    """A reader of ``node``'s ROS clock [ns]: ``time.time_ns`` unless the node runs on sim time
    (without it the ROS clock is the system clock, and ``time.time_ns()`` reads it faster than
    ``get_clock().now()``)."""
    if node.get_parameter('use_sim_time').value:
        clock = node.get_clock()
        return lambda: clock.now().nanoseconds
    return time.time_ns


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


def write_stamp(dst: Time, stamp) -> None:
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
