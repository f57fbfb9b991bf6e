"""The OS calls of the real-time loops (pprobot_interfaces.realtime.scheduling): timer slack,
SCHED_FIFO with its refusal, and the deadline wait."""

import os
import sys
import threading

import pytest

from pprobot_interfaces.realtime import (apply_cpu_affinity, apply_realtime_priority, middleware_thread_ids,
                                         set_realtime_priority, set_timer_slack_ns, sleep_until, thread_ids)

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


class NamedThread:
    """A thread that names itself ``name`` (prctl PR_SET_NAME, as Fast DDS names its own) and
    waits until closed; ``tid`` is its Linux thread id."""

    def __init__(self, name: str):
        self.name, self.tid = name.encode(), None
        self._ready, self._done = threading.Event(), threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        assert self._ready.wait(5.0)

    def _run(self):
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(15, ctypes.c_char_p(self.name), 0, 0, 0)  # PR_SET_NAME
        self.tid = threading.get_native_id()
        self._ready.set()
        self._done.wait(30.0)

    def scheduling(self):
        return os.sched_getscheduler(self.tid), os.sched_getparam(self.tid).sched_priority

    def close(self):
        self._done.set()
        self._thread.join(5.0)


@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='/proc/self/task is Linux-only')
def test_given_a_middleware_priority_then_the_middleware_threads_run_at_it(sched_fifo_refusal):
    dds, other = NamedThread('dds.test.1'), NamedThread('pytest.other')
    try:
        ids = middleware_thread_ids()
        assert dds.tid in ids and other.tid not in ids
        logger = FakeLogger()
        if sched_fifo_refusal:          # the loop's priority refused: nothing else changes
            assert in_thread(lambda: apply_realtime_priority(logger, 20, 15))
            assert dds.scheduling() == (os.SCHED_OTHER, 0)
            return
        policy = in_thread(lambda: (apply_realtime_priority(logger, 20, 15), os.sched_getscheduler(0)))
        assert policy == (None, os.SCHED_FIFO) and logger.warnings == []
        assert dds.scheduling() == (os.SCHED_FIFO, 15)
        assert other.scheduling() == (os.SCHED_OTHER, 0)
        assert in_thread(lambda: apply_realtime_priority(logger, 20)) is None      # the default: off
        assert dds.scheduling() == (os.SCHED_OTHER, 0)
        in_thread(lambda: apply_realtime_priority(logger, 20, 15))
        assert in_thread(lambda: apply_realtime_priority(logger, 0, 15)) is None   # a normal loop
        assert dds.scheduling() == (os.SCHED_OTHER, 0) and logger.warnings == []
    finally:
        dds.close()
        other.close()



@pytest.mark.skipif(not sys.platform.startswith('linux'), reason='/proc/self/task is Linux-only')
def test_given_a_cpu_affinity_then_every_thread_runs_on_it_and_minus_one_restores_the_start():
    start = os.sched_getaffinity(0)
    cpu = max(start)
    other = NamedThread('pytest.other')
    logger = FakeLogger()
    try:
        assert apply_cpu_affinity(logger, cpu) is None and logger.warnings == []
        assert other.tid in thread_ids()
        assert {t: os.sched_getaffinity(t) for t in thread_ids()} == {t: {cpu} for t in thread_ids()}
        late = NamedThread('pytest.late')          # started afterwards: inherits its creator's
        assert os.sched_getaffinity(late.tid) == {cpu}
        late.close()
        assert apply_cpu_affinity(logger, -1) is None
        assert all(os.sched_getaffinity(t) == start for t in thread_ids())
        why = apply_cpu_affinity(logger, max(start) + 1000)      # a CPU this process may not use
        assert why and 'not one of' in why and len(logger.warnings) == 1
        assert all(os.sched_getaffinity(t) == start for t in thread_ids())
    finally:
        apply_cpu_affinity(FakeLogger(), -1)
        other.close()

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


