"""The ROS side of the real-time loops the plant and the controller share (DESIGN.md §7).

Both nodes run their hot path without an executor: the main thread paces the loop, polls its
subscriptions with ``take_message`` and publishes pre-serialized messages, while a
single-threaded executor in a daemon thread serves only the parameter services.  This module
holds the pieces of that plumbing that are the same for both:

- :class:`PolledCallbackGroup`: the callback group of the polled subscriptions, which an
  executor never runs;
- :class:`RawTemplate`: a message serialized once and refilled in place (stamp and floats);
- :func:`apply_realtime_priority`: SCHED_FIFO for the loop thread, a refusal logged as a warning;
- :class:`Waiter`: block until one of the polled subscriptions holds a sample (the lockstep
  loops wait on it instead of sleeping to a deadline);
- :func:`header_stamp_ns`: the ``header.stamp`` of a serialized stamped message;
- :func:`run_polled_node`: the shape of both nodes' ``main()``.

The OS helpers without ROS (timer slack, scheduling, the deadline wait) are in
:mod:`pprobot_model.timing`.
"""
from __future__ import annotations

import signal
import struct
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rclpy.callback_groups import CallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions

from pprobot_model.params import ParameterError
from pprobot_model.timing import set_realtime_priority

__all__ = ['PolledCallbackGroup', 'RawTemplate', 'Waiter', 'header_stamp_ns',
           'apply_realtime_priority', 'run_polled_node']


class PolledCallbackGroup(CallbackGroup):
    """Callback group of the entities a node's own loop polls: an executor never runs them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class RawTemplate:
    """A message serialized once, whose stamp and float64 fields are then patched in place.

    ``publish(bytes)`` skips rclpy's serialization of the message (``publish_raw``): on the
    project's machine a paced 2 kHz JointState publish to a subscriber in another process costs
    ~24 µs raw against ~45 µs as a message.  The layout is rclpy's own: the template is
    ``serialize_message`` of ``msg`` with sentinel values, located byte for byte, so it is exactly
    what rclpy would send (including its padding).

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
        sentinels = tuple(-1.2345678901234567e-300 * (i + 1) for i in range(n))
        fields(msg, sentinels)
        msg.header.stamp.sec, msg.header.stamp.nanosec = 0x5A5A1234, 0x3C3C5678
        raw = serialize_message(msg)
        order = '<' if raw[1] == 1 else '>'     # CDR encapsulation: 0x0001 little endian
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
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        self._stamp.pack_into(self._buf, self._stamp_at, sec, nanosec)
        self._values.pack_into(self._buf, self._values_at, *values)
        return bytes(self._buf)


_STAMP_LE = struct.Struct('<iI')
_STAMP_BE = struct.Struct('>iI')


def header_stamp_ns(raw: bytes) -> int | None:
    """``header.stamp`` [ns] of a serialized message whose first field is a ``std_msgs/Header``
    (JointState, PointStamped, Image ...): the 8 bytes after the CDR encapsulation, in either
    byte order; None for bytes too short or a stamp out of range."""
    if len(raw) < 12:
        return None
    sec, nanosec = (_STAMP_LE if raw[1] == 1 else _STAMP_BE).unpack_from(raw, 4)
    if sec < 0 or nanosec >= 1_000_000_000:
        return None
    return sec * 1_000_000_000 + nanosec


class Waiter:
    """Blocks until one of ``subscriptions`` holds a sample (an rcl wait set), or a timeout.

    The lockstep loops wait on it for the sample that lets them go on; :meth:`wake` (from a
    signal handler) ends a wait early.

    Parameters
    ----------
    node : rclpy.node.Node
    subscriptions : sequence of rclpy Subscription
    """

    def __init__(self, node, subscriptions: Sequence[Any]):
        from rclpy.guard_condition import GuardCondition
        self._subs = list(subscriptions)
        self._guard = GuardCondition(None, None, node.context)
        self._ws = _rclpy.WaitSet(len(self._subs), 1, 0, 0, 0, 0, node.context.handle)

    def wait(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` [s]; True when a subscription has a sample."""
        ws = self._ws
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.add_guard_condition(self._guard.handle)
        ws.wait(max(0, int(timeout_s * 1e9)))
        return bool(ws.get_ready_entities('subscription'))

    def wake(self) -> None:
        """End the current (or the next) wait now."""
        self._guard.trigger()


def apply_realtime_priority(logger, priority: int) -> str | None:
    """:func:`~pprobot_model.timing.set_realtime_priority`, a refusal logged as a warning.

    ``logger`` is a node's ``get_logger()``.  Returns None on success, else the reason of the
    refusal (the loop then keeps its scheduling).
    """
    error = set_realtime_priority(priority)
    if error is not None:
        logger.warning(f'realtime_priority {priority} refused ({error}): '
                       'the loop keeps its scheduling')
    return error


def _spin_services(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def run_polled_node(node_name: str, build_node: Callable[[], Any], args=None,
                    before_run: Callable[[Any], None] | None = None) -> int:
    """The ``main()`` of a node whose loop runs in the main thread; returns the exit code.

    ``rclpy.init`` without rclpy's signal handlers; ``build_node()`` (a ParameterError prints
    ``<node_name>: <message>`` on stderr and returns 2, as does an init error such as a
    parameter file that does not parse, ``<node_name>: cannot start: <message>``); SIGINT and
    SIGTERM call ``node.stop()``, so the loop stops at a tick boundary (rclpy's own handlers
    would shut the context down in mid-tick); a single-threaded executor in the daemon thread
    ``<node_name>-parameters`` serves the node's parameter services; ``before_run(node)``, if
    given, runs with those services up; then ``node.run()``, unless a signal came first.
    Finally the executor is shut down, its thread joined, the node destroyed and rclpy shut
    down.  Returns the node's ``exit_code`` attribute (0 when it has none) after a normal
    shutdown or the end of its run.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        print(f'{node_name}: cannot start: {exc}', file=sys.stderr)
        return 2
    node = executor = spinner = None
    signalled = threading.Event()

    def on_signal(*_):
        signalled.set()
        node.stop()

    try:
        try:
            node = build_node()
        except ParameterError as exc:
            print(f'{node_name}: {exc}', file=sys.stderr)
            return 2
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, on_signal)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spinner = threading.Thread(target=_spin_services, args=(executor,),
                                   name=f'{node_name}-parameters', daemon=True)
        spinner.start()
        if before_run is not None:
            before_run(node)
        if not signalled.is_set():
            node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(timeout=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return int(getattr(node, 'exit_code', 0) or 0)
