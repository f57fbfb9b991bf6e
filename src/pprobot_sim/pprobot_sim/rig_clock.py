"""The plant's schedule and stepping logic (:mod:`pprobot_model.rig_clock`) and its wall-clock pacer.

:class:`~pprobot_model.rig_clock.RigClock` and the rest of the plant side of the closed loop live
in the ROS-free core, where the offline experiment drives them too; this module adds
:class:`Pacer`, the absolute-deadline pacing of the real-time plant node, and re-exports the
core's names for the node and its tests.
"""
from __future__ import annotations

import time
from typing import Callable

from pprobot_model.rig_clock import *  # noqa: F401,F403  (the node's vocabulary, re-exported)
from pprobot_model.rig_clock import PLANT_DEFAULTS, __all__ as _core_all
from pprobot_model.timing import sleep_until

__all__ = list(_core_all) + ['Pacer']


class Pacer:
    """Absolute-deadline pacing of the master clock, with an explicit catch-up policy.

    Tick ``j`` is due at ``start + j T`` on a monotonic clock.  :meth:`wait` sleeps to the next
    deadline (the last ``busy_wait_s`` spinning), or returns at once when it has passed:

    - lateness under ``max_catchup_s``: the tick runs now and the following ones back to back
      until the loop is on time again (each missed tick is run and published: an overrun only
      delays messages, never the simulated time);
    - lateness beyond it (a stall): :meth:`wait` returns the number of whole ticks missed; the
      caller steps them without publishing (:meth:`RigClock.skip_tick`) and the run resumes
      on time.  Either way simulated time stays ``j T`` since start.

    Parameters
    ----------
    period_ns : int
        Master clock period [ns].
    max_catchup_s, busy_wait_s : float
        See :data:`PLANT_PARAMS`.
    clock : callable() -> int, optional
        Monotonic clock [ns] (default ``time.monotonic_ns``); injectable for tests.
    sleep : callable(float), optional
        Sleeps for seconds (default ``time.sleep``).

    Attributes
    ----------
    overruns : int
        Ticks that started one period or more after their deadline (run back to back).
    stalls : int
        Times the lateness exceeded ``max_catchup_s``; ``skipped`` ticks in total.
    lateness_ns : int
        Start of the last tick minus its deadline [ns].
    """

    def __init__(self, period_ns: int, max_catchup_s: float = PLANT_DEFAULTS['max_catchup_s'],
                 busy_wait_s: float = PLANT_DEFAULTS['busy_wait_s'],
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        if period_ns <= 0:
            raise ValueError(f'period_ns must be > 0, got {period_ns}')
        self.period_ns = int(period_ns)
        self._clock = clock
        self._sleep = sleep
        self.set_policy(max_catchup_s, busy_wait_s)
        self.start_ns = 0
        self.deadline_ns = 0
        self.overruns = 0
        self.stalls = 0
        self.skipped = 0
        self.lateness_ns = 0

    def set_policy(self, max_catchup_s: float, busy_wait_s: float) -> None:
        """Change the catch-up limit and the busy-wait tail [s] (between ticks)."""
        self.max_catchup_ns = int(round(max_catchup_s * 1e9))
        self.busy_wait_ns = int(round(busy_wait_s * 1e9))

    def start(self, now_ns: int | None = None) -> int:
        """Tick 0 is due now (or at ``now_ns``); returns its deadline [ns]."""
        self.start_ns = self._clock() if now_ns is None else int(now_ns)
        self.deadline_ns = self.start_ns
        return self.start_ns

    def wait(self) -> int:
        """Wait for the deadline of the next tick; return the number of ticks to skip first.

        Returns 0 normally.  After a stall it returns ``n`` > 0: the caller runs ``n`` ticks
        silently and calls :meth:`skip` with ``n``, then runs the due tick.
        """
        deadline = self.deadline_ns
        late = sleep_until(deadline, self.busy_wait_ns, self._clock, self._sleep) - deadline
        self.lateness_ns = late
        if late >= self.period_ns:
            if late > self.max_catchup_ns:
                self.stalls += 1
                return late // self.period_ns
            self.overruns += 1
        return 0

    def skip(self, n: int) -> None:
        """``n`` ticks were run silently: move the deadline on by ``n`` periods."""
        self.skipped += n
        self.deadline_ns += n * self.period_ns

    def done(self) -> None:
        """The current tick is finished: the next one is due one period after it."""
        self.deadline_ns += self.period_ns
