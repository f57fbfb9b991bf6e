"""The ``main()`` of every node of the graph, in two shapes.

- :func:`run_polled_node`: the plant and the controller, whose loop runs in the main thread
  (:class:`~pprobot_interfaces.realtime.polled.PolledNode`), with the parameter services served
  by an executor in a daemon thread;
- :func:`run_spinning_node`: the tracker, the reference and the markers, whose work is callbacks
  run by an executor in the main thread.

Both first check the node's parameter files against the graph-wide registry
(:func:`~pprobot_interfaces.parameters.check_node_arguments`: a name no node of the graph
declares exits 2 with the file, the section and the nearest names), then start rclpy without its
signal handlers: SIGINT and SIGTERM ask the node to stop at a tick
or callback boundary (rclpy's own handlers would shut the context down in the middle of one, and
a callback would then fail on an invalid context).  A bad parameter (``ParameterError``, or
rclpy's refusal of a parameter value) prints ``<node>: <message>`` on stderr and returns 2, as
does an init error such as a parameter file that does not parse (``<node>: cannot start: ...``).

At the stop, a lockstep node (``node.lockstep`` true) first waits, at most
:data:`LOCKSTEP_FLUSH_TIMEOUT_S` in all, until every matched subscriber has acknowledged every
sample of its reliable publishers (:func:`flush_publishers`): in lockstep every stream is
reliable and a bag must hold every tick, but a recorder starved of CPU may still be behind
when the run is stopped.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from typing import Any, Callable

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.duration import Duration
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from pprobot_model.params import ParameterError

from .parameters import check_node_arguments

__all__ = ['run_polled_node', 'run_spinning_node', 'flush_publishers', 'LOCKSTEP_FLUSH_TIMEOUT_S']

LOCKSTEP_FLUSH_TIMEOUT_S = 2.0
"""Longest wait of a lockstep node at its stop for its subscribers' acknowledgements [s]."""

_BAD_PARAMETER = (ParameterError, InvalidParameterTypeException, InvalidParameterValueException)


def _init(node_name: str, args) -> bool:
    if check_node_arguments(node_name, args):
        return False
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except _rclpy.RCLError as exc:
        print(f'{node_name}: cannot start: {exc}', file=sys.stderr)
        return False
    return True


def flush_publishers(node, timeout_s: float) -> bool:
    """Wait until every matched subscriber of every reliable publisher of ``node`` acknowledged
    every sample, at most ``timeout_s`` [s] in all; False when the time ran out first."""
    deadline = time.monotonic() + timeout_s
    for pub in list(node.publishers):
        if (pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE
                or not pub.get_subscription_count()):
            continue
        left = deadline - time.monotonic()
        if left <= 0.0 or not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            return False
    return True


def _finish(node) -> None:
    if node is not None and getattr(node, 'lockstep', False) and rclpy.ok():
        if not flush_publishers(node, LOCKSTEP_FLUSH_TIMEOUT_S):
            node.get_logger().warning(
                f'lockstep stop: a subscriber did not acknowledge every sample within '
                f'{LOCKSTEP_FLUSH_TIMEOUT_S:g} s (a recorder may miss the end of the run)')


def _build(node_name: str, node_class: type):
    """``node_class()``, or None after printing why a parameter refused it.  A node refused
    half-way (its DDS entities made, a parameter then found bad) is destroyed here, before
    rclpy shuts down, as a running node is at its stop, not left to the interpreter's exit."""
    node = node_class.__new__(node_class)
    try:
        node.__init__()
        return node
    except _BAD_PARAMETER as exc:
        print(f'{node_name}: {exc}', file=sys.stderr)
        # set last by rclpy's Node.__init__: absent when the refusal came before or inside it
        if getattr(node, '_type_description_service', None) is not None:
            node.destroy_node()
        return None


def _spin_services(executor: SingleThreadedExecutor) -> None:
    try:
        executor.spin()
    except ExternalShutdownException:
        pass


def run_polled_node(node_name: str, node_class: type, args=None,
                    before_run: Callable[[Any], None] | None = None) -> int:
    """The ``main()`` of a node whose loop runs in the main thread; returns the exit code.

    ``node_class()``; SIGINT and SIGTERM call ``node.stop()``; a single-threaded executor in the
    daemon thread ``<node_name>-parameters`` serves the node's parameter services;
    ``before_run(node)``, if given, runs with those services up; then ``node.run()``, unless a
    signal came first.  Finally the executor is shut down, its thread joined, the node destroyed
    and rclpy shut down.  Returns the node's ``exit_code`` (0 after a normal shutdown), 2 on a
    bad parameter.
    """
    if not _init(node_name, args):
        return 2
    node = executor = spinner = None
    signalled = threading.Event()

    def on_signal(*_):
        signalled.set()
        node.stop()

    try:
        node = _build(node_name, node_class)
        if node is None:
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
        _finish(node)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if spinner is not None:
            spinner.join(timeout=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return int(getattr(node, 'exit_code', 0) or 0)


def run_spinning_node(node_name: str, node_class: type, args=None,
                      make_executor: Callable[[Any], Any] | None = None,
                      spin_timeout_s: float = 0.1) -> int:
    """The ``main()`` of a node whose work is callbacks; returns the exit code.

    ``node_class()``, then ``make_executor(node)`` (default a SingleThreadedExecutor) spins it
    with ``spin_once(spin_timeout_s)`` until SIGINT, SIGTERM or the context's shutdown (not
    ``spin()``: with the rclpy 7.1.6 wheels ``EventsExecutor.spin()`` busy-loops without running
    any callback, while ``spin_once`` works).  Returns the node's ``exit_code`` (0 after a
    normal shutdown), 2 on a bad parameter.
    """
    if not _init(node_name, args):
        return 2
    node = executor = None
    stop = threading.Event()
    try:
        node = _build(node_name, node_class)
        if node is None:
            return 2
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
        executor = make_executor(node) if make_executor is not None else SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=spin_timeout_s)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _finish(node)
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return int(getattr(node, 'exit_code', 0) or 0)
