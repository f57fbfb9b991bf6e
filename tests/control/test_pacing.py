"""pprobot_control.pacing.DeadlineClock on a fake clock: any pattern of work and stalls keeps
the ticks on the grid start + j T, runs the newest due tick, and counts what it skipped."""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_control import pacing
from pprobot_model import timing

T = 500_000


class FakeClock:
    """A monotonic clock [ns] that moves only when slept on, when work is done, or by ``spin_ns``
    per reading (a busy wait)."""

    def __init__(self, now=0, spin_ns=0):
        self.now, self.spin_ns, self.sleeps, self.readings = now, spin_ns, [], 0

    def __call__(self):
        self.readings += 1
        self.now += self.spin_ns
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(round(s * 1e9))


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, 10**12), work=st.lists(st.integers(0, 5 * T), min_size=1, max_size=40))
def test_given_any_work_durations_then_each_tick_is_the_newest_due_one_on_the_grid(start, work):
    fc = FakeClock(start)
    dc = pacing.DeadlineClock(T, clock=fc, sleep=fc.sleep)
    dc.start()
    assert dc.wait() == 1 and dc.tick == 0 and fc.now == start      # tick 0 is due at start
    total, late_ticks = 1, 0
    for w in work:
        fc.now += w
        before = dc.tick
        woke_at_least = fc.now
        advance = dc.wait()
        # expected from the clock alone: the next tick if it is not yet a period overdue,
        # else the newest tick whose deadline has passed
        due = (woke_at_least - start) // T
        expected_tick = max(before + 1, due)
        assert dc.tick == expected_tick and advance == expected_tick - before
        assert dc.deadline_ns == start + dc.tick * T
        assert 0 <= dc.lateness_ns < T and fc.now == dc.deadline_ns + dc.lateness_ns
        total += advance
        late_ticks += advance > 1
    assert dc.skipped == total - (len(work) + 1) and dc.late_ticks == late_ticks


def test_given_an_explicit_start_then_tick_0_is_due_then_and_restart_resets_the_counts():
    fc = FakeClock(10**9)
    dc = pacing.DeadlineClock(T, clock=fc, sleep=fc.sleep)
    assert dc.start(now_ns=10**9 + 2 * T) == 10**9 + 2 * T and dc.tick == -1
    assert dc.wait() == 1 and fc.now == 10**9 + 2 * T and fc.sleeps == [pytest.approx(2 * T * 1e-9)]
    fc.now += 3 * T                            # a stall: ticks 1 and 2 skipped, 3 runs late
    assert dc.wait() == 3 and dc.skipped == 2
    dc.start()
    assert (dc.tick, dc.skipped, dc.late_ticks, dc.lateness_ns) == (-1, 0, 0, 0)
    assert dc.start_ns == fc.now


def test_given_a_busy_wait_then_it_sleeps_until_that_much_before_the_deadline_and_spins_to_it():
    fc = FakeClock(0, spin_ns=1_000)
    dc = pacing.DeadlineClock(T, busy_wait_ns=100_000, clock=fc, sleep=fc.sleep)
    dc.start()
    dc.wait()
    fc.sleeps.clear()
    t0 = fc.now
    fc.now += 50_000                          # the tick's work
    assert dc.wait() == 1
    # the sleep ended 100 us before the deadline (give or take the clock readings' 1 us steps)
    assert fc.sleeps[0] * 1e9 == pytest.approx(T - 50_000 - 100_000, abs=2_000)
    assert fc.now >= t0 + T - 1_000 and dc.lateness_ns < 2_000
    assert fc.readings > 90                   # the last 100 us spun on the clock, 1 us a reading


@pytest.mark.parametrize('period, busy', [(0, 0), (-1, 0), (T, -1), (T, T), (T, T + 1)])
def test_given_a_bad_period_or_busy_wait_then_value_error(period, busy):
    with pytest.raises(ValueError):
        pacing.DeadlineClock(period, busy_wait_ns=busy)


def test_the_timer_slack_is_the_one_of_pprobot_model():
    assert pacing.set_timer_slack_ns is timing.set_timer_slack_ns
    assert pacing.__all__ == ['DeadlineClock', 'set_timer_slack_ns']
