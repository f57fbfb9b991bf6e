"""The real-time plant node's wall-clock pacer (pprobot_sim.rig_clock.Pacer), with a fake clock:
the policy of the master clock's deadlines, no timing assertion here."""
from pprobot_sim.rig_clock import Pacer


# --- pacing --------------------------------------------------------------------------------------

class FakeTime:
    """Monotonic clock [ns] advanced by the pacer's sleeps and by the 'work' of a tick."""

    def __init__(self, oversleep_ns=0):
        self.now = 1_000_000
        self.oversleep_ns = oversleep_ns
        self.sleeps = []

    def clock(self):
        self.now += 10    # every reading costs 10 ns, so a busy-wait terminates
        return self.now

    def sleep(self, s):
        self.sleeps.append(s)
        self.now += int(round(s * 1e9)) + self.oversleep_ns


def test_given_an_idle_loop_then_the_pacer_sleeps_to_absolute_deadlines():
    ft = FakeTime(oversleep_ns=30_000)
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
    ft = FakeTime()
    pacer = Pacer(500_000, busy_wait_s=0.0001, clock=ft.clock, sleep=ft.sleep)
    start = pacer.start()
    pacer.done()
    assert pacer.wait() == 0
    assert ft.sleeps and abs(ft.sleeps[0] - 0.0004) < 1e-6
    assert start + 500_000 <= ft.now <= start + 500_100


def test_given_an_overrun_then_the_missed_ticks_run_back_to_back_and_are_counted():
    ft = FakeTime()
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
    ft = FakeTime()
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


