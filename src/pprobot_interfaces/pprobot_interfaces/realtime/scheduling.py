"""The OS calls of the real-time loops: timer slack, SCHED_FIFO, and the absolute-deadline wait.

Every loop of the project that keeps a deadline (the plant's and the controller's pacers, the
recorder, the player, the benches) waits with :func:`sleep_until`; the nodes' loop threads set
their timer slack with :func:`set_timer_slack_ns` and ask for SCHED_FIFO with
:func:`set_realtime_priority`; :func:`apply_realtime_priority` does it for a node's loop thread
and its middleware threads, and logs a refusal.
"""
from __future__ import annotations

import ctypes
import math
import os
import time
from typing import Callable

__all__ = ['set_timer_slack_ns', 'set_realtime_priority', 'middleware_thread_ids', 'thread_ids',
           'apply_realtime_priority', 'apply_cpu_affinity', 'sleep_until', 'MIDDLEWARE_THREAD_PREFIX']

_PR_SET_TIMERSLACK = 29

MIDDLEWARE_THREAD_PREFIX = 'dds.'
"""How Fast DDS (2.13 on) names its threads: reception ``dds.shm.<port>`` / ``dds.udp.<port>``,
timed events ``dds.ev.<n>``, asynchronous writers ``dds.asyn.<n>.<m>``, ``dds.shm.wdog``."""


def set_timer_slack_ns(slack_ns: int) -> bool:
    """Set the calling thread's Linux timer slack [ns] (``prctl(PR_SET_TIMERSLACK)``).

    The default slack of 50 µs lets the kernel wake a sleeping thread up to 50 µs after its
    deadline; a 2 kHz loop wants 1 µs or less (bench/README.md, ``floor.py``).  Returns False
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


def set_realtime_priority(priority: int, thread_id: int = 0) -> str | None:
    """SCHED_FIFO at ``priority`` for the thread ``thread_id`` (0: the calling thread; a Linux
    thread id, e.g. from :func:`middleware_thread_ids`), 0: back to normal scheduling.

    Returns None on success, else why not (e.g. no CAP_SYS_NICE).  Only that thread changes, and
    the threads it starts later inherit it: call it from the loop thread once the others (the
    parameter services) exist, so they keep normal scheduling.
    """
    try:
        if priority > 0:
            os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(thread_id, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as exc:
        return str(exc)
    return None


def thread_ids() -> list[int]:
    """Linux thread ids of every thread of this process (empty off Linux)."""
    try:
        return [int(tid) for tid in os.listdir('/proc/self/task')]
    except OSError:
        return []


def middleware_thread_ids(prefix: str = MIDDLEWARE_THREAD_PREFIX) -> list[int]:
    """Linux thread ids of this process whose name starts with ``prefix`` (empty off Linux)."""
    ids = []
    for tid in thread_ids():
        try:
            with open(f'/proc/self/task/{tid}/comm') as f:
                if f.read().startswith(prefix):
                    ids.append(tid)
        except OSError:                         # the thread ended meanwhile
            continue
    return ids


_START_CPUS: set[int] | None = None
"""The CPUs the process could run on before :func:`apply_cpu_affinity` first changed them."""


def apply_cpu_affinity(logger, cpu: int) -> str | None:
    """Run every thread of this process (the loop, the middleware's, the parameter services') on
    CPU ``cpu``; -1: back on every CPU the process started with.  Threads started later inherit
    their creator's CPUs.  A CPU the process may not use is refused with a warning.

    The plant and the controller each run a SCHED_FIFO loop at 2 kHz: on two cores, left to the
    scheduler, one loop's tick sometimes waits for the other's or for its own middleware thread
    on the same core.  Pinned to different CPUs (the plant 0, the controller 1; the tracker,
    reference and recorder on either), the controller's overruns were within 1.5x the empty
    SCHED_FIFO loop's of the same run in 7 of 9 runs against 4 of 9 unpinned (median 0.69x
    against 2.2x; bench/README.md, "CPU affinity").  ``logger`` is a node's ``get_logger()``.
    Returns None on success, else why not.
    """
    global _START_CPUS
    try:
        if _START_CPUS is None:
            _START_CPUS = set(os.sched_getaffinity(0))
        cpus = set(_START_CPUS) if cpu < 0 else {cpu}
        if not cpus <= _START_CPUS:
            raise ValueError(f'CPU {cpu} is not one of this process\'s CPUs {sorted(_START_CPUS)}')
        for tid in thread_ids():
            try:
                os.sched_setaffinity(tid, cpus)
            except ProcessLookupError:          # the thread ended meanwhile
                continue
    except (OSError, AttributeError, ValueError) as exc:
        logger.warning(f'cpu_affinity {cpu} refused ({exc}): the threads keep their CPUs')
        return str(exc)
    return None


def sleep_until(deadline_ns: int, busy_wait_ns: int = 0,
                clock: Callable[[], int] = time.monotonic_ns,
                sleep: Callable[[float], None] = time.sleep,
                stopped: Callable[[], bool] | None = None, max_sleep_s: float = math.inf,
                now_ns: int | None = None) -> int:
    """Wait for ``deadline_ns`` on ``clock`` [ns]; returns the clock's reading at wake-up.
    ``now_ns``: a reading of ``clock`` the caller has just made, used instead of a first one.

    Sleeps until ``busy_wait_ns`` before the deadline (in sleeps of at most ``max_sleep_s``
    [s], checking ``stopped()`` between two, for long waits that a stop must cut short), then
    spins on the clock, so the result is >= ``deadline_ns`` unless ``stopped()`` became true.
    A deadline already passed returns at once (one clock reading): what to do about the
    lateness is the caller's policy.
    """
    now = clock() if now_ns is None else now_ns
    while now < deadline_ns - busy_wait_ns:
        if stopped is not None and stopped():
            return now
        sleep(min(deadline_ns - busy_wait_ns - now, max_sleep_s * 1e9) * 1e-9)
        now = clock()
    while now < deadline_ns:
        now = clock()
    return now


def apply_realtime_priority(logger, priority: int, middleware_priority: int = 0) -> str | None:
    """:func:`set_realtime_priority` for the calling (loop) thread, then, once that is granted,
    for the process's middleware threads (:func:`middleware_thread_ids`) at
    ``middleware_priority`` (0: normal scheduling, as for a loop at ``priority`` 0); a refusal
    logged as a warning.

    The loop's samples come in and go out through those threads (reception, acknowledgements,
    heartbeats), and the loop's own sends and takes wait for the locks they hold: Fast DDS
    sends every message of a participant under one mutex, which its event thread holds while
    it sends heartbeats and announcements.  At normal scheduling, such a thread preempted by the
    loop while it held one was left behind the recorder and the tracker once the loop blocked on
    it, for up to 3 ms (a scheduler trace, bench/README.md, "Middleware threads"); the plant and
    the controller therefore ask for 45, just under their loops' 50.  The function's own default
    is 0 (normal scheduling).  Call this once the node's publishers and subscriptions exist
    (their threads start with its participant).  ``logger`` is a node's ``get_logger()``.
    Returns None on success, else the reason of the loop's refusal (the loop and the middleware
    threads then keep their scheduling).
    """
    error = set_realtime_priority(priority)
    if error is not None:
        logger.warning(f'realtime_priority {priority} refused ({error}): '
                       'the loop keeps its scheduling')
        return error
    threads_priority = middleware_priority if priority > 0 else 0
    refused = {}
    for tid in middleware_thread_ids():
        why = set_realtime_priority(threads_priority, tid)
        if why is not None:
            refused[tid] = why
    if refused:
        logger.warning(f'middleware_priority {threads_priority} refused for threads '
                       f'{sorted(refused)} ({next(iter(refused.values()))}): they keep their '
                       'scheduling')
    return None
