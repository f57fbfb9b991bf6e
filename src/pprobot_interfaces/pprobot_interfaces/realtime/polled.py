"""The skeleton of a node whose loop runs in the main thread: the plant's and the controller's.

Both nodes run their hot path without an executor: the main thread paces the loop (or, in
lockstep, waits on its subscriptions), polls its subscriptions with ``take_message`` and
publishes pre-serialized messages (:mod:`pprobot_interfaces.cdr`), while a single-threaded
executor in a daemon thread serves only the parameter services
(:func:`pprobot_interfaces.node_main.run_polled_node`).  :class:`PolledNode` holds what is the
same in both loops, so each node says only what one tick does:

- :meth:`~PolledNode.prepare_loop`: the garbage collector's start-up heap frozen, the timer slack
  and the SCHED_FIFO priority of the loop thread (real time only: a lockstep loop has no
  deadline to keep, and a SCHED_FIFO loop that never sleeps long would starve its peers);
- :meth:`~PolledNode.offer_config` / :meth:`~PolledNode.take_config`: a runtime parameter change
  validated in the parameter thread is handed over as one new frozen configuration, which the
  loop swaps in between two ticks (:meth:`~PolledNode.configure`);
- :meth:`~PolledNode.schedule_diagnostics` / :meth:`~PolledNode.step_diagnostics`: the
  diagnostics message built in chunks, one per tick after the tick's work, so no other Python
  thread competes for the GIL during a tick;
- :meth:`~PolledNode.stop` and :attr:`~PolledNode.running`: a stop asked from a signal handler,
  seen at a tick boundary; :class:`Waiter`: block until a subscription holds a sample.
"""
from __future__ import annotations

import gc
import threading
import time
from typing import Any, Iterator, Sequence

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node

from ..contract import NAMESPACE
from .scheduling import apply_cpu_affinity, apply_realtime_priority, set_timer_slack_ns

CONTEXT_POLL_NS = 10_000_000
"""How often :attr:`PolledNode.running` asks the rclpy context whether it is still up [ns]."""

__all__ = ['PolledCallbackGroup', 'Waiter', 'PolledNode']


class PolledCallbackGroup(CallbackGroup):
    """Callback group of the entities a node's own loop polls: an executor never runs them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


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


class PolledNode(Node):
    """Base class of a node whose loop runs in the main thread (module docstring).

    Parameters
    ----------
    node_name : str
        Created in the ``/pprobot`` namespace.
    **kwargs
        Passed to :class:`rclpy.node.Node` (``context``, ``parameter_overrides`` ...).

    Attributes
    ----------
    lockstep : bool
        Set by the subclass from its parameters: no real-time scheduling then.
    exit_code : int
        What the node's process exits with (:func:`~pprobot_interfaces.node_main.run_polled_node`).
    config : object
        The configuration the loop uses now (set by the subclass, then by :meth:`take_config`).
    """

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, namespace=NAMESPACE, **kwargs)
        self.lockstep = False
        self.exit_code = 0
        self.config: Any = None
        self._config_next: Any = None
        self._stop = threading.Event()
        self._context_due_ns = 0
        self._context_ok = True
        self.waiter: Waiter | None = None
        self._diag_job: Iterator | None = None

    # --- the loop's set-up and end --------------------------------------------------------------
    def prepare_loop(self, timer_slack_ns: int, priority: int,
                     middleware_priority: int = 0, cpu: int = -1) -> None:
        """Call in the loop thread before the first tick: freeze the start-up heap (no long
        collection later), and in real time set the timer slack [ns], the priorities
        (:meth:`apply_realtime`) and the CPU (:meth:`apply_cpu`, unless ``cpu`` is -1)."""
        if not self.lockstep:
            set_timer_slack_ns(timer_slack_ns)
            if priority > 0:
                self.apply_realtime(priority, middleware_priority)
            if cpu >= 0:
                self.apply_cpu(cpu)
        gc.collect()
        gc.freeze()

    def apply_realtime(self, priority: int, middleware_priority: int = 0) -> None:
        """SCHED_FIFO at ``priority`` for the calling thread (0: normal) and at
        ``middleware_priority`` for the process's Fast DDS threads (0: normal,
        :func:`~.scheduling.apply_realtime_priority`); nothing in lockstep."""
        if not self.lockstep:
            apply_realtime_priority(self.get_logger(), priority, middleware_priority)

    def apply_cpu(self, cpu: int) -> None:
        """Every thread of the process on CPU ``cpu`` (-1: on every CPU it started with,
        :func:`~.scheduling.apply_cpu_affinity`); nothing in lockstep."""
        if not self.lockstep:
            apply_cpu_affinity(self.get_logger(), cpu)

    def make_waiter(self, subscriptions: Sequence[Any]) -> Waiter:
        """The :class:`Waiter` of ``subscriptions``, woken by :meth:`stop`."""
        self.waiter = Waiter(self, subscriptions)
        return self.waiter

    def stop(self) -> None:
        """Ask the loop to return after the current tick (thread-safe, signal-safe)."""
        self._stop.set()
        if self.waiter is not None:
            self.waiter.wake()

    @property
    def running(self) -> bool:
        """Neither :meth:`stop` asked nor the context shut down.

        A stop is seen at once; the context (behind rclpy's lock, a few µs a call: 4 % of the
        plant's loop thread when asked every tick) at most :data:`CONTEXT_POLL_NS` late."""
        if self._stop.is_set():
            return False
        now = time.monotonic_ns()
        if now >= self._context_due_ns:
            self._context_due_ns = now + CONTEXT_POLL_NS
            self._context_ok = self.context.ok()
        return self._context_ok

    # --- configuration handed over between ticks ------------------------------------------------
    def offer_config(self, config: Any) -> None:
        """From the parameter thread: ``config`` is used from the loop's next tick on."""
        self._config_next = config

    def take_config(self) -> None:
        """In the loop, between two ticks: swap in the configuration offered last, if new."""
        new = self._config_next
        if new is not None and new is not self.config:
            old, self.config = self.config, new
            self.configure(old, new)

    def configure(self, old: Any, new: Any) -> None:
        """Apply ``new`` (the loop thread, between ticks); the subclass's part of :meth:`take_config`."""
        raise NotImplementedError

    # --- diagnostics in chunks ------------------------------------------------------------------
    def diagnostics_job(self, stamp_ns: int) -> Iterator[None]:
        """Generator building and publishing one /diagnostics message, one step per tick."""
        raise NotImplementedError

    def schedule_diagnostics(self, stamp_ns: int) -> bool:
        """Start a diagnostics job unless one runs; False when one was still running."""
        if self._diag_job is not None:
            return False
        self._diag_job = self.diagnostics_job(stamp_ns)
        return True

    def step_diagnostics(self) -> None:
        """Run the next chunk of the current diagnostics job, if any."""
        job = self._diag_job
        if job is not None:
            try:
                next(job)
            except StopIteration:
                self._diag_job = None

    def publish_diagnostics_now(self, stamp_ns: int) -> None:
        """Build and publish one diagnostics message at once (lockstep, end of a run)."""
        for _ in self.diagnostics_job(stamp_ns):
            pass
