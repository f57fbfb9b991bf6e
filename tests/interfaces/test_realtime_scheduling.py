"""The OS calls of the real-time loops (pprobot_interfaces.realtime.scheduling): timer slack,
SCHED_FIFO with its refusal, and the deadline wait."""

import os
import sys

import pytest

from pprobot_interfaces.realtime import (apply_realtime_priority, set_realtime_priority, set_timer_slack_ns,
                                         sleep_until)

from wirelib import FakeClock, in_thread


# --- timer slack, SCHED_FIFO -----------------------------------------------------------------------

def timer_slack_ns() -> int:
    """The calling thread's timer slack, read back with prctl(PR_GET_TIMERSLACK)."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl.restype = ctypes.c_long
    return int(libc.prctl(30, 0, 0, 0, 0))       # PR_GET_TIMERSLACK


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='PR_SET_TIMERSLACK is Linux-only')
def test_timer_slack_is_set_for_the_calling_thread_only():
    def set_and_read():
        before = timer_slack_ns()
        return before, set_timer_slack_ns(12_345), timer_slack_ns()

    before, ok, slack = in_thread(set_and_read)
    assert before != 12_345 and ok is True and slack == 12_345
    assert timer_slack_ns() != 12_345           # this thread keeps its own slack
    with pytest.raises(ValueError):
        set_timer_slack_ns(0)


def test_realtime_priority_is_granted_where_the_os_grants_it(sched_fifo_refusal):
    if sched_fifo_refusal:
        pytest.skip(sched_fifo_refusal)

    def try_it():
        error = set_realtime_priority(10)
        policy, prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        restored = set_realtime_priority(0)
        return error, policy, prio, restored, os.sched_getscheduler(0)

    error, policy, prio, restored, after = in_thread(try_it)
    assert error is None and policy == os.SCHED_FIFO and prio == 10
    assert restored is None and after == os.SCHED_OTHER


def test_realtime_priority_refusal_says_why(sched_fifo_refusal):
    # an impossible priority is refused everywhere, with the reason; the thread keeps its policy
    def try_it():
        return set_realtime_priority(100), os.sched_getscheduler(0)

    error, policy = in_thread(try_it)
    assert isinstance(error, str) and error and policy == os.SCHED_OTHER
    if sched_fifo_refusal:          # without the right, a legal priority is refused too
        error, policy = in_thread(lambda: (set_realtime_priority(10), os.sched_getscheduler(0)))
        assert isinstance(error, str) and error and policy == os.SCHED_OTHER


class FakeLogger:
    def __init__(self):
        self.warnings = []

    def warning(self, text, **_):
        self.warnings.append(text)


def test_a_refused_realtime_priority_is_a_warning_and_the_loop_keeps_its_scheduling():
    logger = FakeLogger()
    error = in_thread(lambda: apply_realtime_priority(logger, 100))
    assert error and logger.warnings == [
        f'realtime_priority 100 refused ({error}): the loop keeps its scheduling']
    logger = FakeLogger()
    assert in_thread(lambda: (apply_realtime_priority(logger, 0), os.sched_getscheduler(0))) \
        == (None, os.SCHED_OTHER)
    assert logger.warnings == []


# --- sleep_until ---------------------------------------------------------------------------------

def test_sleep_until_sleeps_short_of_the_deadline_by_the_busy_wait_then_spins_to_it():
    ft = FakeClock(1_000_000, step_ns=10)
    woke = sleep_until(ft.now + 500_000, 100_000, ft.clock, ft.sleep)
    assert ft.sleeps and abs(ft.sleeps[0] - 0.0004) < 1e-7
    assert 1_500_000 <= woke <= 1_500_030 and woke == ft.now


def test_sleep_until_a_passed_deadline_returns_at_once():
    ft = FakeClock(1_000_000, step_ns=10)
    assert sleep_until(ft.now - 1_000, 0, ft.clock, ft.sleep) == ft.now
    assert ft.sleeps == []


