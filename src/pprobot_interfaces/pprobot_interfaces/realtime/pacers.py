"""The two pacers of the master clock, side by side, on absolute deadlines.

Tick ``j`` of a loop of period ``T`` is due at ``start + j T`` on a monotonic clock, so neither
loop drifts: a late tick does not push the later ones back.  They differ in what a late tick
means, on purpose:

- the plant's :class:`Pacer` must run every missed tick, because simulated time has to advance
  tick by tick: missed ticks run back to back (an overrun only delays messages), and after a
  stall longer than ``max_catchup_s`` they are stepped without publishing;
- the controller's :class:`DeadlineClock` skips the ticks it missed (each would compute a torque
  from the same inputs and publish a burst the plant would mostly overwrite) and runs the tick
  that is due now, reporting how many periods it covers so the integral advances by the time
  that really elapsed.

Both wait with :func:`~pprobot_interfaces.realtime.scheduling.sleep_until`.
"""
from __future__ import annotations

import time
from typing import Callable

from .scheduling import sleep_until

__all__ = ['Pacer', 'DeadlineClock']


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
        Catch-up limit and busy-wait tail [s] (the plant's parameters of the same names,
        :data:`pprobot_model.plant_config.PLANT_PARAMS`).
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

    def __init__(self, period_ns: int, max_catchup_s: float = 0.02, busy_wait_s: float = 0.0,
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
    overruns : int
        Wake-ups more than two periods after the previous one (a period of the loop over 2 T).
    overruns_long_tick : int
        Of those, the ones where the tick before took longer than a period itself (from its
        wake-up to the next :meth:`wait`: its work); the others are wake-ups that came late.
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
        self.overruns = 0
        self.overruns_long_tick = 0

    def start(self, now_ns: int | None = None) -> int:
        """Make tick 0 due now (or at ``now_ns`` [ns]); returns its deadline [ns]."""
        self.start_ns = self._clock() if now_ns is None else int(now_ns)
        self.tick = -1
        self.deadline_ns = self.start_ns - self.period_ns
        self.lateness_ns = 0
        self.skipped = 0
        self.late_ticks = 0
        self.overruns = 0
        self.overruns_long_tick = 0
        return self.start_ns

    def wait(self) -> int:
        """Wait for the next tick; return how many periods it advances (1, or more after misses).

        The next tick is ``tick + 1`` if its deadline has not passed by a whole period;
        otherwise the loop jumps to the newest tick whose deadline has passed, skipping the
        others.  Returns the increase of :attr:`tick`.
        """
        period = self.period_ns
        deadline = self.deadline_ns + period
        woke = self.deadline_ns + self.lateness_ns      # the current tick's wake-up
        work_end = self._clock()
        now = sleep_until(deadline, self.busy_wait_ns, self._clock, self._sleep, now_ns=work_end)
        if self.tick >= 0 and now - woke > 2 * period:
            self.overruns += 1
            self.overruns_long_tick += work_end - woke > period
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
