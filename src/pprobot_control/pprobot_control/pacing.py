"""Absolute-deadline pacing of the controller's master clock, without ROS.

Tick ``j`` of a loop of period ``T`` is due at ``start + j T`` on a monotonic clock, so the
loop never drifts: a late tick does not push the later ones back.  A controller that wakes up
one period or more late does not run the missed ticks back to back (each would compute a torque
from the same inputs and publish a burst the plant would mostly overwrite): it skips them and
runs the tick that is due now, reporting how many periods the tick covers so the integral
advances by the time that really elapsed.

This differs on purpose from the plant's ``pprobot_sim.rig_clock.Pacer``, which must run every
missed tick because simulated time has to advance tick by tick; the two share the deadline
wait only (:func:`pprobot_model.timing.sleep_until`).  ``set_timer_slack_ns`` is re-exported
from :mod:`pprobot_model.timing`.
"""
from __future__ import annotations

import time
from typing import Callable

from pprobot_model.timing import set_timer_slack_ns, sleep_until

__all__ = ['DeadlineClock', 'set_timer_slack_ns']


class DeadlineClock:
    """A periodic schedule on absolute deadlines that skips the ticks it missed.

    Parameters
    ----------
    period_ns : int
        Period ``T`` [ns], > 0.
    busy_wait_ns : int
        The last part of each wait spent spinning on the clock instead of sleeping [ns]
        (0: sleep all the way; spinning trades CPU for a smaller wake-up latency).
    clock : callable() -> int, optional
        Monotonic clock [ns] (default ``time.monotonic_ns``); injectable for tests.
    sleep : callable(float), optional
        Sleeps for a duration [s] (default ``time.sleep``).

    Attributes
    ----------
    tick : int
        Index ``j`` of the current tick (``-1`` before the first :meth:`wait`).
    deadline_ns : int
        Due time of the current tick [ns].
    lateness_ns : int
        Wake-up time of the current tick minus its deadline [ns], >= 0.
    skipped : int
        Ticks skipped in total because the loop woke up a period or more late.
    late_ticks : int
        Ticks that skipped at least one predecessor.
    """

    def __init__(self, period_ns: int, busy_wait_ns: int = 0,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep):
        if not int(period_ns) > 0:
            raise ValueError(f'period_ns must be > 0, got {period_ns}')
        if not 0 <= int(busy_wait_ns) < int(period_ns):
            raise ValueError(f'busy_wait_ns must be in [0, period_ns), got {busy_wait_ns}')
        self.period_ns = int(period_ns)
        self.busy_wait_ns = int(busy_wait_ns)
        self._clock = clock
        self._sleep = sleep
        self.start_ns = 0
        self.tick = -1
        self.deadline_ns = 0
        self.lateness_ns = 0
        self.skipped = 0
        self.late_ticks = 0

    def start(self, now_ns: int | None = None) -> int:
        """Make tick 0 due now (or at ``now_ns`` [ns]); returns its deadline [ns]."""
        self.start_ns = self._clock() if now_ns is None else int(now_ns)
        self.tick = -1
        self.deadline_ns = self.start_ns - self.period_ns
        self.lateness_ns = 0
        self.skipped = 0
        self.late_ticks = 0
        return self.start_ns

    def wait(self) -> int:
        """Wait for the next tick; return how many periods it advances (1, or more after misses).

        The next tick is ``tick + 1`` if its deadline has not passed by a whole period;
        otherwise the loop jumps to the newest tick whose deadline has passed, skipping the
        others.  Returns the increase of :attr:`tick`.
        """
        period = self.period_ns
        deadline = self.deadline_ns + period
        now = sleep_until(deadline, self.busy_wait_ns, self._clock, self._sleep)
        late = now - deadline
        advance = 1
        if late >= period:
            missed = late // period
            advance += missed
            deadline += missed * period
            late -= missed * period
            self.skipped += missed
            self.late_ticks += 1
        self.tick += advance
        self.deadline_ns = deadline
        self.lateness_ns = late
        return advance
