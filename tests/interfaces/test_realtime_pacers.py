"""The two pacers of the master clock (pprobot_interfaces.realtime.pacers) on fake clocks: the
plant's Pacer runs every missed tick (or skips after a stall), the controller's DeadlineClock runs
the newest due tick and counts what it skipped.  Policy only, no timing assertion here."""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pprobot_interfaces.realtime.pacers import DeadlineClock, Pacer

from wirelib import FakeClock

T_NS = 500_000


# --- Pacer (the plant) -----------------------------------------------------------------------------

def test_given_an_idle_loop_then_the_pacer_sleeps_to_absolute_deadlines():
    ft = FakeClock(1_000_000, step_ns=10, oversleep_ns=30_000)
    pacer = Pacer(500_000, max_catchup_s=0.02, busy_wait_s=0.0, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    starts = []
    for _ in range(5):
        assert pacer.wait() == 0
        starts.append(ft.now)
        ft.now += 100_000          # the tick's work
        pacer.done()
    # absolute deadlines: a constant oversleep does not accumulate
    assert all(0 <= s - (start + j * 500_000) <= 30_100 for j, s in enumerate(starts))
    assert pacer.overruns == 0 and pacer.stalls == 0


def test_given_a_busy_wait_tail_then_the_pacer_sleeps_short_and_spins_to_the_deadline():
    ft = FakeClock(1_000_000, step_ns=10)
    pacer = Pacer(500_000, busy_wait_s=0.0001, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.done()
    assert pacer.wait() == 0
    assert ft.sleeps and abs(ft.sleeps[0] - 0.0004) < 1e-6
    assert start + 500_000 <= ft.now <= start + 500_100


def test_given_an_overrun_then_the_missed_ticks_run_back_to_back_and_are_counted():
    ft = FakeClock(1_000_000, step_ns=10)
    pacer = Pacer(500_000, max_catchup_s=0.02, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.wait()
    ft.now += 1_600_000            # a tick that took 1.6 ms
    pacer.done()
    late = []
    for _ in range(4):
        assert pacer.wait() == 0
        late.append(pacer.lateness_ns)
        ft.now += 50_000
        pacer.done()
    assert pacer.overruns == 2                  # 1.1 ms and 0.65 ms late
    assert late[0] > late[1] > late[2] > 1000 > late[3]   # on time again at the 4th
    assert pacer.deadline_ns == start + 5 * 500_000


def test_given_a_stall_beyond_max_catchup_then_wait_returns_the_ticks_to_skip():
    ft = FakeClock(1_000_000, step_ns=10)
    pacer = Pacer(500_000, max_catchup_s=0.005, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.wait()
    ft.now += 30_200_000           # a 30 ms stall
    pacer.done()
    n = pacer.wait()
    assert n == 59                 # the tick due at +0.5 ms is 29.7 ms late
    pacer.skip(n)
    assert pacer.deadline_ns == start + 60 * 500_000 <= ft.now < pacer.deadline_ns + 500_000
    assert pacer.stalls == 1 and pacer.skipped == 59


# --- DeadlineClock (the controller) ----------------------------------------------------------------

T = 500_000


@settings(max_examples=200, deadline=None)
@given(start=st.integers(0, 10**12), work=st.lists(st.integers(0, 5 * T), min_size=1, max_size=40))
def test_given_any_work_durations_then_each_tick_is_the_newest_due_one_on_the_grid(start, work):
    fc = FakeClock(start)
    dc = DeadlineClock(T, clock=fc, sleep=fc.sleep)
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
    dc = DeadlineClock(T, clock=fc, sleep=fc.sleep)
    assert dc.start(now_ns=10**9 + 2 * T) == 10**9 + 2 * T and dc.tick == -1
    assert dc.wait() == 1 and fc.now == 10**9 + 2 * T and fc.sleeps == [pytest.approx(2 * T * 1e-9)]
    fc.now += 3 * T                            # a stall: ticks 1 and 2 skipped, 3 runs late
    assert dc.wait() == 3 and dc.skipped == 2
    dc.start()
    assert (dc.tick, dc.skipped, dc.late_ticks, dc.lateness_ns) == (-1, 0, 0, 0)
    assert dc.start_ns == fc.now


def test_given_a_busy_wait_then_it_sleeps_until_that_much_before_the_deadline_and_spins_to_it():
    fc = FakeClock(0, step_ns=1_000)
    dc = DeadlineClock(T, busy_wait_ns=100_000, clock=fc, sleep=fc.sleep)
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


def test_given_long_periods_then_each_overrun_is_a_long_tick_or_a_late_wake_up():
    fc = FakeClock(0)
    dc = DeadlineClock(T, clock=fc, sleep=fc.sleep)
    dc.start()
    dc.wait()
    fc.now += 100_000                         # a tick of 0.1 ms: the next one is on time
    dc.wait()
    fc.now += 1_200_000                       # a tick of 1.2 ms: a period of 1.2 ms, its own
    dc.wait()
    assert (dc.overruns, dc.overruns_long_tick) == (1, 1)
    fc.now += 100_000
    fc.oversleep_ns = 800_000                 # a short tick, then the wake-up 0.8 ms late
    dc.wait()
    assert (dc.overruns, dc.overruns_long_tick) == (2, 1)
    fc.oversleep_ns = 0
    fc.now += 100_000
    dc.wait()                                 # 0.2 ms after the late one: back on the grid
    fc.now += 400_000
    dc.wait()
    assert (dc.overruns, dc.overruns_long_tick, dc.skipped) == (2, 1, 2)
    dc.start()
    assert (dc.overruns, dc.overruns_long_tick) == (0, 0)


@pytest.mark.parametrize('period, busy', [(0, 0), (-1, 0), (T, -1), (T, T), (T, T + 1)])
def test_given_a_bad_period_or_busy_wait_then_value_error(period, busy):
    with pytest.raises(ValueError):
        DeadlineClock(period, busy_wait_ns=busy)


def test_deadline_clock_sleeps_to_absolute_deadlines_without_drift():
    fc = FakeClock()
    dc = DeadlineClock(T_NS, clock=fc, sleep=fc.sleep)
    dc.start()
    assert dc.wait() == 1 and dc.tick == 0 and fc.sleeps == []   # tick 0 is due at start
    for j in range(1, 6):
        fc.now += 100_000                  # the tick's work
        assert dc.wait() == 1
        assert dc.tick == j and fc.now == j * T_NS and dc.deadline_ns == j * T_NS


def test_deadline_clock_skips_missed_ticks_and_resumes_on_the_grid():
    fc = FakeClock()
    dc = DeadlineClock(T_NS, clock=fc, sleep=fc.sleep)
    dc.start()
    dc.wait()
    fc.now += 1_700_000                    # a 1.7 ms stall: ticks 1, 2 and 3 have passed
    assert dc.wait() == 3                  # runs tick 3 now, skipping 1 and 2
    assert dc.tick == 3 and dc.lateness_ns == 200_000 and dc.skipped == 2 and dc.late_ticks == 1
    fc.now += 100_000
    assert dc.wait() == 1 and fc.now == 4 * T_NS


def test_deadline_clock_rejects_a_bad_period():
    with pytest.raises(ValueError):
        DeadlineClock(0)
    with pytest.raises(ValueError):
        DeadlineClock(T_NS, busy_wait_ns=T_NS)
