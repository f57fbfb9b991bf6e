"""The real-time loop layer: what a loop that keeps a 2 kHz deadline needs, in one place.

- :mod:`.scheduling`: timer slack, SCHED_FIFO, the absolute-deadline wait :func:`sleep_until`
  (every deadline wait of the project: both pacers, the recorder, the player, the benches);
- :mod:`.stats`: :class:`LoopStats`, the loops' timing statistics;
- :mod:`.pacers`: the plant's :class:`Pacer` and the controller's :class:`DeadlineClock`;
- :mod:`.polled`: :class:`PolledNode`, the skeleton of the plant and controller nodes, with
  :class:`PolledCallbackGroup` and :class:`Waiter`.

The robot's math and the timing model stay in :mod:`pprobot_model`, which makes no OS call.
"""
from .pacers import DeadlineClock, Pacer
from .polled import PolledCallbackGroup, PolledNode, Waiter
from .scheduling import (apply_cpu_affinity, apply_realtime_priority, middleware_thread_ids,
                         set_realtime_priority, set_timer_slack_ns, sleep_until, thread_ids)
from .stats import LoopStats, percentile

__all__ = ['DeadlineClock', 'Pacer', 'PolledCallbackGroup', 'PolledNode', 'Waiter',
           'apply_cpu_affinity', 'apply_realtime_priority', 'middleware_thread_ids', 'set_realtime_priority',
           'set_timer_slack_ns', 'sleep_until', 'thread_ids', 'LoopStats', 'percentile']
