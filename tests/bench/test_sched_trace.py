"""``bench/sched_trace.py`` reads a scheduler trace as the kernel writes it: a SCHED_FIFO loop's
late wake-ups by cause, its blocks by waker (its own process's threads marked), its preemptions.
The trace here is written by hand, in tracefs's text format with ``record-tgid`` on."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / 'bench'


@pytest.fixture(scope='module')
def st():
    sys.path.insert(0, str(BENCH))
    try:
        return importlib.import_module('sched_trace')
    finally:
        sys.path.remove(str(BENCH))


LOOP, OWN_DDS, RECORDER, KDAMOND = 100, 105, 200, 350
LOOP_PID, RECORDER_PID = 100, 200
PERIOD = 0.0005


def _line(comm, tid, tgid, cpu, t, event, rest):
    tg = '-------' if tgid is None else f'{tgid:7d}'
    return f'{comm:>16}-{tid:<7d} ({tg}) [{cpu:03d}] d..2. {t:12.6f}: {event}: {rest}'


def _switch(cpu, t, prev, prev_tid, prev_tgid, prev_prio, state, nxt, next_tid, next_prio):
    return _line(prev, prev_tid, prev_tgid, cpu, t, 'sched_switch',
                 f'prev_comm={prev} prev_pid={prev_tid} prev_prio={prev_prio} '
                 f'prev_state={state} ==> next_comm={nxt} next_pid={next_tid} '
                 f'next_prio={next_prio}')


def _sleep(t, due, timer):
    """The loop arms its tick timer and sleeps (CPU 1 goes idle)."""
    return [_line('controller_node', LOOP, LOOP_PID, 1, t, 'hrtimer_start',
                  f'hrtimer={timer} function=hrtimer_wakeup expires={round(due * 1e9)} '
                  f'softexpires={round(due * 1e9)} mode=ABS was_armed=0'),
            _switch(1, t + 1e-6, 'controller_node', LOOP, LOOP_PID, 49, 'S', 'swapper/1', 0, 120)]


def _fire(t, timer, current=('<idle>', 0, None)):
    comm, tid, tgid = current
    return [_line(comm, tid, tgid, 1, t, 'hrtimer_expire_entry',
                  f'hrtimer={timer} function=hrtimer_wakeup now={round(t * 1e9)}'),
            _line(comm, tid, tgid, 1, t, 'sched_wakeup',
                  f'comm=controller_node pid={LOOP} prio=49 target_cpu=001')]


def _run(t, prev=('swapper/1', 0, None, 120)):
    comm, tid, tgid, prio = prev
    return [_switch(1, t, comm, tid, tgid, prio, 'R', 'controller_node', LOOP, 49)]


def _trace():
    lines = ['# tracer: nop', '#']
    t = 10.0
    # 2000 ticks on time: the loop sleeps 0.4 ms, its timer fires 10 µs late
    for k in range(2000):
        lines += _sleep(t, t + 0.0004, 'aa')
        lines += _fire(t + 0.00041, 'aa')
        lines += _run(t + 0.000415)
        t += PERIOD
    # (1) woken on time, but kdamond.0 holds the CPU for 0.8 ms: behind kdamond.0
    lines += _sleep(t, t + 0.0004, 'aa')
    lines += [_switch(1, t + 0.0002, 'swapper/1', 0, None, 120, 'R', 'kdamond.0', KDAMOND, 120)]
    lines += _fire(t + 0.00041, 'aa', ('kdamond.0', KDAMOND, KDAMOND))
    lines += _run(t + 0.0012, ('kdamond.0', KDAMOND, KDAMOND, 120))
    t += 2 * PERIOD
    # (2) the timer's interrupt itself comes 0.6 ms late (a halted virtual CPU)
    lines += _sleep(t, t + 0.0004, 'aa')
    lines += _fire(t + 0.001, 'aa')
    lines += _run(t + 0.00101)
    t += 2 * PERIOD
    # (3) in a tick, the loop blocks on a lock (a futex with no timer) for 0.9 ms until its own
    # middleware thread wakes it; (4) then for 0.3 ms until the recorder's thread does
    for waker, wtid, wtgid, held in (('dds.ev.0', OWN_DDS, LOOP_PID, 0.0009),
                                     ('dds.shm.7413', RECORDER, RECORDER_PID, 0.0003)):
        lines += [_switch(1, t, 'controller_node', LOOP, LOOP_PID, 49, 'S', waker, wtid, 120),
                  _line(waker, wtid, wtgid, 1, t + held, 'sched_wakeup',
                        f'comm=controller_node pid={LOOP} prio=49 target_cpu=001'),
                  _switch(1, t + held + 2e-6, waker, wtid, wtgid, 120, 'R', 'controller_node',
                          LOOP, 49)]
        t += held + 0.0001
    # (5) a wait on a lock with a timeout 5 ms ahead is a block, not a tick sleep
    lines += [_line('controller_node', LOOP, LOOP_PID, 1, t, 'hrtimer_start',
                    f'hrtimer=bb function=hrtimer_wakeup expires={round((t + 0.005) * 1e9)} '
                    f'softexpires={round((t + 0.005) * 1e9)} mode=ABS was_armed=0'),
              _switch(1, t + 1e-6, 'controller_node', LOOP, LOOP_PID, 49, 'S', 'swapper/1', 0,
                      120),
              _line('dds.ev.0', OWN_DDS, LOOP_PID, 0, t + 0.0006, 'sched_wakeup',
                    f'comm=controller_node pid={LOOP} prio=49 target_cpu=001'),
              *_run(t + 0.00061)]
    t += PERIOD
    # (6) preempted by a SCHED_FIFO 99 thread for 0.1 ms
    lines += [_switch(1, t, 'controller_node', LOOP, LOOP_PID, 49, 'R', 'migration/1', 23, 0),
              _switch(1, t + 0.0001, 'migration/1', 23, None, 0, 'S', 'controller_node', LOOP,
                      49)]
    t += PERIOD
    # a last tick sleep, so the window holds all of the above
    lines += _sleep(t, t + 0.0004, 'aa') + _fire(t + 0.00041, 'aa') + _run(t + 0.000415)
    return lines


def test_the_trace_lines_parse_with_the_process_of_each_thread(st):
    ev = st.parse_line(_switch(1, 12.5, 'dds.ev.0', OWN_DDS, LOOP_PID, 120, 'R',
                               'controller_node', LOOP, 49))
    assert (ev.comm, ev.tid, ev.tgid, ev.cpu, ev.t, ev.name) == \
        ('dds.ev.0', OWN_DDS, LOOP_PID, 1, 12.5, 'sched_switch')
    assert ev.fields['prev_state'] == 'R' and ev.fields['next_pid'] == str(LOOP)
    idle = st.parse_line(_line('<idle>', 0, None, 0, 1.0, 'sched_wakeup', 'comm=x pid=3 prio=49'))
    assert idle.tgid == -1 and idle.fields['pid'] == '3'
    assert st.parse_line('# tracer: nop') is None


def test_a_loops_delays_are_sorted_by_cause(st):
    threads = st.follow(st.parse_line(line) for line in _trace())
    loops = st.summarise(threads, settle_s=0.0, min_sleeps=1000, t0=10.0)
    assert [d['tid'] for d in loops] == [LOOP]          # kdamond, the idle task: not loops
    loop = loops[0]
    assert loop['sched_fifo_priority'] == 50 and loop['cpus'] == [1] and loop['pid'] == LOOP_PID
    # its first sleep came before the trace showed it at SCHED_FIFO: 2000 + (1), (2), the last
    assert loop['tick_sleeps'] == 2002
    late = loop['late_wakeups']
    assert late['count'] == 2 and late['over_500us'] == 2
    assert late['by']['behind kdamond.0']['max_us'] == pytest.approx(800.0, abs=0.1)
    assert late['by']['timer delivered late']['max_us'] == pytest.approx(610.0, abs=0.1)
    blocks = loop['blocks']['by']
    assert blocks['dds.ev.0 (own)']['count'] == 2                    # (3) and (5)
    assert blocks['dds.ev.0 (own)']['over_500us'] == 2
    assert blocks['dds.shm.7413'] == {'count': 1, 'over_500us': 0, 'total_ms': 0.302,
                                      'max_us': 302.0}
    assert loop['preempted']['by'] == {'migration/1': {'count': 1, 'over_500us': 0,
                                                       'total_ms': 0.1, 'max_us': 100.0}}


def test_the_window_starts_settle_seconds_after_the_first_tick(st):
    threads = st.follow(st.parse_line(line) for line in _trace())
    loop = st.summarise(threads, settle_s=0.5, min_sleeps=1000, t0=10.0)[0]
    assert loop['window_s'][0] == pytest.approx(0.5004, abs=1e-3)
    assert loop['tick_sleeps'] < 2002
    assert st.summarise(threads, settle_s=0.0, min_sleeps=5000) == []


def test_without_root_it_says_so(st, monkeypatch, capsys):
    monkeypatch.setattr(st.os, 'geteuid', lambda: 1000)
    assert st.main(['--', 'true']) == 2
    assert 'needs root' in capsys.readouterr().out
