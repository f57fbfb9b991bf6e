"""Loop statistics for the real-time nodes and the benchmarks (ROS-free).

:class:`LoopStats` keeps the last ``capacity`` samples of a duration (a loop period, a compute
time, a latency) in a ring buffer and reports count, mean, percentiles and maximum, so every node
reports its timing the same way in ``/diagnostics``.

The OS side of the nodes' loops lives here too, shared by the plant and the controller:
:func:`sleep_until` (the absolute-deadline wait of both pacers), :func:`set_timer_slack_ns` and
:func:`set_realtime_priority`.
"""
from __future__ import annotations

import array
import ctypes
import math
import os
import time
from typing import Callable

import numpy as np

__all__ = ['LoopStats', 'percentile', 'set_realtime_priority', 'set_timer_slack_ns',
           'sleep_until']

_PR_SET_TIMERSLACK = 29


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's Linux timer slack [ns] (``prctl(PR_SET_TIMERSLACK)``).

    The default slack of 50 µs lets the kernel wake a sleeping thread up to 50 µs after its
    deadline; a 2 kHz loop wants ~1 µs or less (on the project's machine 1 ns halves the median
    oversleep of a 0.5 ms deadline and cuts its p99 from ~400 µs to ~90 µs).  Returns False
    where the call is unavailable (non-Linux) or refused; the loop then still works, with the
    default slack.
    """
    if slack_ns < 1:
        raise ValueError(f'slack_ns must be >= 1, got {slack_ns}')
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(slack_ns)), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def set_realtime_priority(priority: int) -> str | None:
    """SCHED_FIFO at ``priority`` for the calling thread (0: back to normal scheduling).

    Returns None on success, else why not (e.g. no CAP_SYS_NICE).  Only the calling thread
    changes, and the threads it starts later inherit it: call it from the loop thread once the
    others (the parameter services) exist, so they keep normal scheduling.
    """
    try:
        if priority > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as exc:
        return str(exc)
    return None


def sleep_until(deadline_ns: int, busy_wait_ns: int = 0,
                clock: Callable[[], int] = time.monotonic_ns,
                sleep: Callable[[float], None] = time.sleep) -> int:
    """Wait for ``deadline_ns`` on ``clock`` [ns]; returns the clock's reading at wake-up.

    Sleeps until ``busy_wait_ns`` before the deadline, then spins on the clock, so the result
    is >= ``deadline_ns``.  A deadline already passed returns at once (one clock reading): what
    to do about the lateness is the caller's policy.
    """
    now = clock()
    remaining = deadline_ns - now
    if remaining > 0:
        sleep_ns = remaining - busy_wait_ns
        if sleep_ns > 0:
            sleep(sleep_ns * 1e-9)
            now = clock()
        while now < deadline_ns:
            now = clock()
    return now


def percentile(sorted_values, q: float) -> float:
    """Linear-interpolated ``q``-th percentile (0..100) of an already sorted sequence."""
    n = len(sorted_values)
    if n == 0:
        return math.nan
    pos = (n - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, n - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)


class LoopStats:
    """Ring buffer of duration samples [s] with percentile summaries.

    ``add`` costs a few hundred nanoseconds (an array store), cheap enough for a 2 kHz loop;
    ``summary`` sorts a copy and is meant for the 1 Hz diagnostics.
    """

    def __init__(self, capacity: int = 4000):
        if capacity < 1:
            raise ValueError('capacity must be >= 1')
        self.capacity = capacity
        self._buf = array.array('d', bytes(8 * capacity))
        self._next = 0
        self._filled = 0
        self.total_count = 0
        self.max_s = 0.0

    def reset(self) -> None:
        self._next = self._filled = self.total_count = 0
        self.max_s = 0.0

    def add(self, value_s: float) -> None:
        self._buf[self._next] = value_s
        self._next = (self._next + 1) % self.capacity
        if self._filled < self.capacity:
            self._filled += 1
        self.total_count += 1
        if value_s > self.max_s:
            self.max_s = value_s

    def values(self) -> list[float]:
        """The retained samples, oldest first."""
        if self._filled < self.capacity:
            return list(self._buf[:self._filled])
        return list(self._buf[self._next:]) + list(self._buf[:self._next])

    def summary(self, percentiles=(50.0, 99.0)) -> dict[str, float]:
        """``{'count', 'mean_s', 'p50_s', 'p99_s', ..., 'max_s'}`` over the retained window.

        Percentiles interpolate linearly (:func:`percentile`); ~70 us for 4000 samples.
        """
        n = self._filled
        out = {'count': float(n)}
        if n == 0:
            out.update({'mean_s': math.nan, 'max_s': math.nan})
            out.update({f'p{q:g}_s'.replace('.', '_'): math.nan for q in percentiles})
            return out
        vals = np.sort(np.frombuffer(self._buf, dtype=np.float64, count=n))
        out['mean_s'] = float(vals.mean())
        out['max_s'] = float(vals[-1])
        for q in percentiles:
            out[f'p{q:g}_s'.replace('.', '_')] = float(percentile(vals, q))
        return out
